"""Scene -> SNEI-style multi-turn dialogue (and a short perception caption), with paraphrases.

A dialogue is five human/gpt pairs in a fixed order of kinds (TURN_KINDS): what the robot sees,
how people will move, which social norms apply, what to do next, and why. Every sentence is
built from the scene state; wording is drawn from several templates and synonyms by the rng.
"""

from __future__ import annotations

import math
import re

import numpy as np

from socialnav_moe.data.planner import open_moves
from socialnav_moe.data.scene_model import Pedestrian, Scene

TURN_KINDS = ("perception", "prediction", "reasoning", "action", "explanation")

QUESTIONS = {
    "perception": ["What do you see?", "What do you see in front of the robot?",
                   "Describe the scene in front of the robot.", "What is in the robot's view?",
                   "Can you describe the surroundings of the robot?"],
    "prediction": ["How will the people in the scene move?",
                   "What are the pedestrians likely to do in the next few seconds?",
                   "Predict how the people around the robot will move.",
                   "How do you expect the scene to change in the next moments?"],
    "reasoning": ["Which social norms apply in this situation?", "What social rules matter here?",
                  "Which norms of socially compliant navigation are relevant here?",
                  "What must the robot keep in mind in this situation?"],
    "action": ["What should the robot do next?", "What should the robot do?",
               "What action should the robot take?", "What is the robot's next action?",
               "What would be the robot's next move?", "How should the robot proceed?",
               "How should the robot navigate here?"],
    "explanation": ["Why is that the right choice?", "Can you explain why?",
                    "What is the reason for this decision?",
                    "Why is this behaviour socially appropriate?"],
}

LIGHT_WORDS = {
    "walkway": {"day": ["in daylight", "on a sunny day"], "overcast": ["under an overcast sky",
                "on a cloudy day"], "dusk": ["at dusk", "in the evening light"],
                "night": ["at night", "in the dark"]},
    "corridor": {"day": ["in bright light", "that is well lit"], "overcast": ["in flat, even "
                 "light", "with diffuse lighting"], "dusk": ["in warm, dim light",
                 "with dim lighting"], "night": ["in very low light", "that is dark"]},
}
PLACE_WORDS = {"walkway": [("on", "an outdoor walkway"), ("on", "a paved footpath")],
               "corridor": [("in", "an indoor corridor"), ("in", "a hallway")]}
PERSON = ["a person", "a pedestrian", "someone"]
NUMBERS = {2: "two", 3: "three", 4: "four", 5: "five"}

# One wording per action (issue 14): every token of the action answer then carries the direction
# or the speed, and the hard reward of eq. 6 (exact match) is reachable. The lists keep the shape
# of a varied generator (``_pick`` still draws, so the rest of each dialogue is worded as before);
# evaluate.actions still parses free-form answers such as SNEI's.
DIRECTION_PHRASES = {
    "move forward": ["move forward"],
    "slight left": ["make a slight left"],
    "slight right": ["make a slight right"],
    "turn left": ["turn left"],
    "turn right": ["turn right"],
}
SPEED_PHRASES = ["at a {} speed"]
STOP_PHRASES = ["slow down and stop"]
ACTION_LEADS = ["The robot should {}."]
GERUNDS = {"move forward": "moving forward", "slight left": "a slight left",
           "slight right": "a slight right", "turn left": "turning left",
           "turn right": "turning right", "stop": "stopping"}

