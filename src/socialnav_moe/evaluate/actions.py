"""Action text -> (direction, speed): the lexicon that scores next-step action prediction.

:func:`parse_action` maps a free-text action answer ("The robot should make a slight right
turn at a moderate pace.") to one of the six directions of the scene model and one of its
three speeds, or ``None`` for a part it cannot find.

Directions (:data:`DIRECTIONS`) and the phrases that name them (case-insensitive, whole
words; ``X`` stands for ``left`` or ``right``, optionally written ``to the X``):

* ``stop``: stop, halt, come to a stop/halt, wait, pause, freeze, stand still, stay / remain
  still | put | in place | stationary, hold (its) position, do not move / don't move.
* ``move forward``: move / go / walk / head / drive / continue / proceed / keep going ...
  forward | straight | ahead, go straight, straight ahead, continue (on | along), keep going,
  keep moving, proceed(s), advance(s), carry on.
* ``slight X``: slight(ly) X, a slight X (turn), veer / bear / drift / edge / shift / nudge /
  angle X, keep / stay / move (over) X, a bit / a little / gently / somewhat X, X slightly,
  forward and (slightly) X.
* ``turn X``: turn X, X turn, make / take a X, go / head / move / steer / swerve X, hard /
  sharp X.

Resolution: every phrase found is a span; overlapping spans form one mention, and a mention
containing a *slight* phrase is ``slight X`` even when it also contains a *turn* phrase
("turn slightly right", "make a slight right turn", "turn right slightly"), so slight and full
turns are distinguished; a mention with both a side and ``forward`` ("move forward and to the
right") is the side's slight turn. The first mention in the text is the answer (an answer
names its action first; a later mention is usually the alternative or the explanation).

Speeds (:data:`SPEEDS`): ``slow``: slow(ly), slow down, low / reduced speed, carefully,
cautiously, decelerate, crawl; ``moderate``: moderate(ly), medium, normal / regular / steady /
average / comfortable / usual (speed | pace), a walking pace (a person's walking speed, the
scene model's 0.9 m/s); ``fast``: fast, quick(ly), rapid(ly), brisk(ly), high / full speed,
speed up, accelerate, hurry. The first speed word is the answer. A ``stop`` with no speed word
gets ``slow`` (coming to a stop means slowing down; the scene model annotates every stop as
``(stop, slow)``).

Out of scope (documented limits): negation and contrast ("do not move forward", "instead of
turning left, stop") are read literally, i.e. the first direction named wins, except the
fixed phrases "do not move" / "don't move" (= stop). Directions given as compass bearings,
angles or clock positions are not recognised.
"""

from __future__ import annotations

import re
from typing import Iterable

_SIDE = r"(?:to (?:the|its|your) )?(?P<side>left|right)\b"
_GAP = r"(?: [a-z']+){0,2}? "   # up to two filler words

# (kind, regex): kind is "stop", "forward", "slight" or "turn"; side phrases have a <side> group.
_PATTERNS: list[tuple[str, re.Pattern]] = [
    ("stop", re.compile(
        r"\b(?:stop(?:s|ping|ped)?|halt(?:s|ing)?|come to a (?:stop|halt|standstill)|wait(?:s|ing)?"
        r"|pause(?:s|ing)?|freeze|stand still|stay (?:still|put|in place|stationary)"
        r"|remain (?:still|in place|stationary)|hold (?:its |your )?position"
        r"|(?:do not|don't|not) move)\b")),
    ("forward", re.compile(
        r"\b(?:(?:move|moving|moves|go|going|goes|walk|walking|head|heading|drive|driving|continue"
        r"|continues|continuing|proceed|proceeds|proceeding|keep going|keep moving|carry on)"
        r"(?: [a-z']+){0,3}? "
        r"(?:forward|forwards|straight|ahead)|straight ahead|go straight|continue (?:on|along)"
        r"|keep (?:going|moving)|proceed(?:s|ing)?|advanc(?:e|es|ing)|carry on)\b")),
    ("slight", re.compile(
        r"\b(?:slight(?:ly)?|a bit|a little|gently|gentle|somewhat|mildly|veer(?:s|ing)?|bear(?:s|ing)?"
        r"|drift(?:s|ing)?|edge|shift(?:s|ing)?|nudge|angle|keep(?:ing)?|stay(?:ing)?"
        r"|move over|moving over)" + _GAP.rstrip(" ") + r" ?" + _SIDE)),
    ("slight", re.compile(r"\b(?P<side>left|right)(?: [a-z']+)?? (?:slightly|a bit|a little|gently)\b")),
    ("slight", re.compile(r"\b(?:forward|ahead|straight) (?:and )?(?:slightly |a bit |a little )?"
                          + _SIDE)),
    ("turn", re.compile(
        r"\b(?:turn(?:s|ing)?|make an?|take an?|go(?:ing)?|head(?:ing)?|move|moving|steer(?:s|ing)?"
        r"|swerve(?:s|ing)?|hard|sharp|sharply)" + _GAP.rstrip(" ") + r" ?" + _SIDE)),
    ("turn", re.compile(r"\b(?P<side>left|right) turn\b")),
]

