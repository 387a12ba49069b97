"""The rule-based social planner of the synthetic data set.

The planner reads only the scene state. It rolls every moving direction out for a few seconds
(pedestrians keep their velocity), rules out directions that break a social norm, picks the
speeds the situation allows, and keeps only the actions that `simulate` finds safe.


"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from socialnav_moe.data.scene_model import (
    DT,
    LOOKAHEAD_GAP,
    LOOKAHEAD_S,
    MOVES,
    NORMS,
    PERSONAL_SPACE,
    ROBOT_RADIUS,
    SAFETY_S,
    Clearance,
    Pedestrian,
    Scene,
    clearances,
    robot_paths,
)

# The robot's lanes (metres either side of its heading): someone within LANE_HALF_M is in its
# path; an oncoming walker within PASS_LANE_HALF_M is passed on the right.
LANE_HALF_M = 0.6
PASS_LANE_HALF_M = 1.0
ONCOMING_DEPTH_M = 7.0
CROSSING_DEPTH_M, CROSSING_HALF_M = 4.5, 2.5   # a sideways walker this close may cross
CROWD_DEPTH_M, CROWD_HALF_M, CROWD_MIN = 5.5, 2.5, 3  # so many people this close ahead: a crowd
OBSTACLE_GAP_M = 0.3     # a rollout passing closer than this to an obstacle is blocked
SLOW_ONLY_M = 1.8        # the nearest person ahead closer than this: slow only
SLOW_PREFERRED_M = 2.5   # closer than this: slow preferred; also a group member this close
# Below this distance of the nearest person ahead, no fast. On a rounding boundary of the metres
# the dialogue states ("about 4 meters" is 3.5-4.5 m), so the stated distance decides the speed
# (the stated-facts check, socialnav_moe.checks; at 4.0 m "about 4 meters" straddled it).
NEAR_FAST_M = 4.5
STOP = ("stop", "slow")


@dataclass
class Analysis:
    acceptable: list[tuple[str, str]]
    preferred: tuple[str, str]
    norms: list[str]


@dataclass
class Trace:
    """Every step of one decision (:func:`decide`): what the checks compare step by step."""

    norms: list[str]
    open_: list[bool]           # per move of MOVES: room to make it (after any override)
    near: float                 # the nearest person ahead (m; inf: nobody)
    groups_near: bool           # a group member within SLOW_PREFERRED_M
    speeds: list[str]
    speed: str
    directions: list[str]       # the open moves that break no norm
    safe: list[tuple[str, str]]
    rooms: dict[str, float]     # per move: its preference score (:func:`direction_score`)
    acceptable: list[tuple[str, str]]
    preferred: tuple[str, str]


def ahead(p: Pedestrian, depth: float, lateral: float) -> bool:
    """``p`` is in front of the robot, less than ``depth`` ahead and ``lateral`` to the side."""
    return 0 < p.y < depth and abs(p.x) < lateral


def _oncoming(scene: Scene) -> bool:
    return any(p.walking and p.facing == "toward" and ahead(p, ONCOMING_DEPTH_M, PASS_LANE_HALF_M)
               for p in scene.pedestrians)


def _crossing(scene: Scene) -> bool:
    """Someone walking sideways close ahead who is about to enter (or is in) the robot's lane."""
    return any(p.walking and p.facing in ("left", "right") and ahead(p, CROSSING_DEPTH_M, CROSSING_HALF_M)
               and (abs(p.x) < LANE_HALF_M or p.x * p.velocity[0] < 0) for p in scene.pedestrians)


def nearest_ahead(scene: Scene) -> float:
    """The distance of the nearest person in front of the robot (inf: nobody)."""
    return min((p.distance for p in scene.pedestrians if p.y > 0), default=np.inf)


def groups_near(scene: Scene) -> bool:
    return any(m.distance < SLOW_PREFERRED_M for ms in scene.groups().values() for m in ms)


def speeds(scene: Scene, crossing: bool, crowd: bool, caution: bool) -> tuple[list[str], str]:
    """Allowed speeds and the preferred one, from how close people are."""
    near = nearest_ahead(scene)
    if crossing or crowd or near < SLOW_ONLY_M or groups_near(scene):
        return ["slow"], "slow"
    if near < NEAR_FAST_M:
        return ["slow", "moderate"], "slow" if near < SLOW_PREFERRED_M else "moderate"
    return ["moderate", "fast"], "moderate" if caution else "fast"


def direction_score(d: str, c: Clearance, i: int) -> float:
    """Preference among open directions: more room, smaller turns, keep to the right."""
    room = min(c.people[i], c.obstacles[i], 0.6)
    return room - 0.35 * ("turn" in d) + 0.1 * ("right" in d)


@lru_cache(maxsize=1)
def _lateral_reach() -> np.ndarray:
    """How far sideways each move takes the robot within SAFETY_S at moderate speed."""
    return np.abs(robot_paths([(d, "moderate") for d in MOVES], SAFETY_S, DT)[..., 0]).max(axis=1)


def lookahead(scene: Scene) -> tuple[Clearance, np.ndarray]:
    """Rollouts of every move, and which moves keep clear of people, obstacles, groups, walls."""
    look = clearances(scene, [(d, "moderate") for d in MOVES], LOOKAHEAD_S)
    open_ = ((look.people >= LOOKAHEAD_GAP) & (look.obstacles >= OBSTACLE_GAP_M) & ~look.group_cut
             & (scene.half_width - _lateral_reach() >= ROBOT_RADIUS))
    return look, open_


