"""Scenes of socially compliant navigation, the rule-based social planner, a short simulator.

Frame: the robot stands at the origin facing +y ("forward", metres); +x is to its right. A scene
is a straight walkway (outdoor) or corridor (indoor) of half-width ``half_width`` with up to five
pedestrians (standing or walking in one of four headings), conversational groups (standing
members sharing a ``group`` id), static obstacles (axis-aligned boxes) and a lighting preset.

The planner reads only the scene state. It rolls every moving direction out for a few seconds
(pedestrians keep their velocity), rules out directions that break a social norm, picks the
speeds the situation allows, and keeps only the actions that `simulate` finds safe.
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


# ----------------------------------------------------------------------------- sampling
SITUATIONS = {"clear": 0.14, "following": 0.11, "oncoming": 0.18, "crossing": 0.13,
              "obstacle": 0.18, "group": 0.15, "crowd": 0.11}


def _r(v: float) -> float:
    return round(float(v), 2)


def _pick(rng: np.random.Generator, options):
    return options[int(rng.integers(len(options)))]


class _Layout:
    """Places entities one by one, rejecting spots that overlap or hide another in the view."""

    def __init__(self, rng: np.random.Generator, setting: str, half_width: float):
        self.rng, self.setting, self.hw = rng, setting, half_width
        self.people: list[Pedestrian] = []
        self.obstacles: list[Obstacle] = []

    def _fits(self, x: float, y: float, width: float, spacing: float) -> bool:
        if abs(x) > self.hw - width / 2 or abs(x) + width / 2 > 0.9 * y or not 1.2 <= y <= 7.0:
            return False
        spots = [(p.x, p.y, 0.55) for p in self.people]
        spots += [(o.x, o.y, o.width) for o in self.obstacles]
        for ox, oy, ow in spots:
            if np.hypot(x - ox, y - oy) < spacing + (ow + width) / 4:
                return False
            gap = min(x / y + width / (2 * y), ox / oy + ow / (2 * oy))
            gap -= max(x / y - width / (2 * y), ox / oy - ow / (2 * oy))
            if gap > 0.4 * min(width / y, ow / oy):      # one would hide the other
                return False
        return True

    def person(self, xs, ys, facing=None, speed=0.0, group=-1, spacing=0.6) -> bool:
        """Add one person at a uniform spot in the x and y ranges; False when none fits."""
        for _ in range(12):
            x, y = _r(self.rng.uniform(*xs)), _r(self.rng.uniform(*ys))
            if len(self.people) < MAX_PEOPLE and self._fits(x, y, 0.55, spacing):
                face = facing or _pick(self.rng, list(FACINGS))
                self.people.append(Pedestrian(x, y, face, _r(speed), group,
                                              int(self.rng.integers(N_SHIRTS))))
                return True
        return False

    def walker(self, xs, ys, facing) -> bool:
        return self.person(xs, ys, facing, self.rng.uniform(0.8, 1.4))

    def group(self, cx_range, ys) -> bool:
        """Two or three people standing close together, facing each other."""
        three = self.rng.random() < 0.4 and len(self.people) <= MAX_PEOPLE - 3
        gid = 1 + max([p.group for p in self.people], default=-1)
        for _ in range(12):
            cx, cy = self.rng.uniform(*cx_range), self.rng.uniform(*ys)
            spots = [(_r(cx + dx), _r(cy + dy), f) for dx, dy, f in GROUP_SHAPES[three]]
            if all(self._fits(x, y, 0.55, 0.5) for x, y, _ in spots):
                self.people += [Pedestrian(x, y, f, 0.0, gid, int(self.rng.integers(N_SHIRTS)))
                                for x, y, f in spots]
                return True
        return False

    def obstacle(self, xs, ys) -> bool:
        kinds = OBSTACLE_KINDS[self.setting]
        kind = _pick(self.rng, list(kinds))
        w, d, h = kinds[kind]
        for _ in range(12):
            x, y = _r(self.rng.uniform(*xs)), _r(self.rng.uniform(*ys))
            if self._fits(x, y, w, 0.5):
                self.obstacles.append(Obstacle(kind, x, y, w, d, h))
                return True
        return False

    def distractor(self) -> None:
        """Something off the robot's path: a person at the side or far ahead, or a side obstacle."""
        side = _pick(self.rng, (-1.0, 1.0))
        kind = self.rng.integers(3)
        if kind == 0:
            lateral = sorted((side * 1.7, side * (self.hw - 0.3)))
            if self.rng.random() < 0.4:
                self.person(lateral, (2.5, 6.5))
            else:
                self.walker(lateral, (3.5, 6.5), _pick(self.rng, ("toward", "away")))
        elif kind == 1:
            self.person((-1.5, 1.5), (6.0, 7.0), None, _pick(self.rng, (0.0, 0.9)))
        else:
            self.obstacle(sorted((side * (self.hw - 0.7), side * (self.hw - 0.3))), (2.0, 6.0))


