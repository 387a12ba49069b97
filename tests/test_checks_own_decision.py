"""check-own-decision: the own-history action split into perception and decision errors."""

import json

import pytest

from socialnav_moe import cli
from socialnav_moe.checks import own_decision
from socialnav_moe.errors import InputError

CLEAR = ("The robot is on a paved footpath in daylight. There are no people or obstacles nearby. "
         "There is room to move straight ahead.",
         "Nothing in the scene is expected to move.",
         "The path ahead is clear, so the robot can keep up its speed.")
CROSSING = ("The robot is on an outdoor walkway at dusk. I see someone crossing from left to right "
            "slightly to the left, about 2 meters away. The robot has room to move straight ahead.",
            "The person slightly to the left, about 2 m away, will cross the robot's path in "
            "about 1 second.",
            "A person is about to cross in front, so the robot should yield and let them pass.")
FAST = "The robot should move forward at a fast speed."
STOP = "The robot should stop."


@pytest.fixture(scope="module")
def od():
    return own_decision


def _record(i: int, own: tuple[str, str, str], prediction: str, reference: str = FAST) -> dict:
    turns = [{"kind": k, "answer": a, "reference": a}
             for k, a in zip(("perception", "prediction", "reasoning"), own)]
    turns.append({"kind": "action", "answer": prediction, "reference": reference})
    return {"id": f"test-{i:04d}", "prediction": prediction, "reference": reference, "turns": turns}


RECORDS = [_record(0, CLEAR, FAST),                        # correct
           _record(1, CLEAR, STOP),                        # right description, wrong action
           _record(2, CROSSING, STOP),                     # wrong description, followed
           _record(3, CROSSING, "The robot should turn left at a moderate speed."),   # neither
           _record(4, CLEAR, FAST, reference="The robot should go."),                  # unscored
           _record(5, CLEAR, FAST)]                        # correct


def test_kinds_by_hand(od):
    fwd, stop, left = ("move forward", "fast"), ("stop", "slow"), ("turn left", "slow")
    assert od.kind(fwd, stop, fwd) == "correct"
    assert od.kind(stop, fwd, fwd) == "ignores_right_description"
    assert od.kind(stop, stop, fwd) == "follows_wrong_description"
    assert od.kind(left, stop, fwd) == "neither"
    assert od.kind((None, None), stop, fwd) == "neither"
    assert od.kind(fwd, fwd, ("move forward", None)) == "unscored"


def test_each_scene_gets_its_kind_and_the_shares_add_up(od, tmp_path):
    kinds = [od.classify(r)["kind"] for r in RECORDS]
    assert kinds == ["correct", "ignores_right_description", "follows_wrong_description",
                     "neither", "unscored", "correct"]
    path = tmp_path / "predictions.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in RECORDS))
    out = tmp_path / "own.json"
    assert cli.main(["check-own-decision", str(path), "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    rep = res["files"][str(path)]
    every = rep["slices"]["all"]
    assert every["n"] == 5 and every["unscored"] == 1
    assert every["action_accuracy"] == pytest.approx(2 / 5)
    assert every["described_accuracy"] == pytest.approx(3 / 5)     # scenes 0, 1 and 5
    assert every["follows_wrong_description"] == every["ignores_right_description"] == \
        every["neither"] == pytest.approx(1 / 5)
    assert sum(every[k] for k in od.KINDS) == pytest.approx(1.0)
    assert list(rep["slices"]) == ["all"]
    assert list(rep["per_action"]) == ["move forward, fast"]


def test_predictions_without_a_description_are_refused(od, tmp_path):
    path = tmp_path / "single.jsonl"
    rec = {"id": "test-0000", "prediction": FAST, "reference": FAST,
           "turns": [{"kind": "action", "answer": FAST, "reference": FAST}]}
    path.write_text(json.dumps(rec) + "\n")
    with pytest.raises(InputError, match="line 1"):
        od.main(cli.build_parser().parse_args(["check-own-decision", str(path), "--out", str(tmp_path / "x.json")]),
                None)
    assert not (tmp_path / "x.json").exists()


def test_the_facts_behind_a_wrong_implied_action_are_named(od):
    """A crossing described where the annotation has an empty path: the implied stop is wrong,
    and the people and the norms are the facts stated wrong; a right description names none."""
    wrong = _record(0, CROSSING, STOP)
    for turn, ref in zip(wrong["turns"], CLEAR):
        turn["reference"] = ref
    rows = [od.classify(wrong), od.classify(_record(1, CLEAR, FAST))]
    assert rows[0]["implied"] == ["stop", "slow"] and rows[1]["wrong_facts"] == []
    assert {"people", "norms"} <= set(rows[0]["wrong_facts"]) and "all_stated" not in rows[0]["wrong_facts"]
    mis = od.misdescribed(rows)
    assert mis["n"] == 1 and mis["facts"]["people"] == mis["facts"]["norms"] == 1.0
    assert od.misdescribed([rows[1]]) == {"n": 0, "facts": {}}


def test_described_if_takes_one_part_from_the_annotation(od):
    """A clear path described right, but with the crossing's norm: the norms taken from the
    annotation put the implied action right; the free space (already right) does not."""
    rec = _record(0, (CLEAR[0], CLEAR[1], CROSSING[2]), STOP)
    rec["turns"][2]["reference"] = CLEAR[2]
    row = od.classify(rec)
    assert row["implied"] == ["stop", "slow"] and row["wrong_facts"] == ["norms"]
    assert row["implied_if"]["norms"] == row["implied_if"]["free_space+norms"] == ["move forward", "fast"]
    assert row["implied_if"]["free_space"] == row["implied_if"]["people_and_obstacles"] == ["stop", "slow"]
    got = od.summarise([row, od.classify(_record(1, CLEAR, FAST))])
    assert got["described_accuracy"] == 0.5
    assert got["described_if"] == {"free_space": 0.5, "norms": 1.0, "free_space+norms": 1.0,
                                   "people_and_obstacles": 0.5}