NORM_SENTENCES = {
    "clear_path": ["The path ahead is clear, so the robot can keep up its speed.",
                   "Nothing blocks the way, so there is no reason to slow down or swerve."],
    "proxemics": ["The robot must respect people's personal space and keep a comfortable "
                  "distance.", "Proxemics: the robot should not come too close to anyone."],
    "pass_right": ["Someone is coming toward the robot, and the convention is to pass on the "
                   "right.", "When meeting an oncoming person, the robot should keep to the "
                   "right."],
    "group_no_cut": ["People talking in a group should never be walked through; the robot must "
                     "go around them.", "The robot must not cut through the conversational "
                     "group."],
    "yield_crossing": ["A person is about to cross in front, so the robot should yield and let "
                       "them pass.", "The crossing pedestrian has the right of way."],
    "slow_near_crowd": ["With several people nearby, the robot should move slowly.",
                        "Near a crowd, a low speed is the polite and safe choice."],
    "obstacle_avoid": ["An obstacle blocks the way forward, so the robot has to steer around it.",
                       "The robot needs to avoid the static obstacle in its path."],
}
NORM_PURPOSES = {
    "yield_crossing": ["lets the person cross safely first", "gives the crossing person the "
                       "right of way"],
    "group_no_cut": ["goes around the group without interrupting their conversation",
                     "keeps the robot from cutting through the group"],
    "pass_right": ["passes the oncoming person on the right", "keeps to the right of the person "
                   "coming toward the robot"],
    "obstacle_avoid": ["steers around the obstacle with room to spare", "avoids the obstacle "
                       "safely"],
    "slow_near_crowd": ["keeps the robot calm and predictable near the crowd", "avoids rushing "
                        "past people"],
    "proxemics": ["keeps a respectful distance from people", "respects everyone's personal "
                  "space"],
    "clear_path": ["makes efficient progress along the free path", "keeps the robot moving "
                   "efficiently while nobody is in the way"],
}
STOP_PURPOSES = ["waits until there is room to pass safely", "keeps everyone safe until the way "
                 "is free"]
PRIORITY = ("yield_crossing", "group_no_cut", "pass_right", "obstacle_avoid", "slow_near_crowd",
            "proxemics", "clear_path")


def _pick(rng: np.random.Generator, options: list):
    return options[int(rng.integers(len(options)))]


def _cap(text: str) -> str:
    return text[:1].upper() + text[1:]


# ----------------------------------------------------------------------------- phrases
def bearing(x: float, y: float) -> str:
    """Where a point lies as seen by the robot: "directly ahead", "slightly to the left", ..."""
    angle = math.degrees(math.atan2(x, y))
    if abs(angle) < 8:
        return "directly ahead"
    side = "right" if angle > 0 else "left"
    return f"slightly to the {side}" if abs(angle) < 25 else f"on the {side}"


def distance(d: float, rng: np.random.Generator) -> str:
    metres = max(1, round(d))
    unit = "meter" if metres == 1 else "meters"
    return _pick(rng, [f"about {metres} {unit} away", f"roughly {metres} {unit} away",
                       f"around {metres} {unit} from the robot"])


def motion(p: Pedestrian, rng: np.random.Generator) -> str:
    """What a person is doing: standing (and facing), or walking and which way."""
    if not p.walking:
        facing = {"toward": "facing the robot", "away": "with their back to the robot",
                  "left": "facing left", "right": "facing right"}[p.facing]
        return f"{_pick(rng, ['standing', 'standing still'])} {facing}"
    if p.facing == "toward":
        return _pick(rng, ["walking toward the robot", "approaching the robot"])
    if p.facing == "away":
        return _pick(rng, ["walking away from the robot", "walking ahead in the same direction"])
    start, end = ("right", "left") if p.facing == "left" else ("left", "right")
    if p.x * p.velocity[0] < 0:
        return f"crossing from {start} to {end}"
    return f"walking to the {end}"


def _group_phrase(members: list[Pedestrian], rng: np.random.Generator) -> str:
    n = NUMBERS[len(members)]
    return _pick(rng, [f"a group of {n} people talking together",
                       f"{n} people standing together in conversation",
                       f"a conversational group of {n}"])


def entities(scene: Scene) -> list[tuple[float, str, object]]:
    """(distance, kind, thing) for every single person, group and obstacle, nearest first."""
    singles = [(p.distance, "person", p) for p in scene.pedestrians if p.group < 0
               or p.group not in scene.groups()]
    groups = [(min(m.distance for m in ms), "group", ms) for ms in scene.groups().values()]
    things = [(o.distance, "obstacle", o) for o in scene.obstacles]
    return sorted(singles + groups + things, key=lambda e: e[0])


