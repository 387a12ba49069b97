"""The scene model of the synthetic data set, and a short simulator of one robot action.

Frame: the robot stands at the origin facing +y ("forward", metres); +x is to its right. A scene
is a straight walkway (outdoor) or corridor (indoor) of half-width ``half_width`` with up to five
pedestrians (standing or walking in one of four headings), conversational groups (standing
members sharing a ``group`` id), static obstacles (axis-aligned boxes) and a lighting preset.

:func:`simulate` executes one (direction, speed) action; :func:`clearances` is the same
geometry for many actions at once (the planner's rollouts, :mod:`socialnav_moe.data.planner`).

"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

DIRECTIONS = ("move forward", "slight left", "slight right", "turn left", "turn right", "stop")
SPEEDS = ("slow", "moderate", "fast")
MOVES = DIRECTIONS[:-1]
NORMS = ("clear_path", "proxemics", "pass_right", "group_no_cut", "yield_crossing",
         "slow_near_crowd", "obstacle_avoid")

# Robot kinematics: a direction is a heading change (radians, + = left) made at a constant yaw
# rate during the first TURN_S seconds; a speed is a forward velocity. "stop" means standing still.
HEADING_CHANGE = {"move forward": 0.0, "slight left": 0.35, "slight right": -0.35,
                  "turn left": 0.8, "turn right": -0.8, "stop": 0.0}
SPEED_MPS = {"slow": 0.4, "moderate": 0.9, "fast": 1.4}
TURN_S = 1.0
# Bodies are discs. Personal space: an *intrusion* is a surface gap below PERSONAL_SPACE metres
# between the robot and a pedestrian; a *collision* is touching a person, an obstacle or a wall.
ROBOT_RADIUS, PERSON_RADIUS, PERSONAL_SPACE = 0.3, 0.25, 0.5
LOOKAHEAD_S, DT = 4.0, 0.1           # planner rollouts at moderate speed, blind pedestrians
LOOKAHEAD_GAP = 0.3                   # smallest surface gap to a person tolerated in a rollout
SAFETY_S = 2.0                        # each acceptable action must pass `simulate` over this

FACINGS = {"toward": (0.0, -1.0), "away": (0.0, 1.0), "left": (-1.0, 0.0), "right": (1.0, 0.0)}
LIGHTINGS = ("day", "overcast", "dusk", "night")
SETTINGS = ("walkway", "corridor")
# kind: (width, depth, height) in metres
OBSTACLE_KINDS = {
    "walkway": {"bench": (1.2, 0.45, 0.5), "trash bin": (0.5, 0.5, 0.95),
                "planter": (0.8, 0.8, 0.6), "traffic cone": (0.4, 0.4, 0.7)},
    "corridor": {"cart": (0.7, 0.9, 0.9), "cardboard box": (0.7, 0.6, 0.55),
                 "wet-floor sign": (0.5, 0.4, 0.8)},
}
N_SHIRTS, MAX_PEOPLE = 8, 5
GROUP_SHAPES = {False: ((-0.4, 0.0, "right"), (0.4, 0.0, "left")),     # (dx, dy, facing)
                True: ((-0.6, 0.0, "right"), (0.0, 0.6, "toward"), (0.6, 0.0, "left"))}


@dataclass(frozen=True)
class Pedestrian:
    """A person at (x, y) facing one of FACINGS; walking (speed > 0) means moving that way."""

    x: float
    y: float
    facing: str
    speed: float = 0.0
    group: int = -1          # conversational group id, -1 when alone
    shirt: int = 0           # palette index (render only)

    @property
    def walking(self) -> bool:
        return self.speed > 0

    @property
    def velocity(self) -> tuple[float, float]:
        fx, fy = FACINGS[self.facing]
        return fx * self.speed, fy * self.speed

    @property
    def distance(self) -> float:
        return float(np.hypot(self.x, self.y))


@dataclass(frozen=True)
class Obstacle:
    """A static box centred at (x, y)."""

    kind: str
    x: float
    y: float
    width: float
    depth: float
    height: float

    @property
    def distance(self) -> float:
        return float(np.hypot(self.x, max(self.y - self.depth / 2, 0.1)))


@dataclass(frozen=True)
class Scene:
    setting: str
    half_width: float
    lighting: str
    tone: float = 0.0        # background shade jitter in [-1, 1] (render only)
    pedestrians: tuple[Pedestrian, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    situation: str = "clear"  # what the sampler aimed for; the planner never reads it

    def groups(self) -> dict[int, list[Pedestrian]]:
        """Conversational groups: id -> members (two or more)."""
        out: dict[int, list[Pedestrian]] = {}
        for p in self.pedestrians:
            if p.group >= 0:
                out.setdefault(p.group, []).append(p)
        return {g: m for g, m in sorted(out.items()) if len(m) > 1}

    def to_dict(self) -> dict:
        """Plain JSON types (lists, not tuples), so that a JSON round trip is the identity."""
        d = dataclasses.asdict(self)
        return {**d, "pedestrians": list(d["pedestrians"]), "obstacles": list(d["obstacles"])}

    @classmethod
    def from_dict(cls, d: dict) -> "Scene":
        return cls(**{**d, "pedestrians": tuple(Pedestrian(**p) for p in d["pedestrians"]),
                      "obstacles": tuple(Obstacle(**o) for o in d["obstacles"])})



# ----------------------------------------------------------------------------- simulation
def robot_paths(actions, horizon_s: float, dt: float) -> np.ndarray:
    """Robot positions (A, T+1, 2) from the origin under each (direction, speed) action."""
    return _robot_paths(tuple(map(tuple, actions)), horizon_s, dt)


@lru_cache(maxsize=4096)
def _robot_paths(actions: tuple, horizon_s: float, dt: float) -> np.ndarray:
    t = dt * np.arange(1, int(round(horizon_s / dt)) + 1)
    turn = np.array([HEADING_CHANGE[d] for d, _ in actions])[:, None]
    v = np.array([0.0 if d == "stop" else SPEED_MPS[s] for d, s in actions])[:, None]
    yaw = np.pi / 2 + turn * np.minimum(t / TURN_S, 1.0)
    steps = np.stack([v * np.cos(yaw), v * np.sin(yaw)], axis=-1) * dt
    path = np.concatenate([np.zeros((len(actions), 1, 2)), np.cumsum(steps, axis=1)], axis=1)
    path.flags.writeable = False
    return path


def _crosses(a1, a2, b1, b2) -> np.ndarray:
    """Whether segments a1-a2 (arrays (..., 2)) properly intersect the segment b1-b2."""
    def orient(p, q, r):
        return np.sign((q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1])
                       - (q[..., 1] - p[..., 1]) * (r[..., 0] - p[..., 0]))
    return ((orient(a1, a2, b1) * orient(a1, a2, b2) < 0)
            & (orient(b1, b2, a1) * orient(b1, b2, a2) < 0))


class Clearance(NamedTuple):
    """Per action, the smallest surface gap (m) over the horizon, and whether a group was cut."""

    people: np.ndarray
    obstacles: np.ndarray
    walls: np.ndarray
    group_cut: np.ndarray


def clearances(scene: Scene, actions, horizon_s: float, dt: float = DT) -> Clearance:
    path = robot_paths(actions, horizon_s, dt)                       # (A, T, 2)
    t = dt * np.arange(path.shape[1])
    n = len(actions)
    people = np.full(n, np.inf)
    if scene.pedestrians:
        p0 = np.array([(p.x, p.y) for p in scene.pedestrians])
        vel = np.array([p.velocity for p in scene.pedestrians])
        ped = p0[:, None] + vel[:, None] * t[None, :, None]          # (P, T, 2)
        gap = np.linalg.norm(path[:, None] - ped[None], axis=-1)
        people = gap.min(axis=(1, 2)) - ROBOT_RADIUS - PERSON_RADIUS
    obstacles = np.full(n, np.inf)
    for o in scene.obstacles:
        dx = np.maximum(np.abs(path[..., 0] - o.x) - o.width / 2, 0)
        dy = np.maximum(np.abs(path[..., 1] - o.y) - o.depth / 2, 0)
        obstacles = np.minimum(obstacles, np.hypot(dx, dy).min(axis=1) - ROBOT_RADIUS)
    walls = (scene.half_width - np.abs(path[..., 0])).min(axis=1) - ROBOT_RADIUS
    cut = np.zeros(n, dtype=bool)
    for members in scene.groups().values():
        pts = [np.array([m.x, m.y]) for m in members]
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                cut |= _crosses(path[:, :-1], path[:, 1:], pts[i], pts[j]).any(axis=1)
    return Clearance(people, obstacles, walls, cut)


def simulate(scene: Scene, action: tuple[str, str], horizon_s: float = 2.0,
             dt: float = 0.1) -> dict:
    """Execute one action for ``horizon_s`` seconds: {"collision", "intrusion", "group_cut"}.

    A collision is touching a pedestrian or an obstacle (or a corridor wall); an intrusion is
    coming within PERSONAL_SPACE (0.5 m, surface to surface) of a pedestrian; a group cut is the
    robot's path crossing a segment between two members of a conversational group.
    """
    c = clearances(scene, [tuple(action)], horizon_s, dt)
    wall_hit = scene.setting == "corridor" and c.walls[0] < 0
    return {"collision": bool(c.people[0] < 0 or c.obstacles[0] < 0 or wall_hit),
            "intrusion": bool(c.people[0] < PERSONAL_SPACE),
            "group_cut": bool(c.group_cut[0])}
