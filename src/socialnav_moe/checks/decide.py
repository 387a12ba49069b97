"""The planner's decision on a scene rebuilt from the stated facts (the stated-facts check).

:func:`planner_steps` runs the planner's own :func:`~socialnav_moe.data.planner.decide` with
stated norms and free space taking precedence, :func:`rebuild` places each stated thing at its
stated bearing and distance, :func:`decide` combines the two, :func:`cause` names the first
step where two runs part and :func:`explain` puts the stated text next to the quantity the
planner used.
"""

from __future__ import annotations

import math
import re

import numpy as np

from socialnav_moe.checks.parse import BEARING_DEG, OBSTACLE_SIZES, free_space, parse_entity, sentences
from socialnav_moe.data import planner
from socialnav_moe.data.planner import STOP, Trace
from socialnav_moe.data.scene_model import GROUP_SHAPES, MOVES, Obstacle, Pedestrian, Scene

HALF_WIDTH = {"walkway": (2.0, 3.2), "corridor": (1.8, 2.6)}   # scenes.sample_scene
WALK_SPEED = (0.5, 1.4)                                       # every walker the sampler makes
DEFAULT_SPEED = 1.0
STATED_OPEN_ROOM = 0.45  # the middle of an open move's room: LOOKAHEAD_GAP (0.3) to the score's cap (0.6)


# ============================================================================= the planner's steps
def _reconcile(open_: np.ndarray, look, free: dict):
    """Make the rolled-out open moves agree with the stated free space (one flag per move; None:
    not stated). A move the statement opens but the rebuilt scene blocks gets the middle of the
    room an open move has (STATED_OPEN_ROOM)."""
    out = np.array([bool(ok) if free.get(m) is None else bool(free[m]) for m, ok in zip(MOVES, open_)])
    opened = out & ~open_
    if opened.any():
        people, obstacles = look.people.copy(), look.obstacles.copy()
        people[opened] = np.maximum(people[opened], STATED_OPEN_ROOM)
        obstacles[opened] = np.maximum(obstacles[opened], STATED_OPEN_ROOM)
        look = look._replace(people=people, obstacles=obstacles)
    return out, look


def planner_steps(scene: Scene, norms: list[str] | None = None, free: dict | None = None,
                  geometry: bool = True) -> Trace:
    """``planner.trace``, with ``norms`` / ``free`` replacing what the scene gives.

    ``geometry=False`` (the stated-only decider) keeps of the scene's geometry only what the
    statement leaves open (the nearest distance): every open move gets the same room
    (STATED_OPEN_ROOM) in the planner's score, and the 2-s safety check is skipped (the
    dialogue states no clearances).
    """
    look, open_ = planner.lookahead(scene)
    if norms is None:
        norms = planner.social_norms(scene, look, open_)
    if free is not None:
        open_, look = _reconcile(open_, look, free)
    if not geometry:
        same = np.full(len(MOVES), STATED_OPEN_ROOM)
        look = look._replace(people=same, obstacles=same)
    return planner.decide(scene, look, open_, norms, check_safety=geometry)


def speed_breakpoints(step: float = 0.01) -> dict[str, list[float]]:
    """Distances where ``planner.speeds`` changes its answer (one standing person straight
    ahead), with and without caution: the thresholds as the planner has them now."""
    out = {}
    for caution in (False, True):
        last, points = None, []
        for d in np.arange(1.0, 8.0, step):
            s = Scene("walkway", 3.0, "day", pedestrians=(Pedestrian(0.0, float(d), "away"),))
            got = planner.speeds(s, False, False, caution)
            if last is not None and got != last:
                points.append(round(float(d), 2))
            last = got
        out["caution" if caution else "no_caution"] = points
    return out


# ============================================================================= rules: rebuild + decide
def _solve(f, target: float, lo: float = 0.3, hi: float = 12.0) -> float:
    """r in [lo, hi] with f(r) ~= target (f increasing), by bisection."""
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if f(mid) < target else (lo, mid)
    return (lo + hi) / 2


def _angle(e: dict) -> float:
    sign = 1.0 if e.get("side") == "right" else -1.0
    return math.radians(sign * BEARING_DEG[e["bearing"]])


def _stated_distance(e: dict) -> float:
    """The middle of the distance band a stated distance stands for (1 m: 1.2-1.5 m)."""
    d = e["distance"]
    return 1.35 if d <= 1 else d


