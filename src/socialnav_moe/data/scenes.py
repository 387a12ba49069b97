"""Scenes of socially compliant navigation, the rule-based social planner, a short simulator.

This module samples scenes (:func:`sample_scene`). The scene model (frame, pedestrians,
obstacles, groups) and the simulator live in :mod:`socialnav_moe.data.scene_model`, the social
planner in :mod:`socialnav_moe.data.planner`; import their names from there.
"""

from __future__ import annotations

import numpy as np

from socialnav_moe.data.scene_model import (
    FACINGS,
    GROUP_SHAPES,
    LIGHTINGS,
    MAX_PEOPLE,
    N_SHIRTS,
    OBSTACLE_KINDS,
    SETTINGS,
    Obstacle,
    Pedestrian,
    Scene,
)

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