_SPEED_PATTERNS: list[tuple[str, re.Pattern]] = [
    ("slow", re.compile(r"\b(?:slow(?:ly|er|ing)?|low speed|reduced (?:speed|pace)|carefully"
                        r"|cautiously|decelerat\w*|crawl\w*)\b")),
    ("moderate", re.compile(r"\b(?:moderate(?:ly)?|medium|(?:normal|regular|steady|average|comfortable"
                            r"|usual|walking) (?:speed|pace)|steadily)\b")),
    ("fast", re.compile(r"\b(?:fast(?:er)?|quick(?:ly|er)?|rapid(?:ly)?|brisk(?:ly)?|high speed"
                        r"|full speed|speed(?:s|ing)? up|accelerat\w*|hurr(?:y|ies|ying))\b")),
]

_PRIORITY = {"slight": 0, "turn": 1, "forward": 2, "stop": 3}


def normalise(text: str) -> str:
    """Lower case, curly apostrophes straightened, hyphens and runs of spaces to one space."""
    text = text.lower().replace("\u2019", "'").replace("-", " ")
    return re.sub(r"\s+", " ", text)


def _mentions(text: str) -> list[tuple[int, int, str, str | None]]:
    """Every direction phrase as ``(start, end, kind, side)``."""
    found = []
    for kind, pattern in _PATTERNS:
        for m in pattern.finditer(text):
            side = m.groupdict().get("side")
            found.append((m.start(), m.end(), kind, side))
    return sorted(found)


def parse_direction(text: str) -> str | None:
    """The first direction the text names (see the module docstring), or None."""
    spans = _mentions(normalise(text))
    if not spans:
        return None
    # The first cluster of overlapping spans.
    cluster = [spans[0]]
    end = spans[0][1]
    for s in spans[1:]:
        if s[0] < end:
            cluster.append(s)
            end = max(end, s[1])
        else:
            break
    kinds = {k for _, _, k, _ in cluster}
    sides = [sd for _, _, k, sd in sorted(cluster, key=lambda s: _PRIORITY[s[2]]) if sd]
    if sides:
        side = sides[0]
        if "slight" in kinds or "forward" in kinds:
            return f"slight {side}"
        return f"turn {side}"
    best = min(kinds, key=_PRIORITY.get)
    return "move forward" if best == "forward" else "stop"


def parse_speed(text: str) -> str | None:
    """The first speed the text names, or None."""
    text = normalise(text)
    hits = [(m.start(), speed) for speed, p in _SPEED_PATTERNS for m in p.finditer(text)]
    return min(hits)[1] if hits else None


def parse_action(text: str) -> tuple[str | None, str | None]:
    """``(direction, speed)`` named by an action answer; either is None where not found."""
    direction, speed = parse_direction(text), parse_speed(text)
    if direction == "stop" and speed is None:
        speed = "slow"
    return direction, speed


def complete(action: tuple[str | None, str | None] | None) -> bool:
    """Whether an action names both a direction and a speed."""
    return action is not None and action[0] is not None and action[1] is not None


def score(predicted: Iterable[tuple[str | None, str | None]],
          truth: Iterable[tuple[str | None, str | None]]) -> dict:
    """Exact (direction and speed), direction and speed accuracy over the scorable pairs.

    A pair is scorable when its reference names a full action; the others are left out and
    counted (``left_out``). An unparsed part of a prediction is never correct, so an answer
    without a full action cannot be an exact hit whatever its reference. ``n`` is the number of
    scorable pairs; with none, the accuracies are None.
    """
    pairs = list(zip(predicted, truth, strict=True))
    scored = [(tuple(p), tuple(t)) for p, t in pairs if complete(t)]
    n = len(scored)
    out = {"n": n, "left_out": len(pairs) - n}
    if n == 0:
        return {**out, "exact": None, "direction": None, "speed": None}
    d = sum(p[0] is not None and p[0] == t[0] for p, t in scored)
    s = sum(p[1] is not None and p[1] == t[1] for p, t in scored)
    e = sum(h for h in exact_hits(predicted, truth) if h is not None)
    return {**out, "exact": e / n, "direction": d / n, "speed": s / n}


def exact_hits(predicted: Iterable[tuple[str | None, str | None]],
               truth: Iterable[tuple[str | None, str | None]]) -> list[int | None]:
    """Per pair: 1 when the prediction is the reference's full action, 0 when not, None when the
    reference names no full action (left out, as in :func:`score`)."""
    return [None if not complete(t) else int(complete(p) and tuple(p) == tuple(t))
            for p, t in zip(predicted, truth, strict=True)]