def _where(thing, kind: str) -> tuple[float, float]:
    if kind == "group":
        return float(np.mean([m.x for m in thing])), float(np.mean([m.y for m in thing]))
    return thing.x, thing.y


def describe(d: float, kind: str, thing, rng: np.random.Generator) -> str:
    """One entity as a noun phrase with its place and distance."""
    x, y = _where(thing, kind)
    where = f"{bearing(x, y)}, {distance(d, rng)}"
    if kind == "person":
        return f"{_pick(rng, PERSON)} {motion(thing, rng)} {where}"
    if kind == "group":
        return f"{_group_phrase(thing, rng)} {where}"
    return f"a {thing.kind} {where}"


def _place(scene: Scene, rng: np.random.Generator) -> tuple[str, str]:
    """("on" | "in", the place and its lighting)."""
    prep, noun = _pick(rng, PLACE_WORDS[scene.setting])
    return prep, f"{noun} {_pick(rng, LIGHT_WORDS[scene.setting][scene.lighting])}"


# How the free-space sentence names each open move: the planner chooses among the moves, so the
# dialogue names each one (a side alone would leave a slight and a full turn apart).
MOVE_PHRASES = {"move forward": "move straight ahead", "slight left": "make a slight left",
                "slight right": "make a slight right", "turn left": "turn left", "turn right": "turn right"}


NO_FREE_SPACE = ["There is little free space around the robot.",
                 "No direction offers enough free space right now."]
_ROOM = re.compile(r"room to ([^.]*)\.")


def _free_space_sentence(scene: Scene, rng: np.random.Generator) -> str:
    moves = open_moves(scene)
    if not moves:
        return _pick(rng, NO_FREE_SPACE)
    names = [MOVE_PHRASES[m] for m in moves]
    listed = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]
    return _pick(rng, [f"There is room to {listed}.", f"The robot has room to {listed}."])


def stated_open_moves(text: str) -> tuple[str, ...] | None:
    """The open moves a perception answer states in the free-space sentence this generator writes
    (in MOVES order; ``()`` for "little free space"), None when it states none or an unknown move."""
    if any(s in text for s in NO_FREE_SPACE):
        return ()
    m = _ROOM.search(text)
    if m is None:
        return None
    names = [n.strip() for n in re.split(r",| or ", m.group(1)) if n.strip()]
    moves = {phrase: move for move, phrase in MOVE_PHRASES.items()}
    if any(n not in moves for n in names):
        return None
    return tuple(mv for mv in MOVE_PHRASES if mv in {moves[n] for n in names})


# ----------------------------------------------------------------------------- turns
def perception(scene: Scene, rng: np.random.Generator) -> str:
    """What the robot sees: the place, every person, group and obstacle, and the free space."""
    parts = ["The robot is {} {}.".format(*_place(scene, rng))]
    things = entities(scene)
    if not things:
        parts.append(_pick(rng, ["There are no people or obstacles nearby.",
                                 "Nobody is around and nothing is in the way."]))
    for i, (d, kind, thing) in enumerate(things):
        lead = _pick(rng, ["I can see", "I see"] if i == 0 else ["I also see", "I can also see"])
        parts.append(f"{lead} {describe(d, kind, thing, rng)}.")
    parts.append(_free_space_sentence(scene, rng))
    return " ".join(parts)


def _forecast(p: Pedestrian, rng: np.random.Generator) -> str:
    """How one person will move in the next seconds (they keep their velocity)."""
    if not p.walking:
        return _pick(rng, ["is likely to stay where they are", "will probably remain in place"])
    if p.facing == "toward":
        if abs(p.x) < 1.0:
            t = max(1, round(p.y / (p.speed + 0.9)))
            return f"will keep approaching and meet the robot in about {t} seconds"
        return f"will walk past the robot on its {'left' if p.x < 0 else 'right'} side"
    if p.facing == "away":
        return _pick(rng, ["will keep moving away from the robot", "will stay ahead of the robot"])
    if p.x * p.velocity[0] < 0:
        t = max(1, round(abs(p.x) / p.speed))
        return f"will cross the robot's path in about {t} {'second' if t == 1 else 'seconds'}"
    return f"will move further to the {p.facing}, away from the robot's path"


