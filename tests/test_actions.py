"""The action parser: a table of phrasings, and every template the generator produces."""

import itertools

import pytest

from socialnav_moe.data import conversations as C
from socialnav_moe.data.scene_model import DIRECTIONS, SPEEDS
from socialnav_moe.evaluate.actions import parse_action, parse_direction, parse_speed, score

TABLE = [
    # generator-style answers
    ("The robot should move forward at a fast speed.", ("move forward", "fast")),
    ("The best action is to continue to move forward at a moderate pace.", ("move forward", "moderate")),
    ("It should make a slight left turn while keeping a slow speed.", ("slight left", "slow")),
    ("The robot needs to take a slight right at a moderate speed.", ("slight right", "moderate")),
    ("Next, the robot should turn left to go around at a slow pace.", ("turn left", "slow")),
    ("The robot should turn right here at a fast speed.", ("turn right", "fast")),
    ("The robot should slow down and come to a stop.", ("stop", "slow")),
    # synonyms: forward
    ("Go straight ahead slowly.", ("move forward", "slow")),
    ("Continue forward at a walking pace.", ("move forward", "moderate")),
    ("Keep going, quickly.", ("move forward", "fast")),
    ("Proceed straight at a normal speed.", ("move forward", "moderate")),
    ("Move ahead carefully.", ("move forward", "slow")),
    # synonyms: slight vs full turns
    ("Veer right at a moderate speed.", ("slight right", "moderate")),
    ("Bear to the left slowly.", ("slight left", "slow")),
    ("Turn slightly right and keep a moderate pace.", ("slight right", "moderate")),
    ("Turn right slightly, moving quickly.", ("slight right", "fast")),
    ("Make a slight right turn.", ("slight right", None)),
    ("Move a bit to the left at a slow speed.", ("slight left", "slow")),
    ("Keep to the right of the oncoming person at a moderate pace.", ("slight right", "moderate")),
    ("Move forward and slightly to the right, slowly.", ("slight right", "slow")),
    ("Make a sharp right turn slowly.", ("turn right", "slow")),
    ("Take a left at a brisk pace.", ("turn left", "fast")),
    ("Steer to the left quickly.", ("turn left", "fast")),
    ("Turn to the right at medium speed.", ("turn right", "moderate")),
    ("A right turn at a high speed is best.", ("turn right", "fast")),
    # third-person verbs, as a model may answer
    ("The robot proceeds forward at a moderate speed.", ("move forward", "moderate")),
    ("It continues straight ahead slowly.", ("move forward", "slow")),
    ("The robot advances quickly.", ("move forward", "fast")),
    # synonyms: stop
    ("Halt.", ("stop", "slow")),
    ("Wait for the person to cross.", ("stop", "slow")),
    ("The robot should stand still until the group moves.", ("stop", "slow")),
    ("Stop and let the pedestrian pass.", ("stop", "slow")),
    ("Don't move.", ("stop", "slow")),
    # the first action named wins
    ("Stop first, then move forward slowly.", ("stop", "slow")),
    ("Turn left at a fast speed rather than moving forward slowly.", ("turn left", "fast")),
    # nothing recognisable
    ("I am not sure.", (None, None)),
    ("", (None, None)),
    ("Go fast.", (None, "fast")),
]


@pytest.mark.parametrize("text,expected", TABLE)
def test_parse_action_table(text, expected):
    assert parse_action(text) == expected


def test_case_and_punctuation_do_not_matter():
    assert parse_action("THE ROBOT SHOULD MAKE A SLIGHT-RIGHT TURN AT A MODERATE PACE!") == \
        ("slight right", "moderate")
    assert parse_direction("turn   left") == "turn left"
    assert parse_speed("Quickly!") == "fast"


def test_every_generator_template_parses_to_its_action():
    """Every lead x direction phrase x speed phrase x speed the generator can write."""
    for lead in C.ACTION_LEADS:
        for direction, phrases in C.DIRECTION_PHRASES.items():
            for phrase, template, speed in itertools.product(phrases, C.SPEED_PHRASES, SPEEDS):
                text = lead.format(f"{phrase} {template.format(speed)}")
                assert parse_action(text) == (direction, speed), text
        for phrase in C.STOP_PHRASES:
            assert parse_action(lead.format(phrase)) == ("stop", "slow")


def test_outputs_are_in_the_vocabulary():
    for text, _ in TABLE:
        d, s = parse_action(text)
        assert d is None or d in DIRECTIONS
        assert s is None or s in SPEEDS


def test_score():
    s = score([("stop", "slow"), ("stop", "fast"), (None, None)],
              [("stop", "slow"), ("stop", "slow"), ("turn left", "slow")])
    assert s == {"n": 3, "left_out": 0, "exact": 1 / 3, "direction": 2 / 3, "speed": 1 / 3}


def test_unparseable_is_never_correct():
    """(None, None) against an unparseable reference was a hit; now the reference is left out."""
    s = score([(None, None), (None, None), ("stop", None)],
              [(None, None), ("stop", "slow"), ("stop", None)])
    assert s == {"n": 1, "left_out": 2, "exact": 0.0, "direction": 0.0, "speed": 0.0}
    # a prediction missing a part is never right on that part, nor exactly right
    s = score([("stop", None), (None, "slow")], [("stop", "slow"), ("stop", "slow")])
    assert s == {"n": 2, "left_out": 0, "exact": 0.0, "direction": 0.5, "speed": 0.5}
    assert score([(None, None)], [(None, None)]) == \
        {"n": 0, "left_out": 1, "exact": None, "direction": None, "speed": None}
