"""Reading the templated answers back into facts (the stated-facts, description and
own-decision checks).

:func:`parse` turns the perception, prediction and reasoning answers of a dialogue into
``{"setting", "entities", "free", "norms"}``; :func:`stated_answers` picks those answers out of
a record (the action and explanation answers are never read); :func:`signature` makes the facts
comparable.
"""

from __future__ import annotations

import json
import re

from socialnav_moe.data import conversations, snei
from socialnav_moe.data.scene_model import MOVES, NORMS, OBSTACLE_KINDS

STATED_KINDS = ("perception", "prediction", "reasoning")
# Where a bearing word puts a thing (degrees off the heading; mean of each band in the sampler).
BEARING_DEG = {"ahead": 0.0, "slight": 15.6, "side": 30.0}
NUMBER_WORDS = {w: n for n, w in conversations.NUMBERS.items()}
OBSTACLE_SIZES = {k: v for kinds in OBSTACLE_KINDS.values() for k, v in kinds.items()}


_NUM = r"(\d+(?:\.\d+)?)"
_BEARING_RE = re.compile(r"(directly ahead|slightly to the (left|right)|on the (left|right))"
                         r",\s*(?:about|roughly|around)\s+" + _NUM + r"\s*(?:meters?|m)\b")
_SENT_RE = re.compile(r"(?<=[.!?])\s+")


def sentences(text: str) -> list[str]:
    return [s.strip() for s in _SENT_RE.split(text.strip()) if s.strip()]


def _where(phrase: str) -> tuple[dict, int] | None:
    """{"bearing", "side", "distance"} of the last bearing+distance in ``phrase``, and its start."""
    hits = list(_BEARING_RE.finditer(phrase))
    if not hits:
        return None
    m = hits[-1]
    if m.group(1) == "directly ahead":
        bearing, side = "ahead", None
    else:
        bearing, side = ("slight", m.group(2)) if m.group(2) else ("side", m.group(3))
    return {"bearing": bearing, "side": side, "distance": float(m.group(4))}, m.start()


def _motion(head: str) -> dict:
    """Walking, facing and crossing from a person's motion words."""
    m = re.search(r"crossing from (left|right) to (left|right)", head)
    if m:
        return {"walking": True, "facing": m.group(2), "crossing": True}
    m = re.search(r"walking to the (left|right)", head)
    if m:
        return {"walking": True, "facing": m.group(1), "crossing": False}
    if re.search(r"walking toward|approaching", head):
        return {"walking": True, "facing": "toward", "crossing": False}
    if re.search(r"walking away|walking ahead", head):
        return {"walking": True, "facing": "away", "crossing": False}
    facing = ("toward" if "facing the robot" in head else "away" if "back to the robot" in head
              else "left" if "facing left" in head else "right" if "facing right" in head
              else None)
    return {"walking": False, "facing": facing, "crossing": False}


def parse_entity(phrase: str) -> dict | None:
    """One noun phrase of the perception answer ("a person walking toward the robot directly
    ahead, about 4 meters away") -> its facts, or None when it names no placed thing."""
    found = _where(phrase)
    if found is None:
        return None
    where, start = found
    head = phrase[:start].strip().lower()
    if re.search(r"group|together|conversation", head):
        n = next((v for w, v in NUMBER_WORDS.items() if re.search(rf"\b{w}\b", head)), None)
        return {"kind": "group", "n": n, **where}
    obstacle = next((k for k in sorted(OBSTACLE_SIZES, key=len, reverse=True)
                     if re.match(rf"(a|an|the)\s+{re.escape(k)}\b", head)), None)
    if obstacle:
        return {"kind": "obstacle", "what": obstacle, **where}
    return {"kind": "person", **_motion(head), **where}


def free_space(sentence: str) -> dict[str, bool] | None:
    """One flag per move (MOVES): the open moves the free-space sentence states
    (``conversations.stated_open_moves``, the generator's own reader), None where the sentence
    is not a free-space sentence."""
    moves = conversations.stated_open_moves(sentence)
    return None if moves is None else {m: m in moves for m in MOVES}


def _forecast(sentence: str) -> dict:
    s = sentence.lower()
    m = re.search(r"meet the robot in about " + _NUM, s)
    if m:
        return {"forecast": "meet", "seconds": float(m.group(1))}
    m = re.search(r"cross the robot's path in about " + _NUM, s)
    if m:
        return {"forecast": "cross", "seconds": float(m.group(1))}
    m = re.search(r"walk past the robot on its (left|right)", s)
    if m:
        return {"forecast": "pass", "pass_side": m.group(1)}
    m = re.search(r"further to the (left|right)", s)
    if m:
        return {"forecast": "away_side", "pass_side": m.group(1)}
    if re.search(r"moving away|stay ahead", s):
        return {"forecast": "away"}
    return {"forecast": "stay"}


NORM_PATTERNS = {    # keyword fallback when a sentence is not one of the templates
    "clear_path": r"path ahead is clear|nothing blocks the way",
    "proxemics": r"personal space|proxemics|too close",
    "pass_right": r"pass on the right|keep to the right|oncoming",
    "group_no_cut": r"group",
    "yield_crossing": r"cross|right of way|yield",
    "slow_near_crowd": r"crowd|several people",
    "obstacle_avoid": r"obstacle",
}


def parse_norms(text: str) -> list[str]:
    """The norms the reasoning answer names (template sentences first, then keywords), in
    NORMS order."""
    found = set()
    for sentence in sentences(text):
        hit = [n for n, options in conversations.NORM_SENTENCES.items() if sentence in options]
        found.update(hit or [n for n, pat in NORM_PATTERNS.items()
                             if re.search(pat, sentence, re.IGNORECASE)])
    return [n for n in NORMS if n in found]


def parse(answers: dict[str, str]) -> dict:
    """The facts stated by the perception, prediction and reasoning answers.

    ``{"setting", "entities": [...nearest first...], "free": {...}, "norms": [...]}``; each
    person / group entity carries the forecast of the prediction answer (matched in order).
    """
    perception = answers.get("perception", "")
    low = perception.lower()
    setting = ("corridor" if re.search(r"corridor|hallway|indoor", low) else
               "walkway" if re.search(r"walkway|footpath|outdoor", low) else None)
    entities, free = [], None
    for sentence in sentences(perception):
        body = re.sub(r"^i (?:can )?(?:also )?see\s+", "", sentence.rstrip("."), flags=re.I)
        if body != sentence.rstrip("."):
            e = parse_entity(body)
            if e is not None:
                entities.append(e)
                continue
        free = free_space(sentence) or free
    forecasts = []
    for sentence in sentences(answers.get("prediction", "")):
        if re.match(r"the (person|group)\b", sentence, re.I):
            forecasts.append(_forecast(sentence))
    movers = [e for e in entities if e["kind"] != "obstacle"]
    for e, f in zip(movers, forecasts):
        e.update(f)
    return {"setting": setting, "entities": entities,
            "free": free or dict.fromkeys(MOVES),
            "norms": parse_norms(answers.get("reasoning", ""))}


def stated_answers(record: dict) -> dict[str, str]:
    """{kind: answer} of the turns before the action turn (the action and explanation answers
    are left out)."""
    kinds = record["meta"]["turn_kinds"]
    pairs = snei.pairs(record)[:kinds.index("action")]
    return {k: a for k, (_, a) in zip(kinds, pairs) if k in STATED_KINDS}


def signature(facts: dict) -> str:
    """The facts without wording, as one comparable string."""
    return json.dumps(facts, sort_keys=True)