def prediction(scene: Scene, rng: np.random.Generator) -> str:
    """How each person and group will move in the next seconds."""
    parts = []
    for d, kind, thing in entities(scene):
        x, y = _where(thing, kind)
        where = f"{bearing(x, y)}, about {max(1, round(d))} m away,"
        if kind == "person":
            parts.append(f"The person {where} {_forecast(thing, rng)}.")
        elif kind == "group":
            parts.append(f"The group {where} " + _pick(
                rng, ["will most likely keep talking and stay in place.",
                      "is expected to remain standing together."]))
    if not parts:
        parts.append(_pick(rng, ["No one is around, so nothing is expected to move into the path.",
                                 "Nothing in the scene is expected to move."]))
    return " ".join(parts)


def reasoning(norms: list[str], rng: np.random.Generator) -> str:
    """One sentence per social norm that applies."""
    return " ".join(_pick(rng, NORM_SENTENCES[n]) for n in norms)


def action_sentence(action: tuple[str, str], rng: np.random.Generator) -> str:
    """The answer of the action turn, naming the direction and the speed words."""
    direction, speed = action
    if direction == "stop":
        verb = _pick(rng, STOP_PHRASES)
    else:
        pace = _pick(rng, SPEED_PHRASES).format(speed)
        verb = f"{_pick(rng, DIRECTION_PHRASES[direction])} {pace}"
    return _pick(rng, ACTION_LEADS).format(verb)


def explanation(action: tuple[str, str], norms: list[str], rng: np.random.Generator) -> str:
    """Why: the most important norm, and how the chosen action serves it."""
    main = min(norms, key=PRIORITY.index) if norms else "clear_path"
    direction, speed = action
    gerund = GERUNDS[direction] + ("" if direction == "stop" else f" at a {speed} speed")
    stopping_for_room = direction == "stop" and main != "yield_crossing"
    purpose = _pick(rng, STOP_PURPOSES if stopping_for_room else NORM_PURPOSES[main])
    return f"{_pick(rng, NORM_SENTENCES[main])} {_cap(gerund)} {purpose}."


def dialogue(scene: Scene, action: tuple[str, str], norms: list[str],
             rng: np.random.Generator) -> tuple[list[dict], list[str]]:
    """Five human/gpt pairs (LLaVA layout, ``<image>`` in the first turn) and their kinds."""
    answers = {"perception": perception(scene, rng), "prediction": prediction(scene, rng),
               "reasoning": reasoning(norms, rng), "action": action_sentence(action, rng),
               "explanation": explanation(action, norms, rng)}
    turns = []
    for i, kind in enumerate(TURN_KINDS):
        question = _pick(rng, QUESTIONS[kind])
        turns.append({"from": "human", "value": "<image>\n" + question if i == 0 else question})
        turns.append({"from": "gpt", "value": answers[kind]})
    return turns, list(TURN_KINDS)


def caption(scene: Scene, rng: np.random.Generator) -> str:
    """A perception caption (pretraining corpus): the place, every person, group and obstacle,
    and the free space, as a description would state them (never the action). The free space
    is what the action turns build on; 265 fine-tuning scenes alone do not teach it (issue 14)."""
    things = [_cap(describe(d, kind, thing, rng)) + "." for d, kind, thing in entities(scene)]
    # the free space second, so that a caption cut to a token budget keeps it
    parts = [_cap(_place(scene, rng)[1]) + ".", _free_space_sentence(scene, rng)]
    return " ".join(parts + (things or ["Nobody is around."]))
