"""check-description: a model's own description scored fact by fact."""

import json

import pytest

from socialnav_moe import cli
from socialnav_moe.checks import description
from socialnav_moe.checks.parse import parse
from socialnav_moe.errors import InputError


@pytest.fixture(scope="module")
def df():
    return description


REF = ("The robot is on an outdoor walkway on a cloudy day. I see a pedestrian standing still "
       "with their back to the robot on the right, about 3 meters away. I also see a trash bin "
       "slightly to the right, about 5 meters away. The robot has room to move straight ahead, "
       "make a slight left, make a slight right or turn left.")
WRONG_SIDE = REF.replace("robot on the right, about 3", "robot on the left, about 3")
PRED = "The person on the right, about 3 m away, will probably remain in place."


def _record(perception: str, prediction: str = PRED, ref: str = REF) -> dict:
    return {"turns": [
        {"kind": "perception", "answer": perception, "reference": ref},
        {"kind": "prediction", "answer": prediction, "reference": PRED},
        {"kind": "action", "answer": "x", "reference": "y"}]}


def test_the_annotated_description_agrees_on_every_fact(df):
    scores = df.score([_record(REF)])
    assert scores and all(v == {"accuracy": 1.0, "n": 1} for v in scores.values())
    assert {"person_side", "person_distance", "obstacle_kind", "free_space"} <= set(scores)


def test_a_person_on_the_wrong_side_costs_that_fact_only(df):
    scores = df.score([_record(WRONG_SIDE), _record(REF)])
    wrong = {f for f, v in scores.items() if v["accuracy"] < 1}
    assert wrong == {"person_side", "all_stated"}
    assert scores["person_side"] == {"accuracy": 0.5, "n": 2}
    assert df.place_errors([_record(WRONG_SIDE), _record(REF)]) == \
        {"mirrored": 0.5, "another_person": 0.0, "bearing": 0.0}


def test_naming_the_farther_person_first_is_another_person(df):
    near = "I see a pedestrian standing still facing the robot slightly to the left, about 2 meters away."
    far = "I see a pedestrian walking away from the robot on the right, about 6 meters away."
    ref = parse({"perception": f"{near} {far.replace('I see', 'I also see')}"})
    own = parse({"perception": f"{far} {near.replace('I see', 'I also see')}"})
    assert df.side_error(own, ref) == "another_person"
    assert df.side_error(ref, ref) is None
    ahead = parse({"perception": near.replace("slightly to the left", "directly ahead")})
    assert df.side_error(ahead, ref) == "bearing"


def test_a_description_without_a_person_leaves_the_person_facts_out(df):
    no_one = REF.replace("I see a pedestrian standing still with their back to the robot on "
                         "the right, about 3 meters away. I also see", "I see")
    scores = df.score([_record(no_one)])
    assert not any(f.startswith("person_") for f in scores)
    assert scores["people"]["accuracy"] == 0.0 and scores["obstacle_side"]["accuracy"] == 1.0


def test_cli_writes_json_and_refuses_single_turn_predictions(df, tmp_path, capsys):
    good, bad = tmp_path / "p.jsonl", tmp_path / "single.jsonl"
    good.write_text(json.dumps(_record(WRONG_SIDE)) + "\n")
    out = tmp_path / "out.json"
    assert cli.main(["check-description", str(good), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["pooled"]["facts"]["person_side"] == {"accuracy": 0.0, "n": 1}
    assert res["files"][str(good)]["person_place_errors"]["mirrored"] == 1.0
    bad.write_text(json.dumps({"turns": [{"kind": "action", "answer": "a", "reference": "b"}]}) + "\n")
    with pytest.raises(InputError, match=r"single.jsonl:line 1: no perception"):
        df.main(cli.build_parser().parse_args(["check-description", str(bad), "--out", str(tmp_path / "x.json")]),
                None)
    assert not (tmp_path / "x.json").exists()


def test_a_move_left_out_of_the_free_space_costs_that_move_only(df):
    """The annotation names its open moves one by one: each is a fact of its own."""
    fewer = REF.replace("make a slight right or turn left.", "or make a slight right.")
    scores = df.score([_record(fewer), _record(REF)])
    wrong = {f for f, v in scores.items() if v["accuracy"] < 1}
    assert wrong == {"room_turn_left", "free_space", "all_stated"}
    assert {f"room_{m}" for m in ("move_forward", "slight_left", "slight_right", "turn_left",
                                  "turn_right")} <= set(scores)
    unstated = REF.replace(" The robot has room to move straight ahead, make a slight left, make a "
                           "slight right or turn left.", "")
    assert not any(f.startswith("room_") for f in df.score([_record(unstated, ref=unstated)]))