def rebuild(facts: dict) -> Scene:
    """A scene that states ``facts``: each thing at its stated bearing and distance."""
    people, obstacles, gid = [], [], 0
    for e in facts["entities"]:
        a, d = _angle(e), _stated_distance(e)
        if e["kind"] == "person":
            x, y = d * math.sin(a), max(d * math.cos(a), 1.2)
            speed = 0.0
            if e["walking"]:
                speed = DEFAULT_SPEED
                if e.get("forecast") == "meet":
                    speed = y / max(e["seconds"], 0.5) - 0.9
                elif e.get("forecast") == "cross":
                    speed = abs(x) / max(e["seconds"], 0.5)
                speed = float(np.clip(speed, *WALK_SPEED))
            people.append(Pedestrian(round(x, 2), round(y, 2), e["facing"] or "toward",
                                     round(speed, 2)))
        elif e["kind"] == "group":
            shape = GROUP_SHAPES[e.get("n") == 3]
            my = np.mean([dy for _, dy, _ in shape])
            rel = [(dx, dy - my, f) for dx, dy, f in shape]

            def nearest(r, a=a, rel=rel):
                return min(math.hypot(r * math.sin(a) + dx, r * math.cos(a) + dy)
                           for dx, dy, _ in rel)
            r = _solve(nearest, d)
            cx, cy = r * math.sin(a), r * math.cos(a)
            people += [Pedestrian(round(cx + dx, 2), round(cy + dy, 2), f, 0.0, gid)
                       for dx, dy, f in rel]
            gid += 1
        else:
            w, dep, h = OBSTACLE_SIZES[e["what"]]

            def dist(r, a=a, dep=dep):
                return math.hypot(r * math.sin(a), max(r * math.cos(a) - dep / 2, 0.1))
            r = _solve(dist, d)
            obstacles.append(Obstacle(e["what"], round(r * math.sin(a), 2),
                                      round(r * math.cos(a), 2), w, dep, h))
    setting = facts["setting"] or "walkway"
    lo, hi = HALF_WIDTH[setting]
    need = max([abs(p.x) + 0.3 for p in people] + [abs(o.x) + o.width / 2 + 0.05
                                                    for o in obstacles], default=0.0)
    return Scene(setting, round(max((lo + hi) / 2, need), 2), "day", 0.0, tuple(people),
                 tuple(obstacles))


def decide(facts: dict, geometry: bool = True) -> tuple[tuple[str, str], Trace, Scene]:
    """The planner's decision on the scene rebuilt from the stated facts (``geometry=False``:
    with no clearance the statement does not give, :func:`planner_steps`)."""
    scene = rebuild(facts)
    steps = planner_steps(scene, facts["norms"], facts["free"], geometry)
    return steps.preferred, steps, scene


# ============================================================================= failure causes
def _fmt_m(d: float) -> str:
    return "none" if not math.isfinite(d) else f"{d:.2f} m"


def cause(true: Trace, guess: Trace) -> str:
    """The first decision step where the guessed (rebuilt or twin) scene parts from the true one."""
    t, g = true.preferred, guess.preferred
    if true.norms != guess.norms:
        return "norms differ"
    if (t == STOP) != (g == STOP):
        if true.open_ != guess.open_:
            return "stop vs move: open moves differ"
        return "stop vs move: 2-s safety check"
    if t[0] != g[0]:
        if true.open_[0] != guess.open_[0]:
            return "direction: whether ahead is open"
        if true.open_ != guess.open_:
            return "direction: which side move is open (slight vs turn)"
        if sorted({d for d, _ in true.safe}) != sorted({d for d, _ in guess.safe}):
            return "direction: 2-s safety check"
        return "direction: room score (clearances not stated)"
    if true.speed != guess.speed:
        if true.groups_near != guess.groups_near:
            return "speed: group within 2.5 m"
        return "speed: nearest distance vs thresholds"
    return "speed: preferred speed unsafe, fallback"


def _near_phrase(answers: dict, scene: Scene) -> str:
    """The perception phrase of the nearest person (or group member)."""
    text = answers.get("perception", "")
    for sentence in sentences(text):
        e = parse_entity(re.sub(r"^i (?:can )?(?:also )?see\s+", "", sentence.rstrip("."),
                                flags=re.I))
        if e and e["kind"] in ("person", "group"):
            return sentence
    return "(no person stated)"


def explain(rid: str, answers: dict, norms: list[str], label, got, why: str, true: Trace,
            guess: Trace, scene: Scene, other: str = "the stated facts give") -> dict:
    """One failure: the stated text next to the scene quantity the planner used (``other``:
    what the guessed steps are, in the text)."""
    free_sentence = next((s for s in sentences(answers.get("perception", ""))
                          if free_space(s) is not None), "")
    if why.startswith("speed"):
        stated = _near_phrase(answers, scene)
        used = (f"nearest person {_fmt_m(true.near)} (group member within 2.5 m: "
                f"{true.groups_near}) -> speeds {true.speeds}, preferred {true.speed}; the "
                f"stated distance gives {guess.speeds}, preferred {guess.speed}")
        if why.endswith("fallback"):
            used = (f"preferred ({label[0]}, {true.speed}) fails the 2-s check; safe: "
                    f"{true.safe}")
    elif why.startswith("direction") or why.startswith("stop"):
        stated = free_sentence
        opened = [d for d, ok in zip(MOVES, true.open_) if ok]
        g_opened = [d for d, ok in zip(MOVES, guess.open_) if ok]
        used = (f"open moves {opened} ({other} {g_opened}); safe {true.safe}; "
                f"scores {{{', '.join(f'{d}: {round(true.rooms[d], 3)}' for d in opened)}}}; "
                f"half-width {scene.half_width} m")
    else:
        stated = answers.get("reasoning", "")
        used = f"norms {true.norms}"
    return {"id": rid, "norms": norms, "label": list(label), "rules": list(got), "cause": why,
            "stated": stated, "planner_used": used}
