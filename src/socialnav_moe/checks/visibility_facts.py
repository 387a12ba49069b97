"""The facts the planner reads, as labels of a scene's state (:mod:`.visibility` probes them
from the pixels). :data:`FACTS` maps a name to its classes and a label function; each
function's docstring names the planner (or dialogue) code it mirrors. Per-person facts use a
fixed slot scheme: ``p1`` is the nearest person, ``p2`` the second nearest; a slot without a
person is class ``none``."""

from __future__ import annotations

import functools

from socialnav_moe.data import planner
from socialnav_moe.data.conversations import bearing
from socialnav_moe.data.planner import (
    CROWD_DEPTH_M,
    CROWD_HALF_M,
    CROWD_MIN,
    LANE_HALF_M,
    NEAR_FAST_M,
    OBSTACLE_GAP_M,
    PASS_LANE_HALF_M,
    SLOW_ONLY_M,
    SLOW_PREFERRED_M,
    ahead,
)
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
NEAR_BANDS = (f"<{SLOW_ONLY_M:g}", f"<{SLOW_PREFERRED_M:g}", f"<{NEAR_FAST_M:g}", f"{NEAR_FAST_M:g}+")


# ----------------------------------------------------------------------------- facts
def people_by_distance(scene: Scene) -> list[Pedestrian]:
    """Pedestrians nearest first, by ``Pedestrian.distance`` (the planner's ``nearest_ahead``);
    ties broken by (x, y) so that the slots are well defined."""
    return sorted(scene.pedestrians, key=lambda p: (p.distance, p.x, p.y))


def slot(scene: Scene, k: int) -> Pedestrian | None:
    """The k-th nearest person (0 = nearest), or None."""
    people = people_by_distance(scene)
    return people[k] if k < len(people) else None


def person_side(p: Pedestrian) -> str:
    """left / centre / right as the dialogue places the person: ``conversations.bearing``
    ("directly ahead" within 8 degrees is centre; "slightly to the" and "on the" side collapse
    to the side). The sign of x is also what the planner's crossing test reads
    (the planner's crossing test: ``p.x * p.velocity[0] < 0``, heading into the lane)."""
    b = bearing(p.x, p.y)
    return "centre" if b == "directly ahead" else ("left" if "left" in b else "right")


def person_lane(p: Pedestrian) -> str:
    """in / edge / out of the robot's lane, by the planner's two lane widths: ``in`` is within
    ``LANE_HALF_M`` (the crossing test's "in the robot's lane"), ``edge`` within
    ``PASS_LANE_HALF_M`` (the oncoming test, the pass-on-the-right lane), ``out`` beyond."""
    ax = abs(p.x)
    return "in" if ax < LANE_HALF_M else "edge" if ax < PASS_LANE_HALF_M else "out"


def person_distance(p: Pedestrian) -> str:
    """Whole metres as the dialogue states them: ``max(1, round(d))`` of
    ``Pedestrian.distance`` (conversations.distance and conversations.prediction)."""
    return str(max(1, round(p.distance)))


def person_facing(p: Pedestrian) -> str:
    """toward / away / left / right: ``Pedestrian.facing`` (the planner's oncoming test
    reads ``facing == "toward"``, its crossing test ``facing in ("left", "right")`` and, through
    ``velocity``, which way; conversations.motion)."""
    return p.facing


def person_walking(p: Pedestrian) -> str:
    """yes / no: ``Pedestrian.walking`` (speed > 0), read by the planner's oncoming and
    crossing tests (``p.walking and ...``) and by every rollout (scene_model.clearances moves
    people at their velocity)."""
    return "yes" if p.walking else "no"


def person_group(p: Pedestrian, scene: Scene) -> str:
    """yes / no: a member of a conversational group of two or more, ``Scene.groups()``
    (``planner.groups_near``, ``planner.social_norms``'s ``group_no_cut``, clearances' group cut)."""
    return "yes" if p.group in scene.groups() else "no"


def obstacle_in_lane(scene: Scene) -> str:
    """yes / no: the planner's obstacle_avoid test (``planner.social_norms``): the "move forward"
    rollout at moderate speed over LOOKAHEAD_S passes within OBSTACLE_GAP_M of an obstacle."""
    c = clearances(scene, [("move forward", "moderate")], LOOKAHEAD_S)
    return "yes" if c.obstacles[0] < OBSTACLE_GAP_M else "no"


def people_ahead(scene: Scene) -> str:
    """0 / 1 / 2 / 3+: the people within the planner's crowd box (``slow_near_crowd`` fires at
    CROWD_MIN)."""
    n = sum(ahead(p, CROWD_DEPTH_M, CROWD_HALF_M) for p in scene.pedestrians)
    return str(n) if n < CROWD_MIN else f"{CROWD_MIN}+"


def nearest_band(scene: Scene) -> str:
    """The planner's speed bands of ``planner.nearest_ahead`` (``planner.speeds``): below
    SLOW_ONLY_M (slow only), SLOW_PREFERRED_M (slow preferred), NEAR_FAST_M (slow or moderate),
    beyond (moderate or fast; also nobody)."""
    near = planner.nearest_ahead(scene)
    for band in NEAR_BANDS[:-1]:
        if near < float(band[1:]):
            return band
    return NEAR_BANDS[-1]


def narrow(scene: Scene) -> str:
    """yes / no: the walls rule a fast turn out, ``c.walls >= 0`` in ``planner.safe_actions`` over SAFETY_S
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
    "people_ahead": ((*map(str, range(CROWD_MIN)), f"{CROWD_MIN}+"), people_ahead),
    "nearest_band": (NEAR_BANDS, nearest_band),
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
