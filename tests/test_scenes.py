"""Scene model, social planner, simulator, renderer and dialogue of the synthetic data set."""

import collections
import json

import numpy as np
import pytest

from socialnav_moe import config
from socialnav_moe.data import conversations as C
from socialnav_moe.data import draw as R
from socialnav_moe.data import planner as PL
from socialnav_moe.data import scene_model as SM
from socialnav_moe.data import scenes as S


def scene(*people, obstacles=(), setting="walkway", half_width=2.5):
    return SM.Scene(setting, half_width, "day", 0.0, tuple(people), tuple(obstacles))


def annotated(sc, n=40):
    return [PL.plan(sc, np.random.default_rng(i))[0] for i in range(n)]


GROUP_AHEAD = scene(SM.Pedestrian(-0.4, 3.0, "right", group=0),
                    SM.Pedestrian(0.4, 3.0, "left", group=0))
CLEAR = scene()
CROSSING = scene(SM.Pedestrian(-1.0, 2.2, "right", 1.2))
ONCOMING = scene(SM.Pedestrian(0.0, 5.0, "toward", 1.2))
STANDING = scene(SM.Pedestrian(0.0, 1.6, "toward"))


@pytest.fixture(scope="module")
def sampled():
    out = []
    for i in range(600):
        rng = np.random.default_rng(np.random.SeedSequence(11, spawn_key=(i,)))
        sc = S.sample_scene(rng)
        action, norms = PL.plan(sc, rng)
        out.append((sc, action, norms, rng))
    return out


# ----------------------------------------------------------------------------- planner
def test_group_ahead_is_not_cut_through():
    assert not any(d == "move forward" for d, _ in PL.acceptable_actions(GROUP_AHEAD))
    assert all(d != "move forward" for d, _ in annotated(GROUP_AHEAD))
    assert "group_no_cut" in PL.plan(GROUP_AHEAD, np.random.default_rng(0))[1]


def test_clear_path_keeps_moving_forward():
    assert {a for a in annotated(CLEAR)} <= {("move forward", "moderate"), ("move forward", "fast")}
    assert PL.plan(CLEAR, np.random.default_rng(0))[1] == ["clear_path"]


def test_yields_to_a_crossing_person():
    assert all(d == "stop" or s == "slow" for d, s in annotated(CROSSING))
    assert PL.analyse(CROSSING).preferred == ("stop", "slow")
    assert "yield_crossing" in PL.analyse(CROSSING).norms


def test_passes_an_oncoming_person_on_the_right():
    a = PL.analyse(ONCOMING)
    assert any(d in ("slight right", "turn right") for d, _ in a.acceptable)
    assert a.preferred[0] != "slight left"
    assert not any(d in ("slight left", "turn left") for d, _ in a.acceptable)
    assert "pass_right" in a.norms


def test_annotated_action_is_always_acceptable(sampled):
    for sc, action, norms, _ in sampled:
        assert action in PL.acceptable_actions(sc)
        assert norms and set(norms) <= set(SM.NORMS)
        assert action[0] in SM.DIRECTIONS and action[1] in SM.SPEEDS


def test_situations_and_actions_are_balanced(sampled):
    directions = collections.Counter(a[0] for _, a, _, _ in sampled)
    speeds = collections.Counter(a[1] for _, a, _, _ in sampled)
    n = len(sampled)
    assert set(directions) == set(SM.DIRECTIONS) and set(speeds) == set(SM.SPEEDS)
    assert max(directions.values()) <= 0.35 * n
    assert max(collections.Counter(a for _, a, _, _ in sampled).values()) <= 0.35 * n
    assert min(speeds.values()) >= 0.1 * n
    assert set(sc.situation for sc, *_ in sampled) == set(S.SITUATIONS)
    assert all(len(sc.pedestrians) <= SM.MAX_PEOPLE for sc, *_ in sampled)


def test_scene_round_trips_through_json(sampled):
    for sc, *_ in sampled[:50]:
        assert SM.Scene.from_dict(json.loads(json.dumps(sc.to_dict()))) == sc


# ----------------------------------------------------------------------------- simulator
def test_forward_into_a_standing_person_is_unsafe_and_stop_is_not():
    forward = SM.simulate(STANDING, ("move forward", "fast"))
    assert forward["collision"] and forward["intrusion"]
    assert not any(SM.simulate(STANDING, ("stop", "slow")).values())


def test_walking_through_a_group_cuts_it():
    assert SM.simulate(GROUP_AHEAD, ("move forward", "fast"), horizon_s=3.0)["group_cut"]
    assert not SM.simulate(GROUP_AHEAD, ("turn right", "slow"), horizon_s=3.0)["group_cut"]


def test_annotated_actions_are_safer_than_always_forward(sampled):
    busy = [(sc, a) for sc, a, _, _ in sampled if sc.situation != "clear"]
    unsafe = lambda sc, a: any(SM.simulate(sc, a).values())
    planner = sum(unsafe(sc, a) for sc, a in busy)
    forward = sum(unsafe(sc, ("move forward", "moderate")) for sc, _ in busy)
    assert planner < 0.2 * forward


