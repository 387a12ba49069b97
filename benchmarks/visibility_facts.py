"""The facts the planner reads, as labels of a scene's state (benchmarks/visibility.py probes
them from the pixels). :data:`FACTS` maps a name to its classes and a label function; each
function's docstring names the planner (or dialogue) code it mirrors. Per-person facts use a
fixed slot scheme: ``p1`` is the nearest person, ``p2`` the second nearest; a slot without a
person is class ``none``."""

from __future__ import annotations

import functools

import numpy as np

from socialnav_moe.data import planner
from socialnav_moe.data.conversations import bearing
from socialnav_moe.data.planner import _ahead
from socialnav_moe.data.scene_model import (
    FACINGS,
    LOOKAHEAD_S,
    MOVES,
    SAFETY_S,
    Pedestrian,
    Scene,
    clearances,
)

NONE = "none"


# ----------------------------------------------------------------------------- facts
def people_by_distance(scene: Scene) -> list[Pedestrian]:
    """Pedestrians nearest first, by ``Pedestrian.distance`` (the planner's ``near``,
    planner._speeds); ties broken by (x, y) so that the slots are well defined."""
    return sorted(scene.pedestrians, key=lambda p: (p.distance, p.x, p.y))


def slot(scene: Scene, k: int) -> Pedestrian | None:
    """The k-th nearest person (0 = nearest), or None."""
    people = people_by_distance(scene)
    return people[k] if k < len(people) else None


def person_side(p: Pedestrian) -> str:
    """left / centre / right as the dialogue places the person: ``conversations.bearing``
    ("directly ahead" within 8 degrees is centre; "slightly to the" and "on the" side collapse
    to the side). The sign of x is also what the planner's crossing test reads
    (planner._crossing: ``p.x * p.velocity[0] < 0``, heading into the lane)."""
    b = bearing(p.x, p.y)
    return "centre" if b == "directly ahead" else ("left" if "left" in b else "right")


def person_lane(p: Pedestrian) -> str:
    """in / edge / out of the robot's lane, by the planner's two lane widths: ``in`` is
    ``abs(p.x) < 0.6`` (planner._crossing, "in the robot's lane"), ``edge`` is within
    ``abs(p.x) < 1.0`` (planner._oncoming: ``_ahead(p, 7.0, 1.0)``, the pass-on-the-right lane),
    ``out`` beyond."""
    ax = abs(p.x)
    return "in" if ax < 0.6 else "edge" if ax < 1.0 else "out"


def person_distance(p: Pedestrian) -> str:
    """Whole metres as the dialogue states them: ``max(1, round(d))`` of
    ``Pedestrian.distance`` (conversations.distance and conversations.prediction)."""
    return str(max(1, round(p.distance)))


def person_facing(p: Pedestrian) -> str:
    """toward / away / left / right: ``Pedestrian.facing`` (planner._oncoming reads
    ``facing == "toward"``, planner._crossing ``facing in ("left", "right")`` and, through
    ``velocity``, which way; conversations.motion)."""
    return p.facing


def person_walking(p: Pedestrian) -> str:
    """yes / no: ``Pedestrian.walking`` (speed > 0), read by planner._oncoming and
    planner._crossing (``p.walking and ...``) and by every rollout (scene_model.clearances moves
    people at their velocity)."""
    return "yes" if p.walking else "no"


def person_group(p: Pedestrian, scene: Scene) -> str:
    """yes / no: a member of a conversational group of two or more, ``Scene.groups()``
    (planner._speeds ``groups_near``, planner._norms ``group_no_cut``, clearances' group cut)."""
    return "yes" if p.group in scene.groups() else "no"


def obstacle_in_lane(scene: Scene) -> str:
    """yes / no: the planner's obstacle_avoid test, ``look.obstacles[0] < 0.3``
    (planner._norms), i.e. the "move forward" rollout at moderate speed over LOOKAHEAD_S
    passes within 0.3 m of an obstacle (planner._lookahead's ``look.obstacles >= 0.3``)."""
    c = clearances(scene, [("move forward", "moderate")], LOOKAHEAD_S)
    return "yes" if c.obstacles[0] < 0.3 else "no"


