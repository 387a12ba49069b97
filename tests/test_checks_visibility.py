"""check-visibility: the fact labels on hand-built scenes, and a tiny end-to-end run."""

import json

import pytest
from conftest import CONFIG

from socialnav_moe import cli
from socialnav_moe.checks import tower as vt
from socialnav_moe.checks import visibility as vis
from socialnav_moe.checks import visibility_facts
from socialnav_moe.data.scene_model import Obstacle, Pedestrian, Scene
from socialnav_moe.errors import InputError


@pytest.fixture(scope="module")
def facts():
    """The fact labels (``labels``, ``FACTS``, ``PERSON_FACTS``)."""
    return visibility_facts


def run_check(out, *args) -> dict:
    """``check-visibility`` on the smoke profile, through the CLI: its JSON."""
    assert cli.main(["check-visibility", "--config", CONFIG, "--profile", "smoke", "--out", str(out),
                     *map(str, args)]) == 0
    return json.loads(out.read_text())


def _scene(people=(), obstacles=(), half_width=2.5):
    return Scene("walkway", half_width, "day", 0.0, tuple(people), tuple(obstacles))


def test_one_person_standing_left_facing_robot(facts):
    # 2 m ahead, 0.8 m to the left (bearing about 22 degrees: "slightly to the left")
    lab = facts.labels(_scene([Pedestrian(-0.8, 2.0, "toward")]))
    assert lab["p1_side"] == "left"
    assert lab["p1_lane"] == "edge"
    assert lab["p1_distance_m"] == "2"          # hypot(0.8, 2.0) = 2.15 -> "about 2 meters"
    assert lab["p1_facing"] == "toward"
    assert lab["p1_walking"] == "no"
    assert lab["p1_in_group"] == "no"
    assert all(lab[f"p2_{k}"] == "none" for k in facts.PERSON_FACTS)
    assert lab["people_ahead"] == "1"
    assert lab["nearest_band"] == "<2.5"
    assert lab["obstacle_in_lane"] == "no"
    assert lab["narrow"] == "no"


def test_slots_groups_obstacle_and_bands(facts):
    far = Pedestrian(0.1, 6.0, "away", speed=1.0)                     # nearest is the pair
    pair = [Pedestrian(1.2, 1.5, "right", group=0), Pedestrian(2.1, 1.5, "left", group=0)]
    lone_group_id = Pedestrian(-2.0, 5.0, "left", group=3)            # a "group" of one
    box = Obstacle("cardboard box", 0.2, 2.5, 0.7, 0.6, 0.55)
    lab = facts.labels(_scene([far, *pair, lone_group_id], [box], half_width=1.85))
    assert (lab["p1_side"], lab["p1_lane"], lab["p1_distance_m"]) == ("right", "out", "2")
    assert (lab["p1_facing"], lab["p1_in_group"]) == ("right", "yes")
    assert (lab["p2_facing"], lab["p2_in_group"], lab["p2_distance_m"]) == ("left", "yes", "3")
    assert lab["obstacle_in_lane"] == "yes"
    assert lab["people_ahead"] == "3+"                                # |x| < 2.5, y < 5.5
    assert lab["nearest_band"] == "<2.5"                              # hypot(1.2, 1.5) = 1.92
    assert lab["narrow"] == "yes"                                     # fast turn hits the wall
    lab = facts.labels(_scene([far, lone_group_id]))
    assert (lab["p1_in_group"], lab["p2_in_group"]) == ("no", "no")
    assert (lab["p1_side"], lab["p1_lane"]) == ("left", "out")        # (-2, 5) nearer than far
    assert (lab["p2_side"], lab["p2_lane"], lab["p2_walking"]) == ("centre", "in", "yes")
    assert lab["obstacle_in_lane"] == "no" and lab["nearest_band"] == "4.5+"
    empty = facts.labels(_scene())
    assert empty["p1_side"] == "none" and empty["people_ahead"] == "0"
    assert empty["nearest_band"] == "4.5+"


