"""check-stated-facts and its helpers (checks.parse, checks.decide): the parser and the planner
on a hand-written dialogue, and the JSON of a tiny run."""

import json

import numpy as np
import pytest
from conftest import CONFIG

from socialnav_moe import cli
from socialnav_moe.checks import decide as sd
from socialnav_moe.checks import parse as sp
from socialnav_moe.data import planner, synth
from socialnav_moe.data.scene_model import MOVES


def _record(perception, prediction, reasoning, action="The robot should stop.",
            explanation="Because."):
    answers = [perception, prediction, reasoning, action, explanation]
    questions = ["<image>\nWhat do you see?", "How will the people in the scene move?",
                 "Which social norms apply in this situation?", "What should the robot do next?",
                 "Can you explain why?"]
    conv = []
    for q, a in zip(questions, answers):
        conv += [{"from": "human", "value": q}, {"from": "gpt", "value": a}]
    return {"id": "hand-0", "image": "hand-0.png", "conversations": conv,
            "meta": {"turn_kinds": ["perception", "prediction", "reasoning", "action",
                                    "explanation"]}}


def test_parser_reads_a_hand_written_dialogue():
    rec = _record(
        "The robot is in a hallway with dim lighting. I see a pedestrian approaching the robot "
        "directly ahead, roughly 5 meters away. I also see a conversational group of three on "
        "the left, about 3 meters away. I can also see a cart slightly to the right, around 2 "
        "meters from the robot. I also see someone standing with their back to the robot on "
        "the right, about 6 meters away. The robot has room to make a slight left or turn right.",
        "The person directly ahead, about 5 m away, will keep approaching and meet the robot in "
        "about 2 seconds. The group on the left, about 3 m away, is expected to remain standing "
        "together. The person on the right, about 6 m away, is likely to stay where they are.",
        "Proxemics: the robot should not come too close to anyone. When meeting an oncoming "
        "person, the robot should keep to the right.",
        action="The robot should move forward at a fast speed.")
    answers = sp.stated_answers(rec)
    assert set(answers) == {"perception", "prediction", "reasoning"}   # action turn unread
    facts = sp.parse(answers)
    assert facts["setting"] == "corridor"
    assert facts["norms"] == ["proxemics", "pass_right"]
    assert facts["free"] == {"move forward": False, "slight left": True, "turn left": False,
                             "slight right": False, "turn right": True}
    person, group, cart, standing = facts["entities"]
    assert person == {"kind": "person", "walking": True, "facing": "toward", "crossing": False,
                      "bearing": "ahead", "side": None, "distance": 5.0, "forecast": "meet",
                      "seconds": 2.0}
    assert group == {"kind": "group", "n": 3, "bearing": "side", "side": "left",
                     "distance": 3.0, "forecast": "stay"}
    assert cart == {"kind": "obstacle", "what": "cart", "bearing": "slight", "side": "right",
                    "distance": 2.0}
    assert standing["walking"] is False and standing["facing"] == "away"
    action, steps, scene = sd.decide(facts)
    assert action[0] in ("slight right", "turn right", "stop")    # pass_right: never left
    assert len(scene.pedestrians) == 5 and len(scene.obstacles) == 1


def test_decisions_that_the_statement_fixes():
    crossing = sp.parse(sp.stated_answers(_record(
        "The robot is on an outdoor walkway at dusk. I see someone crossing from left to right "
        "slightly to the left, about 2 meters away.",
        "The person slightly to the left, about 2 m away, will cross the robot's path in about "
        "1 second.",
        "A person is about to cross in front, so the robot should yield and let them pass.")))
    assert crossing["entities"][0]["crossing"] and crossing["free"] == dict.fromkeys(MOVES)  # unstated
    assert sd.decide(crossing)[0] == ("stop", "slow")
    clear = sp.parse(sp.stated_answers(_record(
        "The robot is on a paved footpath in daylight. There are no people or obstacles nearby. "
        "There is room to move straight ahead.",
        "Nothing in the scene is expected to move.",
        "The path ahead is clear, so the robot can keep up its speed.")))
    assert clear["entities"] == [] and clear["norms"] == ["clear_path"]
    assert sd.decide(clear)[0] == ("move forward", "fast")
    assert sd.decide(clear, geometry=False)[0] == ("move forward", "fast")
    # a free-space sentence naming moves gives one flag per move
    moves = sp.free_space("There is room to make a slight left or turn right.")
    assert moves == {"move forward": False, "slight left": True, "turn left": False,
                     "slight right": False, "turn right": True}


@pytest.mark.parametrize("stream", [synth.FINETUNE, synth.PRETRAIN])
def test_the_stated_decision_on_the_true_scene_is_the_planners(stream):
    """planner_steps with nothing overridden is the planner's own trace, and the free space the
    dialogue states is what the planner found open."""
    from socialnav_moe.data import conversations

    for i in range(60):
        scene = synth.draw_scene(7, stream, i, set())[0]
        assert sd.planner_steps(scene) == planner.trace(scene)
        text = conversations.perception(scene, np.random.default_rng(i))
        free = sp.parse({"perception": text})["free"]
        assert [m for m in MOVES if free[m]] == planner.open_moves(scene)


def test_tiny_run_writes_the_json(tmp_path):
    out = tmp_path / "stated_facts.json"
    assert cli.main(["check-stated-facts", "--config", CONFIG, "--profile", "smoke", "--n-train", "24",
                     "--n-val", "8", "--samples", "3", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["profile"] == "smoke" and res["sizes"] == {"train": 24, "val": 8}
    assert res["stated_turns"] == ["perception", "prediction", "reasoning"]
    assert res["planner_speed_breakpoints_m"]["no_caution"]       # thresholds found
    block = res["classifier"]["train_24"]
    for name in ("majority", "bow_logreg", "bow_tree", "facts_tree"):
        assert set(block[name]) >= {"exact", "direction", "speed"}
        assert all(0.0 <= block[name][k] <= 1.0 for k in ("exact", "direction", "speed"))
    for key in ("rules", "rules_stated_only"):
        for split, n in (("val", 8), ("train", 24)):
            b = res[key][split]
            assert b["n"] == n and 0.0 <= b["exact"] <= 1.0
            assert b["norms_parsed_exactly"] == 1.0 and b["mirror_matches_planner"] == 1.0
            assert sum(b["causes"].values()) == round(n * (1 - b["exact"]))
            assert all(set(v) <= {"n", "failures"} for v in b["per_norm"].values())
            for ex in b["examples"]:
                assert {"id", "label", "rules", "cause", "stated", "planner_used"} <= set(ex)
    det = res["determinacy"]
    assert det["n"] == 8 and 0.0 <= det["decided_fraction"] <= det["ceiling"] <= 1.0
    assert "seconds" not in res                                    # timings are printed: rebuilds are byte-identical