# ----------------------------------------------------------------------------- render
@pytest.mark.parametrize("size", [32, 64])
def test_render_shape_and_type(sampled, size):
    img = R.render(sampled[0][0], size)
    assert img.shape == (size, size, 3) and img.dtype == np.uint8


def test_facing_left_and_right_look_different():
    left = R.render(scene(SM.Pedestrian(0.0, 2.5, "left", 1.0)), 64)
    right = R.render(scene(SM.Pedestrian(0.0, 2.5, "right", 1.0)), 64)
    assert np.abs(left.astype(int) - right.astype(int)).sum() > 500


def test_walking_and_standing_look_different():
    walking = R.render(scene(SM.Pedestrian(0.0, 2.5, "toward", 1.2)), 64)
    standing = R.render(scene(SM.Pedestrian(0.0, 2.5, "toward")), 64)
    assert (walking != standing).any(axis=-1).sum() > 10


def test_nearer_person_covers_more_pixels():
    empty = R.render(CLEAR, 64)
    def covered(y):
        return (R.render(scene(SM.Pedestrian(0.0, y, "toward")), 64) != empty).any(axis=-1).sum()
    assert covered(2.0) > 2 * covered(5.0) > 0


# ----------------------------------------------------------------------------- dialogue
@pytest.fixture(scope="module")
def action_regex():
    from socialnav_moe.settings import profile_settings

    return profile_settings(config.load("config.yaml"), "smoke").action_regex


def test_only_action_questions_match_the_config_regex(action_regex):
    for kind, questions in C.QUESTIONS.items():
        for q in questions:
            assert bool(action_regex.search(q)) == (kind == "action"), q


def test_dialogue_layout(sampled, action_regex):
    for sc, action, norms, rng in sampled[:100]:
        turns, kinds = C.dialogue(sc, action, norms, rng)
        assert kinds == list(C.TURN_KINDS) and len(turns) == 2 * len(kinds)
        assert [t["from"] for t in turns] == ["human", "gpt"] * len(kinds)
        assert turns[0]["value"].startswith("<image>\n")
        assert sum("<image>" in t["value"] for t in turns) == 1
        humans = [t["value"] for t in turns[::2]]
        assert [bool(action_regex.search(h)) for h in humans] == [k == "action" for k in kinds]
        answer = turns[2 * kinds.index("action") + 1]["value"]
        assert action[0] in answer and action[1] in answer.replace(".", " ").split()


@pytest.mark.parametrize("direction", SM.DIRECTIONS)
def test_action_sentence_names_direction_and_speed(direction):
    speeds = ["slow"] if direction == "stop" else SM.SPEEDS
    for speed in speeds:
        texts = {C.action_sentence((direction, speed), np.random.default_rng(i)) for i in range(30)}
        assert len(texts) == 1   # one wording per action: the hard reward is reachable
        for t in texts:
            words = t.lower().replace(".", " ").replace(",", " ").split()
            assert direction in t and speed in words, t


def test_wording_varies_and_caption_is_shorter(sampled):
    sc, action, norms, _ = sampled[1]
    texts = {C.dialogue(sc, action, norms, np.random.default_rng(i))[0][1]["value"]
             for i in range(10)}
    assert len(texts) > 3
    for sc, action, norms, rng in sampled[:50]:
        turns, _ = C.dialogue(sc, action, norms, rng)
        assert len(C.caption(sc, rng)) < sum(len(t["value"]) for t in turns)


def test_stated_open_moves_reads_back_the_free_space_sentence(sampled):
    for sc, _, _, rng in sampled[:80]:
        assert C.stated_open_moves(C.perception(sc, rng)) == tuple(PL.open_moves(sc))
    assert C.stated_open_moves("The robot has room to fly or turn left.") is None
    assert C.stated_open_moves("I see a bench.") is None
    assert C.stated_open_moves(C.NO_FREE_SPACE[1]) == ()


def test_caption_states_the_free_space_and_never_the_action(sampled):
    for sc, action, _, rng in sampled[:50]:
        text = C.caption(sc, rng)
        moves = PL.open_moves(sc)
        assert all(C.MOVE_PHRASES[m] in text for m in moves), text
        assert C.action_sentence(action, rng) not in text


def test_preferred_annotator_is_the_planners_choice_and_keeps_the_wording():
    sc = GROUP_AHEAD
    a = PL.analyse(sc)
    assert len(a.acceptable) > 1  # so the sampled annotator has a choice to make
    picks = {PL.annotate(a, np.random.default_rng(i), "preferred") for i in range(30)}
    assert picks == {a.preferred}
    sampled = {PL.annotate(a, np.random.default_rng(i), "sampled") for i in range(200)}
    assert a.preferred in sampled and len(sampled) > 1
    # both draw one number, so whatever is drawn next is the same
    r1, r2 = np.random.default_rng(7), np.random.default_rng(7)
    PL.annotate(a, r1, "preferred"), PL.annotate(a, r2, "sampled")
    assert r1.random() == r2.random()
    with pytest.raises(ValueError):
        PL.annotate(a, r1, "majority")