def test_open_moves_are_the_planners(facts):
    """A box 2 m straight ahead closes the forward move and both slight ones; a person standing
    1.6 m ahead, 0.9 m to the left, closes the two moves to the left; an empty walkway leaves all five."""
    def opened(scene):
        return [m for m in ("move_forward", "slight_left", "slight_right", "turn_left", "turn_right")
                if facts.labels(scene)[f"open_{m}"] == "yes"]

    box = Obstacle("cardboard box", 0.0, 2.0, 0.7, 0.6, 0.55)
    assert opened(_scene()) == ["move_forward", "slight_left", "slight_right", "turn_left", "turn_right"]
    assert opened(_scene([], [box])) == ["turn_left", "turn_right"]
    assert opened(_scene([Pedestrian(-0.9, 1.6, "toward")])) == ["move_forward", "slight_right", "turn_right"]


def test_main_writes_json(facts, tmp_path):
    out = tmp_path / "vis.json"
    args = ["--scenes", "48", "--heldout", "24", "--size", "32", "--epochs", "1", "--batch-size", "16"]
    data = run_check(out, *args)
    assert (data["profile"], data["image_size"]) == ("smoke", 32)
    assert data["scenes"]["train"] == 48 and data["scenes"]["heldout"] == 24
    assert set(data["facts"]) == set(facts.FACTS)
    for name, f in data["facts"].items():
        assert 0 <= f["accuracy"] <= 1 and 0 <= f["majority"] <= 1
        assert f["classes"] == list(facts.FACTS[name][0])
        assert sum(f["heldout_counts"].values()) == 24
        assert f["beats_majority"] == ((1 - f["accuracy"]) <= 0.5 * (1 - f["majority"]) and f["majority"] < 1)
    assert "accuracy_by_depth" in data["facts"]["p1_facing"]
    assert isinstance(data["probe"], str) and "seconds" not in data
    again = run_check(tmp_path / "again.json", *args)                 # deterministic, byte for byte
    assert (tmp_path / "again.json").read_bytes() == out.read_bytes()
    assert {k: f["accuracy"] for k, f in again["facts"].items()} == \
        {k: f["accuracy"] for k, f in data["facts"].items()}


def test_tower_features_are_what_the_projector_reads(stage_env):
    """``--tower`` on a VLM folder probes the tensor LLaVA's projector is fed: projecting the
    features gives the model's own image features."""
    import torch
    from transformers import LlavaForConditionalGeneration

    tower, vision, layer = vt.load(stage_env["align"])
    assert (vision, layer) == ("siglip", -1)
    (_, x, _), _ = vis.make_split(1009, 3, 0, 32)
    from socialnav_moe.train.vision.tower import normalize_images, tower_features
    feats = tower_features(tower, x.transpose(0, 2, 3, 1), vision, kind="tokens", layer=layer)
    model = LlavaForConditionalGeneration.from_pretrained(str(stage_env["align"])).eval()  # its tower and projector
    with torch.no_grad():
        own = model.model.get_image_features(
            pixel_values=normalize_images(x.transpose(0, 2, 3, 1), "siglip"),
            vision_feature_layer=-1, vision_feature_select_strategy="full").pooler_output
        projected = model.model.multi_modal_projector(feats.view(3, 16, -1))
    torch.testing.assert_close(projected, torch.stack(list(own)))


def test_tower_probe_writes_json(facts, stage_env, tmp_path):
    tower_dir = stage_env["root"] / "pv" / "tower"
    args = ["--scenes", "32", "--heldout", "16", "--epochs", "1", "--batch-size", "16", "--tower", tower_dir]
    data = run_check(tmp_path / "tower.json", *args)
    assert data["tower"] == str(tower_dir) and "hidden_states[-1]" in data["probe"]
    assert "512 values" in data["probe"]                       # 16 tokens x hidden 32
    assert set(data["facts"]) == set(facts.FACTS)
    assert {k: f["accuracy"] for k, f in run_check(tmp_path / "again.json", *args)["facts"].items()} == \
        {k: f["accuracy"] for k, f in data["facts"].items()}


def test_tower_probe_refuses_a_folder_without_a_tower(tmp_path):
    (tmp_path / "config.json").write_text('{"model_type": "phi"}')
    with pytest.raises(InputError, match="config.json model_type 'phi' is not a SigLIP/CLIP"):
        vt.load(tmp_path)