def people_ahead(scene: Scene) -> str:
    """0 / 1 / 2 / 3+: ``sum(_ahead(p, 5.5, 2.5))`` (planner._norms slow_near_crowd fires at 3)."""
    n = sum(_ahead(p, 5.5, 2.5) for p in scene.pedestrians)
    return str(n) if n < 3 else "3+"


def nearest_band(scene: Scene) -> str:
    """The planner's speed bands of ``near = min(p.distance for p.y > 0)`` (planner._speeds):
    <1.8 (slow only), <2.5 (slow preferred), <NEAR_FAST_M (slow or moderate), beyond (moderate or fast;
    also nobody, ``near = inf``)."""
    near = min((p.distance for p in scene.pedestrians if p.y > 0), default=np.inf)
    fast = planner.NEAR_FAST_M
    return "<1.8" if near < 1.8 else "<2.5" if near < 2.5 else f"<{fast:g}" if near < fast else f"{fast:g}+"


def narrow(scene: Scene) -> str:
    """yes / no: the walls rule a fast turn out, ``c.walls >= 0`` in planner._safe over SAFETY_S
    (the corridor or walkway half-width; moderate turns always fit, half_width >= 1.8)."""
    return "yes" if clearances(scene, [("turn left", "fast")], SAFETY_S).walls[0] < 0 else "no"


@functools.lru_cache(maxsize=1)
def _open_moves(scene: Scene) -> tuple[str, ...]:
    """``planner.open_moves`` of the last scene asked: :func:`labels` asks it once per move."""
    return tuple(planner.open_moves(scene))


def move_open(move: str):
    """yes / no: ``move`` has room (planner.open_moves, the moves the planner chooses among and
    the free-space sentence of the perception answer names: conversations._free_space_sentence)."""
    def label(scene: Scene) -> str:
        return "yes" if move in _open_moves(scene) else "no"
    return label


PERSON_FACTS = {
    "side": (("left", "centre", "right"), lambda p, s: person_side(p)),
    "lane": (("in", "edge", "out"), lambda p, s: person_lane(p)),
    "distance_m": (tuple(str(m) for m in range(1, 9)), lambda p, s: person_distance(p)),
    "facing": (tuple(FACINGS), lambda p, s: person_facing(p)),
    "walking": (("yes", "no"), lambda p, s: person_walking(p)),
    "in_group": (("yes", "no"), person_group),
}
SCENE_FACTS = {
    "obstacle_in_lane": (("yes", "no"), obstacle_in_lane),
    "people_ahead": (("0", "1", "2", "3+"), people_ahead),
    "nearest_band": (("<1.8", "<2.5", f"<{planner.NEAR_FAST_M:g}", f"{planner.NEAR_FAST_M:g}+"), nearest_band),
    "narrow": (("yes", "no"), narrow),
    **{f"open_{m.replace(' ', '_')}": (("yes", "no"), move_open(m)) for m in MOVES},
}


def _slot_fact(k: int, fn):
    def label(scene: Scene) -> str:
        p = slot(scene, k)
        return NONE if p is None else fn(p, scene)
    return label


FACTS: dict[str, tuple[tuple[str, ...], object]] = {
    **{f"p{k + 1}_{name}": ((*classes, NONE), _slot_fact(k, fn))
       for k in range(2) for name, (classes, fn) in PERSON_FACTS.items()},
    **SCENE_FACTS,
}


def labels(scene: Scene) -> dict[str, str]:
    """Every fact of one scene."""
    out = {name: fn(scene) for name, (_, fn) in FACTS.items()}
    for name, value in out.items():
        if value not in FACTS[name][0]:
            raise ValueError(f"fact {name}: label {value!r} not among {FACTS[name][0]}")
    return out