def open_moves(scene: Scene) -> list[str]:
    """The moves (of MOVES, in that order) with room to make them: what the planner chooses among."""
    return [m for m, ok in zip(MOVES, lookahead(scene)[1]) if ok]


def social_norms(scene: Scene, look: Clearance, open_: np.ndarray) -> list[str]:
    """The social norms that shape the decision, in NORMS order."""
    oncoming, crossing = _oncoming(scene), _crossing(scene)
    applies = {
        "proxemics": bool((look.people < LOOKAHEAD_GAP).any())
        or any(p.distance < 2.0 for p in scene.pedestrians),
        "pass_right": oncoming,
        "group_no_cut": bool(look.group_cut.any()) or any(
            ahead(m, 5.0, 1.2) for ms in scene.groups().values() for m in ms),
        "yield_crossing": crossing,
        "slow_near_crowd": sum(ahead(p, CROWD_DEPTH_M, CROWD_HALF_M) for p in scene.pedestrians) >= CROWD_MIN,
        "obstacle_avoid": bool(look.obstacles[0] < OBSTACLE_GAP_M),
    }
    avoiding = oncoming or crossing or applies["group_no_cut"]
    applies["clear_path"] = bool(open_[0]) and not avoiding
    return [n for n in NORMS if applies[n]]


def _directions(open_: np.ndarray, norms: list[str]) -> list[str]:
    """Moves that break no norm: keep right of oncoming people, don't swerve on a free path."""
    ok = dict(zip(MOVES, open_))
    if "pass_right" in norms:
        ok.update({"slight left": False, "turn left": False})
    if ok["move forward"] and "yield_crossing" not in norms:
        keep = {"move forward", "slight right"} if "pass_right" in norms else {"move forward"}
        ok = {d: ok[d] and d in keep for d in MOVES}
    return [d for d in MOVES if ok[d]]


def safe_actions(scene: Scene, candidates: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """The candidates that `simulate` finds free of intrusion, contact and group cuts."""
    if not candidates:
        return []
    c = clearances(scene, candidates, SAFETY_S)
    ok = ((c.people >= PERSONAL_SPACE) & (c.obstacles >= 0.1) & (c.walls >= 0) & ~c.group_cut)
    return [a for a, good in zip(candidates, ok) if good]


def decide(scene: Scene, look: Clearance, open_: np.ndarray, norms: list[str],
           check_safety: bool = True) -> Trace:
    """The decision from the rollouts ``look``, the open moves and the norms, every step kept.

    :func:`analyse` feeds it the scene's own rollouts and norms; the stated-facts check feeds
    it those a dialogue states. ``check_safety=False`` skips the SAFETY_S rollout (every
    candidate counts as safe)."""
    crossing = "yield_crossing" in norms
    allowed, speed = speeds(scene, crossing, "slow_near_crowd" in norms, norms != ["clear_path"])
    directions = _directions(open_, norms)
    candidates = [(d, s) for d in directions for s in allowed]
    safe = safe_actions(scene, candidates) if check_safety else candidates
    moves = list(dict.fromkeys(d for d, _ in safe))
    near_front = any(ahead(p, 3.0, 1.5) for p in scene.pedestrians)
    stop_ok = crossing or not moves or near_front or not open_[0]
    acceptable = safe + ([STOP] if stop_ok else [])
    rooms = {d: float(direction_score(d, look, i)) for i, d in enumerate(MOVES)}
    if crossing or not moves:
        preferred = STOP
    else:
        best = max(moves, key=lambda d: rooms[d])
        preferred = (best, speed) if (best, speed) in safe else next(a for a in safe if a[0] == best)
    return Trace(list(norms), [bool(v) for v in open_], float(nearest_ahead(scene)), groups_near(scene),
                 allowed, speed, directions, safe, rooms, acceptable, tuple(preferred))


def trace(scene: Scene) -> Trace:
    """The planner's decision on ``scene``, every step kept."""
    look, open_ = lookahead(scene)
    return decide(scene, look, open_, social_norms(scene, look, open_))


def analyse(scene: Scene) -> Analysis:
    """The norms that apply, the acceptable actions and the planner's preferred one."""
    t = trace(scene)
    return Analysis(t.acceptable, t.preferred, t.norms)


def acceptable_actions(scene: Scene) -> list[tuple[str, str]]:
    """Every (direction, speed) a socially compliant annotator would accept here."""
    return analyse(scene).acceptable


ANNOTATORS = ("preferred", "sampled")


def annotate(a: Analysis, rng: np.random.Generator, annotator: str = "sampled") -> tuple[str, str]:
    """The annotated action of a scene.

    ``"sampled"``: drawn among the acceptable actions as a varying human annotator would,
    mostly the preferred one (weight 1; the preferred direction at another speed 0.3; any other
    acceptable action 0.1). ``"preferred"``: always the planner's preferred action, as one
    consistent annotator would (labels a deterministic function of the scene). Both draw one
    number from ``rng``, so the rest of the sample (dialogue wording) is the same either way.
    """
    if annotator not in ANNOTATORS:
        raise ValueError(f"annotator must be one of {ANNOTATORS}, got {annotator!r}")
    u = rng.random()
    if annotator == "preferred":
        return a.preferred
    weights = np.cumsum([1.0 if act == a.preferred else 0.3 if a.preferred[0] == act[0] else 0.1
                         for act in a.acceptable])
    return a.acceptable[int(np.searchsorted(weights, u * weights[-1], side="right"))]


def plan(scene: Scene, rng: np.random.Generator) -> tuple[tuple[str, str], list[str]]:
    """The annotated action and the norms that applied."""
    a = analyse(scene)
    return annotate(a, rng), a.norms