def _situation(lay: _Layout, situation: str) -> None:
    """Place the entities that make the named situation."""
    rng, side = lay.rng, _pick(lay.rng, (-1.0, 1.0))
    if situation == "following":
        lay.person((-0.5, 0.5), (2.5, 5.0), "away", rng.uniform(0.5, 1.0))
    elif situation == "oncoming":
        lay.walker((-0.8, 0.8), (3.5, 6.5), "toward")
    elif situation == "crossing":
        x0 = side * rng.uniform(0.3, 1.6)
        lay.walker(sorted((x0, x0 + 0.2 * side)), (1.6, 3.8), "right" if side < 0 else "left")
    elif situation == "obstacle":
        lay.obstacle((-1.0, 1.0), (1.8, 4.0))
    elif situation == "group":
        lay.group((-1.0, 1.0), (2.2, 4.2))
    elif situation == "crowd":                       # people all around, one lane left open
        lane = _pick(rng, (-0.9, 0.0, 0.9))
        for _ in range(int(rng.integers(3, 6))):
            walking = rng.random() < 0.4
            x = _pick(rng, (-1.0, 1.0)) * rng.uniform(0.75, 1.6)
            lay.person((lane + x - 0.1, lane + x + 0.1), (1.8, 5.5), None,
                       rng.uniform(0.6, 1.2) * walking, spacing=0.8)


def sample_scene(rng: np.random.Generator) -> Scene:
    """One random scene; the situation mix keeps the annotated actions balanced."""
    names = list(SITUATIONS)
    situation = names[rng.choice(len(names), p=list(SITUATIONS.values()))]
    setting = SETTINGS[int(rng.integers(2))]
    half_width = _r(rng.uniform(2.0, 3.2) if setting == "walkway" else rng.uniform(1.8, 2.6))
    lay = _Layout(rng, setting, half_width)
    _situation(lay, situation)
    for _ in range(int(rng.integers(0, 3))):
        lay.distractor()
    return Scene(setting, half_width, LIGHTINGS[int(rng.integers(4))], _r(rng.uniform(-1, 1)),
                 tuple(lay.people), tuple(lay.obstacles), situation)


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


# ----------------------------------------------------------------------------- planner
@dataclass
class Analysis:
    acceptable: list[tuple[str, str]]
    preferred: tuple[str, str]
    norms: list[str]


def _ahead(p: Pedestrian, depth: float, lateral: float) -> bool:
    return 0 < p.y < depth and abs(p.x) < lateral


def _oncoming(scene: Scene) -> bool:
    return any(p.walking and p.facing == "toward" and _ahead(p, 7.0, 1.0)
               for p in scene.pedestrians)


def _crossing(scene: Scene) -> bool:
    """Someone walking sideways close ahead who is about to enter (or is in) the robot's lane."""
    return any(p.walking and p.facing in ("left", "right") and _ahead(p, 4.5, 2.5)
               and (abs(p.x) < 0.6 or p.x * p.velocity[0] < 0) for p in scene.pedestrians)


def _speeds(scene: Scene, crossing: bool, crowd: bool, caution: bool) -> tuple[list[str], str]:
    """Allowed speeds and the preferred one, from how close people are."""
    near = min((p.distance for p in scene.pedestrians if p.y > 0), default=np.inf)
    groups_near = any(m.distance < 2.5 for ms in scene.groups().values() for m in ms)
    if crossing or crowd or near < 1.8 or groups_near:
        return ["slow"], "slow"
    if near < 4.0:
        return ["slow", "moderate"], "slow" if near < 2.5 else "moderate"
    return ["moderate", "fast"], "moderate" if caution else "fast"


def _direction_score(d: str, c: Clearance, i: int) -> float:
    """Preference among open directions: more room, smaller turns, keep to the right."""
    room = min(c.people[i], c.obstacles[i], 0.6)
    return room - 0.35 * ("turn" in d) + 0.1 * ("right" in d)


