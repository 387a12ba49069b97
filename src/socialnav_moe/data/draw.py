"""Egocentric RGB image of a scene: a pinhole camera on the robot, bold shapes, flat colours.

What the dialogue states is drawn so that a small model can read it from pixels:

* distance: perspective. Farther people are smaller and stand higher up (the ground-contact row
  rises toward the horizon); the paving/floor carries a faint line every metre.
* posture: a walking person has legs apart (wider for a faster walker); standing, together.
* facing: the face (skin) shows on the side a person looks to, with a nose, and a white stripe
  marks the front of the torso (centre when facing the robot, the left or right edge when facing
  sideways); seen from behind, the head is all hair and a dark backpack shows.
* groups: members stand close together, facing each other, on one shared shadow.

The scene is drawn at twice the size with Pillow, box-filtered down, then lit (brightness, tint).
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from socialnav_moe.data.scene_model import Obstacle, Pedestrian, Scene

# A camera at 1.6 m with the horizon a quarter down the image: a metre of depth spans 1.6 times
# the rows a 1.0 m camera gives (check-visibility: the stated distance of far people).
CAM_HEIGHT, HORIZON, CEILING, FAR = 1.6, 0.25, 2.6, 16.0
# brightness, (r, g, b) tint
LIGHT = {"day": (1.0, (1.0, 1.0, 1.0)), "overcast": (0.85, (0.93, 0.96, 1.02)),
         "dusk": (0.75, (1.12, 0.85, 0.68)), "night": (0.55, (0.75, 0.82, 1.15))}
SKY = {"day": (120, 180, 240), "overcast": (170, 176, 186), "dusk": (240, 150, 90),
       "night": (25, 30, 70)}
SHIRTS = [(220, 30, 30), (30, 80, 220), (30, 170, 60), (150, 40, 190), (250, 140, 0),
          (0, 170, 170), (230, 40, 150), (120, 80, 40)]
SKIN, HAIR, PANTS, SHADOW = (240, 190, 150), (45, 30, 20), (35, 35, 60), (60, 60, 60)
FRONT, PACK = (255, 255, 255), (20, 20, 20)            # front-of-torso stripe, backpack
# A person, in metres (stylised: wider than life so that it stays legible at 32-64 px).
# The front stripe is half the torso's width and a walker's feet are far apart, so that facing and
# walking stay visible at 5-7 m (check-visibility).
HIP, SHOULDER, TORSO, LEG, STRIPE, HEAD = 0.82, 1.38, 0.3, 0.16, 0.3, 0.17
STAND_SPREAD, WALK_SPREAD = 0.06, (0.2, 0.25)   # half the feet gap, m: standing; walking a + b * speed
OBSTACLE_COLOURS = {"bench": (140, 85, 35), "trash bin": (30, 90, 50), "planter": (190, 90, 50),
                    "traffic cone": (255, 110, 0), "cart": (110, 115, 125),
                    "cardboard box": (200, 160, 100), "wet-floor sign": (250, 220, 0)}


class Camera:
    """Pinhole camera at height CAM_HEIGHT looking along +y; 90 degree horizontal field of view."""

    def __init__(self, size: int):
        self.size, self.f, self.cx, self.hz = size, size / 2, size / 2, HORIZON * size

    def point(self, x: float, y: float, z: float = 0.0) -> tuple[float, float]:
        """Image (u, v) of the point x metres right, y ahead, z above the ground."""
        return self.cx + self.f * x / y, self.hz + self.f * (CAM_HEIGHT - z) / y

    def scale(self, y: float) -> float:
        """Pixels per metre at depth y."""
        return self.f / y


def _shade(colour, k: float) -> tuple[int, int, int]:
    return tuple(int(min(255, max(0, c * k))) for c in colour)


def _quad(cam: Camera, x0, x1, y0, y1, z0=0.0, z1=0.0):
    """The polygon of a ground (z0 == z1) or wall (x0 == x1) patch."""
    return [cam.point(x0, y0, z0), cam.point(x1, y0, z1), cam.point(x1, y1, z1),
            cam.point(x0, y1, z0)]


def _metre_lines(draw, cam: Camera, w: float, colour) -> None:
    for y in range(2, 9):
        draw.line([cam.point(-w, y), cam.point(w, y)], fill=colour, width=1)


def _walkway(draw, cam: Camera, scene: Scene, k: float) -> None:
    s, w = cam.size, scene.half_width
    draw.rectangle([0, 0, s, cam.hz], fill=SKY[scene.lighting])
    draw.rectangle([0, cam.hz - s * 0.06, s, cam.hz], fill=_shade((40, 100, 50), k))   # trees
    draw.rectangle([0, cam.hz, s, s], fill=_shade((80, 150, 60), k))                 # grass
    draw.polygon(_quad(cam, -w, w, 0.3, FAR * 2), fill=_shade((165, 160, 150), k))   # paving
    _metre_lines(draw, cam, w, _shade((140, 135, 128), k))
    for side in (-w, w):                                                             # kerbs
        draw.line([cam.point(side, 0.3), cam.point(side, FAR * 2)], fill=(235, 235, 225), width=2)


def _corridor(draw, cam: Camera, scene: Scene, k: float) -> None:
    s, w = cam.size, scene.half_width
    draw.rectangle([0, 0, s, s], fill=_shade((200, 200, 195), k))                    # ceiling
    wall = _shade((150, 170, 190), k)
    for side in (-w, w):
        draw.polygon(_quad(cam, side, side, 0.2, FAR, 0.0, CEILING), fill=wall)
    draw.polygon(_quad(cam, -w, w, 0.2, FAR), fill=_shade((190, 160, 120), k))       # floor
    _metre_lines(draw, cam, w, _shade((160, 132, 98), k))
    x0, y0 = cam.point(-w, FAR, CEILING)
    x1, y1 = cam.point(w, FAR)
    draw.rectangle([x0, y0, x1, y1], fill=_shade((120, 130, 150), k))                # end wall
    for side in (-w, w):                                                             # skirting
        draw.line([cam.point(side, 0.2), cam.point(side, FAR)], fill=(70, 70, 80), width=2)


def _ellipse_on_ground(draw, cam: Camera, x0, x1, y, depth, colour) -> None:
    u0, v0 = cam.point(x0, y + depth / 2)
    u1, v1 = cam.point(x1, y - depth / 2)
    draw.ellipse([min(u0, u1), v0, max(u0, u1), v1], fill=colour)


def _legs(draw, p: Pedestrian, u: float, v: float, m: float) -> None:
    hip, width = v - HIP * m, max(1, round(LEG * m))
    a, b = WALK_SPREAD
    spread = (a + b * p.speed if p.walking else STAND_SPREAD) * m
    for side in (-1, 1):
        draw.line([(u + side * 0.08 * m, hip), (u + side * spread, v)], fill=PANTS, width=width)


def _torso(draw, p: Pedestrian, u: float, v: float, m: float) -> None:
    top, bottom, half, stripe = v - SHOULDER * m, v - HIP * m, TORSO * m, STRIPE * m
    draw.rectangle([u - half, top, u + half, bottom], fill=SHIRTS[p.shirt])
    if p.facing == "toward":
        draw.rectangle([u - stripe / 2, top, u + stripe / 2, bottom], fill=FRONT)
    elif p.facing == "away":
        draw.rectangle([u - half * 0.6, top + 0.05 * m, u + half * 0.6, top + 0.4 * m], fill=PACK)
    else:
        edge = u - half if p.facing == "left" else u + half - stripe
        draw.rectangle([edge, top, edge + stripe, bottom], fill=FRONT)


def _head(draw, p: Pedestrian, u: float, v: float, m: float) -> None:
    side = {"left": -1, "right": 1}.get(p.facing, 0)
    hu, hv, r = u + side * 0.05 * m, v - (SHOULDER + HEAD) * m, HEAD * m
    box = [hu - r, hv - r, hu + r, hv + r]
    if p.facing == "away":
        draw.ellipse(box, fill=HAIR)
    elif p.facing == "toward":
        draw.ellipse(box, fill=SKIN)
        draw.chord(box, 200, 340, fill=HAIR)                                  # hair on top
    else:
        draw.ellipse(box, fill=HAIR)
        draw.pieslice(box, 90 if side < 0 else -90, 270 if side < 0 else 90, fill=SKIN)
        tip = hu + side * 1.5 * r
        draw.polygon([(hu + side * r * 0.8, hv - r / 3), (tip, hv + r / 5),
                      (hu + side * r * 0.8, hv + r / 2)], fill=SKIN)          # nose


def _person(draw, cam: Camera, p: Pedestrian) -> None:
    u, v = cam.point(p.x, p.y)
    m = cam.scale(p.y)
    _legs(draw, p, u, v, m)
    _torso(draw, p, u, v, m)
    _head(draw, p, u, v, m)


def _obstacle(draw, cam: Camera, o: Obstacle) -> None:
    colour = OBSTACLE_COLOURS[o.kind]
    x0, x1, yf, yb = o.x - o.width / 2, o.x + o.width / 2, o.y - o.depth / 2, o.y + o.depth / 2
    if o.kind in ("traffic cone", "wet-floor sign"):
        (u0, v0), (u1, _) = cam.point(x0, yf), cam.point(x1, yf)
        apex = cam.point(o.x, yf, o.height)
        draw.polygon([(u0, v0), (u1, v0), apex], fill=colour)
        band = cam.point(o.x, yf, o.height * 0.45)[1]
        mark = (255, 255, 255) if o.kind == "traffic cone" else (20, 20, 20)
        draw.line([((u0 * 0.7 + u1 * 0.3)), band, (u0 * 0.3 + u1 * 0.7), band], fill=mark,
                  width=max(1, round(0.08 * cam.scale(yf))))
        return
    draw.polygon(_quad(cam, x0, x1, yf, yb, o.height, o.height), fill=_shade(colour, 1.25))
    (u0, v_top), (u1, v_bottom) = cam.point(x0, yf, o.height), cam.point(x1, yf)
    draw.rectangle([u0, v_top, u1, v_bottom], fill=colour)
    if o.kind == "planter":
        top = cam.point(o.x, o.y, o.height + 0.25)[1]
        draw.ellipse([u0, top, u1, v_top + 0.1 * cam.scale(yf)], fill=(40, 150, 40))
    elif o.kind == "bench":
        draw.line([(u0, (v_top + v_bottom) / 2), (u1, (v_top + v_bottom) / 2)], fill=(90, 50, 20),
                  width=max(1, round(0.06 * cam.scale(yf))))


def _shadows(draw, cam: Camera, scene: Scene) -> None:
    for members in scene.groups().values():
        xs = [m.x for m in members]
        y = float(np.mean([m.y for m in members]))
        _ellipse_on_ground(draw, cam, min(xs) - 0.45, max(xs) + 0.45, y, 0.9, SHADOW)
    for p in scene.pedestrians:
        _ellipse_on_ground(draw, cam, p.x - 0.3, p.x + 0.3, p.y, 0.35, SHADOW)


def _light_matrix(lighting: str) -> tuple[float, ...]:
    """Colour matrix for ``Image.convert``: each band times the brightness and its tint."""
    brightness, (r, g, b) = LIGHT[lighting]
    return (brightness * r, 0, 0, 0, 0, brightness * g, 0, 0, 0, 0, brightness * b, 0)


def render(scene: Scene, size: int) -> np.ndarray:
    """The robot's egocentric view of ``scene``: a (size, size, 3) uint8 RGB array."""
    cam = Camera(2 * size)
    img = Image.new("RGB", (cam.size, cam.size))
    draw = ImageDraw.Draw(img)
    background = _walkway if scene.setting == "walkway" else _corridor
    background(draw, cam, scene, 1.0 + 0.08 * scene.tone)
    _shadows(draw, cam, scene)
    things = [(p.y, 0, p) for p in scene.pedestrians] + [(o.y - o.depth / 2, 1, o)
                                                         for o in scene.obstacles]
    for _, is_obstacle, thing in sorted(things, key=lambda t: (-t[0], t[1])):
        (_obstacle if is_obstacle else _person)(draw, cam, thing)
    lit = img.reduce(2).convert("RGB", _light_matrix(scene.lighting))
    return np.frombuffer(lit.tobytes(), dtype=np.uint8).reshape(size, size, 3).copy()