@lru_cache(maxsize=1)
def _lateral_reach() -> np.ndarray:
    """How far sideways each move takes the robot within SAFETY_S at moderate speed."""
    return np.abs(robot_paths([(d, "moderate") for d in MOVES], SAFETY_S, DT)[..., 0]).max(axis=1)


def _lookahead(scene: Scene) -> tuple[Clearance, np.ndarray]:
    """Rollouts of every move, and which moves keep clear of people, obstacles, groups, walls."""
    look = clearances(scene, [(d, "moderate") for d in MOVES], LOOKAHEAD_S)
    open_ = ((look.people >= LOOKAHEAD_GAP) & (look.obstacles >= 0.3) & ~look.group_cut
             & (scene.half_width - _lateral_reach() >= ROBOT_RADIUS))
    return look, open_


def free_space(scene: Scene) -> dict[str, bool]:
    """Whether there is room to move to the "left", "ahead" and to the "right"."""
    ok = dict(zip(MOVES, _lookahead(scene)[1]))
    return {"left": bool(ok["slight left"] or ok["turn left"]), "ahead": bool(ok["move forward"]),
            "right": bool(ok["slight right"] or ok["turn right"])}


def _norms(scene: Scene, look: Clearance, open_: np.ndarray) -> list[str]:
    """The social norms that shape the decision, in NORMS order."""
    oncoming, crossing = _oncoming(scene), _crossing(scene)
    applies = {
        "proxemics": bool((look.people < LOOKAHEAD_GAP).any())
        or any(p.distance < 2.0 for p in scene.pedestrians),
        "pass_right": oncoming,
        "group_no_cut": bool(look.group_cut.any()) or any(
            _ahead(m, 5.0, 1.2) for ms in scene.groups().values() for m in ms),
        "yield_crossing": crossing,
        "slow_near_crowd": sum(_ahead(p, 5.5, 2.5) for p in scene.pedestrians) >= 3,
        "obstacle_avoid": bool(look.obstacles[0] < 0.3),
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


def _safe(scene: Scene, candidates: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """The candidates that `simulate` finds free of intrusion, contact and group cuts."""
    if not candidates:
        return []
    c = clearances(scene, candidates, SAFETY_S)
    ok = ((c.people >= PERSONAL_SPACE) & (c.obstacles >= 0.1) & (c.walls >= 0) & ~c.group_cut)
    return [a for a, good in zip(candidates, ok) if good]


def analyse(scene: Scene) -> Analysis:
    """The norms that apply, the acceptable actions and the planner's preferred one."""
    look, open_ = _lookahead(scene)
    norms = _norms(scene, look, open_)
    crossing = "yield_crossing" in norms
    caution = norms != ["clear_path"]
    speeds, speed = _speeds(scene, crossing, "slow_near_crowd" in norms, caution)
    safe = _safe(scene, [(d, s) for d in _directions(open_, norms) for s in speeds])
    moves = list(dict.fromkeys(d for d, _ in safe))
    near_front = any(_ahead(p, 3.0, 1.5) for p in scene.pedestrians)
    stop_ok = crossing or not moves or near_front or not open_[0]
    acceptable = safe + ([("stop", "slow")] if stop_ok else [])
    if crossing or not moves:
        return Analysis(acceptable, ("stop", "slow"), norms)
    best = max(moves, key=lambda d: _direction_score(d, look, MOVES.index(d)))
    preferred = (best, speed) if (best, speed) in safe else next(a for a in safe if a[0] == best)
    return Analysis(acceptable, preferred, norms)


def acceptable_actions(scene: Scene) -> list[tuple[str, str]]:
    """Every (direction, speed) a socially compliant annotator would accept here."""
    return analyse(scene).acceptable


def annotate(a: Analysis, rng: np.random.Generator) -> tuple[str, str]:
    """Draw an acceptable action as a human annotator would: mostly the preferred one."""
    weights = np.cumsum([1.0 if act == a.preferred else 0.3 if a.preferred[0] == act[0] else 0.1
                         for act in a.acceptable])
    return a.acceptable[int(np.searchsorted(weights, rng.random() * weights[-1], side="right"))]


def plan(scene: Scene, rng: np.random.Generator) -> tuple[tuple[str, str], list[str]]:
    """The annotated action and the norms that applied."""
    a = analyse(scene)
    return annotate(a, rng), a.norms
