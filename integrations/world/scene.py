"""Layout and geometry of the synthetic driving world: road, camera path, cuboids.

World frame (OpenCV-like, metres): x right, y *down*, z forward at the start; the ground is the
plane y = 0, so "up" is -y and heights are negative y. The road is a smooth curve in the x-z
plane parametrised by arc length ``s``; ``d`` is the signed lateral offset, positive to the
right of the direction of travel. Everything that is not the ground or the sky is an upright
cuboid (rotated about y only): buildings, poles, trees, kiosks, posters, parked and moving cars.

A heading ``psi`` is a yaw about +y; ``R_y(psi)`` maps a local frame (x right, z forward) into
the world, so forward is (sin psi, 0, cos psi) and right is (cos psi, 0, -sin psi).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import textures as tx

CAMERA_HEIGHT = 1.65  # metres above the road, as KITTI's
LANE_WIDTH = 3.5
CAMERA_LANE = 0.5 * LANE_WIDTH  # the camera drives in the right lane
ROAD_STEP = 0.25  # arc-length sampling of the road centreline (m)

# Patterns drawn over a cuboid's texture (see world_render.py).
PLAIN, FACADE, CAR_BODY, CAR_CABIN = 0, 1, 2, 3


def rot_y(psi: float) -> np.ndarray:
    """(3, 3) rotation by ``psi`` radians about +y (world y down)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(a: float) -> np.ndarray:
    """(3, 3) rotation about +x (pitch)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(a: float) -> np.ndarray:
    """(3, 3) rotation about +z (roll)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def smooth_noise(rng: np.random.Generator, t: np.ndarray, amplitude: float,
                 periods: tuple[float, float], terms: int = 3) -> np.ndarray:
    """A smooth random signal: a sum of ``terms`` sinusoids with random periods and phases.

    Args:
        rng: the generator.
        t: (N,) sample positions.
        amplitude: the peak of the sum is at most this.
        periods: (min, max) period, same unit as ``t``.
        terms: number of sinusoids.

    Returns:
        (N,) float64.
    """
    out = np.zeros_like(t, dtype=np.float64)
    weights = rng.uniform(0.5, 1.0, terms)
    weights *= amplitude / weights.sum()
    for w in weights:
        period = rng.uniform(*periods)
        out += w * np.sin(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi))
    return out


@dataclass(frozen=True)
class Road:
    """The road centreline, sampled every ``ROAD_STEP`` metres of arc length.

    Attributes:
        s: (M,) arc length, increasing.
        x, z: (M,) centreline in the world x-z plane.
        psi: (M,) heading (yaw) at each sample.
        kerb: lateral offset of the kerbs (|d|), metres.
        sidewalk: sidewalk width beyond the kerb, metres.
    """

    s: np.ndarray
    x: np.ndarray
    z: np.ndarray
    psi: np.ndarray
    kerb: float
    sidewalk: float

    def at(self, s: np.ndarray | float, d: np.ndarray | float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World (x, z) of the point at arc length ``s`` and lateral offset ``d``, and the heading there."""
        psi = np.interp(s, self.s, self.psi)
        x = np.interp(s, self.s, self.x) + d * np.cos(psi)
        z = np.interp(s, self.s, self.z) - d * np.sin(psi)
        return x, z, psi


def make_road(rng: np.random.Generator, s_min: float, s_max: float) -> Road:
    """A gently curving road: curvature is a smooth random signal, |curvature| <= 1/110 m^-1."""
    s = np.arange(s_min, s_max + ROAD_STEP, ROAD_STEP)
    kappa = smooth_noise(rng, s, rng.uniform(0.002, 0.009), (70.0, 320.0))
    psi = np.cumsum(kappa) * ROAD_STEP
    psi -= np.interp(0.0, s, psi)  # heading 0 where the camera starts
    x = np.cumsum(np.sin(psi)) * ROAD_STEP
    z = np.cumsum(np.cos(psi)) * ROAD_STEP
    x -= np.interp(0.0, s, x)
    z -= np.interp(0.0, s, z)
    return Road(s, x, z, psi, kerb=float(rng.uniform(5.3, 6.3)), sidewalk=float(rng.uniform(2.2, 3.6)))


def camera_path(rng: np.random.Generator, road: Road, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world poses of a car driving in the right lane.

    About 0.8-1.2 m per frame (smoothly varying speed), yaw following the road plus a little
    steering, small smooth pitch/roll jitter and a centimetre of bounce.

    Returns:
        poses: (frames, 4, 4) float64 camera-to-world (OpenCV camera axes).
        s_cam: (frames,) arc length of the camera along the road.
    """
    t = np.arange(frames, dtype=np.float64)
    speed = np.clip(1.0 + smooth_noise(rng, t, 0.17, (25.0, 90.0)), 0.8, 1.2)
    s_cam = np.concatenate([[0.0], np.cumsum(speed[:-1])])
    x, z, psi = road.at(s_cam, CAMERA_LANE)
    yaw = psi + smooth_noise(rng, t, np.deg2rad(0.6), (12.0, 40.0))
    pitch = smooth_noise(rng, t, np.deg2rad(0.5), (4.0, 15.0))
    roll = smooth_noise(rng, t, np.deg2rad(0.4), (5.0, 18.0))
    y = -CAMERA_HEIGHT + smooth_noise(rng, t, 0.012, (3.0, 8.0))
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for i in range(frames):
        poses[i, :3, :3] = rot_y(yaw[i]) @ rot_x(pitch[i]) @ rot_z(roll[i])
        poses[i, :3, 3] = (x[i], y[i], z[i])
    return poses, s_cam


class BoxList:
    """Accumulates cuboids; ``arrays()`` returns them as a struct of arrays.

    Each box: centre (x, y, z) world, half extents (hx, hy, hz) in its local frame, yaw,
    texture id, texel size (u, v) in metres, texture offset (u, v) in metres, RGB tint,
    pattern id and four pattern parameters.
    """

    FIELDS = ("centre", "half", "yaw", "texture", "texel", "offset", "tint", "pattern", "param")

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def add(self, x: float, z: float, yaw: float, size: tuple[float, float, float], texture: int,
            texel: tuple[float, float], tint: np.ndarray, pattern: int = PLAIN,
            param: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0), offset: tuple[float, float] = (0.0, 0.0),
            base: float = 0.0) -> None:
        """Add an upright box whose footprint centre is (x, z), standing ``base`` m above the ground.

        ``size`` is (width along local x, height, length along local z).
        """
        w, h, length = size
        centre = (x, -(base + 0.5 * h), z)
        self.rows.append((centre, (0.5 * w, 0.5 * h, 0.5 * length), yaw, texture, texel, offset,
                          tuple(np.asarray(tint, float)), pattern, tuple(param) + (0.0,) * (4 - len(param))))

    def arrays(self) -> dict[str, np.ndarray]:
        """The boxes as arrays, one row per box (empty arrays of the right shape if none)."""
        cols = list(zip(*self.rows)) if self.rows else [()] * len(self.FIELDS)
        shapes = {"centre": (0, 3), "half": (0, 3), "texel": (0, 2), "offset": (0, 2), "tint": (0, 3), "param": (0, 4)}
        out = {}
        for name, col in zip(self.FIELDS, cols):
            dtype = np.int64 if name in ("texture", "pattern") else np.float64
            arr = np.array(col, dtype=dtype)
            out[name] = arr.reshape(shapes[name]) if arr.size == 0 and name in shapes else arr
        return out


def _jitter(rng: np.random.Generator, rgb: tuple[float, float, float], amount: float = 0.08) -> np.ndarray:
    return np.clip(np.asarray(rgb) * rng.uniform(1 - amount, 1 + amount, 3), 0.02, 1.2)


FACADE_TINTS = ((0.78, 0.45, 0.36), (0.85, 0.78, 0.64), (0.7, 0.7, 0.7), (0.92, 0.88, 0.8),
                (0.75, 0.6, 0.45), (0.6, 0.62, 0.66), (0.88, 0.7, 0.52))
CAR_PAINTS = ((0.85, 0.85, 0.85), (0.55, 0.56, 0.58), (0.1, 0.1, 0.11), (0.6, 0.08, 0.07),
              (0.1, 0.2, 0.45), (0.3, 0.32, 0.3), (0.75, 0.72, 0.6))


def add_building(boxes: BoxList, rng: np.random.Generator, road: Road, s: float, length: float,
                 side: int, setback: float) -> None:
    """A building whose street facade starts ``setback`` m from the centreline."""
    depth, height = rng.uniform(8.0, 15.0), rng.uniform(5.0, 17.0)
    x, z, psi = road.at(s + 0.5 * length, side * (setback + 0.5 * depth))
    kind = rng.choice([tx.BRICK, tx.CONCRETE, tx.GRAVEL], p=[0.5, 0.3, 0.2])
    texel = {tx.BRICK: 2.6 / 1024, tx.CONCRETE: 9.0 / 1024, tx.GRAVEL: 6.0 / 1024}[int(kind)]
    tint = _jitter(rng, FACADE_TINTS[rng.integers(len(FACADE_TINTS))])
    floor_h, period = rng.uniform(2.9, 3.6), rng.uniform(2.2, 3.8)
    param = (floor_h, period, rng.uniform(0.35, 0.6), rng.uniform(0, 1000))
    boxes.add(x, z, psi, (depth, height, length), int(kind), (texel, texel), tint, FACADE, param,
              offset=tuple(rng.uniform(0, 50, 2)))


def add_car(boxes: BoxList, rng: np.random.Generator, x: float, z: float, psi: float,
            paint: np.ndarray | None = None) -> None:
    """A car: a body box with wheels and a glazed cabin box on top; length along the heading."""
    length, width = rng.uniform(3.9, 4.8), rng.uniform(1.7, 1.9)
    body_h, cabin_h = rng.uniform(0.85, 1.0), rng.uniform(0.45, 0.6)
    paint = _jitter(rng, CAR_PAINTS[rng.integers(len(CAR_PAINTS))], 0.05) if paint is None else paint
    texel = (1.5 / 1024, 1.5 / 1024)
    boxes.add(x, z, psi, (width, body_h, length), tx.PAINT, texel, paint, CAR_BODY)
    fwd = np.array([np.sin(psi), np.cos(psi)]) * rng.uniform(-0.18, 0.02) * length
    boxes.add(x + fwd[0], z + fwd[1], psi, (width * 0.9, cabin_h, length * rng.uniform(0.48, 0.58)),
              tx.PAINT, texel, paint, CAR_CABIN, base=body_h)


def add_street_furniture(boxes: BoxList, rng: np.random.Generator, road: Road, s: float, side: int) -> None:
    """One of: street lamp, tree, kiosk with a poster, bin, sign, at arc length ``s``."""
    k, sw = road.kerb, road.sidewalk
    kind = rng.choice(["lamp", "tree", "kiosk", "bin", "sign"], p=[0.3, 0.3, 0.15, 0.15, 0.1])
    grey = _jitter(rng, (0.45, 0.46, 0.48))
    metal = (3.0 / 1024, 3.0 / 1024)
    if kind == "lamp":
        x, z, psi = road.at(s, side * (k + 0.4))
        h = rng.uniform(6.0, 8.0)
        boxes.add(x, z, psi, (0.16, h, 0.16), tx.PAINT, metal, grey)
        xa, za, _ = road.at(s, side * (k - 0.5))
        boxes.add(xa, za, psi, (1.9, 0.12, 0.12), tx.PAINT, metal, grey, base=h - 0.2)
        xl, zl, _ = road.at(s, side * (k - 1.2))
        boxes.add(xl, zl, psi, (0.6, 0.18, 0.3), tx.PAINT, metal, _jitter(rng, (0.8, 0.8, 0.75)), base=h - 0.35)
    elif kind == "tree":
        x, z, psi = road.at(s, side * (k + rng.uniform(0.8, 1.4)))
        trunk = rng.uniform(2.0, 3.0)
        boxes.add(x, z, psi, (0.3, trunk + 0.5, 0.3), tx.GRAVEL, metal, _jitter(rng, (0.35, 0.25, 0.18)))
        leaf = _jitter(rng, (0.25, 0.42, 0.16), 0.15)
        crowns = [(rng.uniform(2.6, 3.6), rng.uniform(1.8, 2.6)), (rng.uniform(1.6, 2.4), rng.uniform(1.2, 1.8))]
        for j, (w, h) in enumerate(crowns):
            boxes.add(x, z, psi + (0.0, np.pi / 4)[j], (w, h, w), tx.GRASS, (2.0 / 1024,) * 2, leaf,
                      base=trunk + j * 1.2, offset=tuple(rng.uniform(0, 9, 2)))
    elif kind == "kiosk":
        x, z, psi = road.at(s, side * (k + 0.6 + 0.5 * sw))
        w, h, length = rng.uniform(1.4, 2.2), rng.uniform(2.2, 2.8), rng.uniform(1.8, 3.0)
        boxes.add(x, z, psi, (w, h, length), tx.CONCRETE, metal, _jitter(rng, (0.7, 0.65, 0.55), 0.2))
        poster = int(rng.choice(tx.POSTERS[:5]))
        th, tw = tx.load_textures()[poster].size
        ph = min(h - 0.4, 0.9 * length * th / tw)
        px, pz, _ = road.at(s, side * (k + 0.6 + 0.5 * sw - 0.5 * w - 0.03))
        boxes.add(px, pz, psi, (0.04, ph, ph * tw / th), poster, (ph * tw / th / tw, ph / th),
                  np.ones(3), base=0.3)
    elif kind == "bin":
        x, z, psi = road.at(s, side * (k + rng.uniform(0.5, 1.0)))
        size = (rng.uniform(0.8, 1.4), rng.uniform(1.0, 1.4), rng.uniform(1.0, 1.8))
        colour = ((0.2, 0.4, 0.25), (0.25, 0.3, 0.5))[rng.integers(2)]
        boxes.add(x, z, psi, size, tx.PAINT, metal, _jitter(rng, colour))
    else:
        x, z, psi = road.at(s, side * (k + 0.3))
        boxes.add(x, z, psi, (0.08, 2.4, 0.08), tx.PAINT, metal, grey)
        th, tw = tx.load_textures()[tx.POSTERS[5]].size
        boxes.add(x, z, psi, (0.05, 0.7, 0.7 * tw / th), tx.POSTERS[5], (0.7 / th, 0.7 / th), np.ones(3), base=1.9)


def layout(rng: np.random.Generator, road: Road, s_min: float, s_max: float) -> BoxList:
    """All static cuboids along both sides of the road, walking ``s`` forward."""
    boxes = BoxList()
    k, sw = road.kerb, road.sidewalk
    for side in (-1, 1):
        s = s_min
        while s < s_max:  # street front: buildings with gaps
            length = rng.uniform(8.0, 24.0)
            add_building(boxes, rng, road, s, length, side, k + sw + rng.uniform(0.0, 3.0))
            s += length + (rng.uniform(0.3, 3.0) if rng.random() < 0.6 else rng.uniform(5.0, 16.0))
        s = s_min + rng.uniform(0, 20)
        while s < s_max:  # a back row, seen through the gaps
            length = rng.uniform(12.0, 30.0)
            add_building(boxes, rng, road, s, length, side, k + sw + rng.uniform(20.0, 32.0))
            s += length + rng.uniform(2.0, 15.0)
        s = s_min + rng.uniform(0, 10)
        while s < s_max:  # parked cars in the parking strip
            if rng.random() < 0.65:
                x, z, psi = road.at(s, side * (k - 1.05))
                add_car(boxes, rng, x, z, psi + (np.pi if rng.random() < 0.2 else 0.0))
                s += rng.uniform(5.2, 7.5)
            else:
                s += rng.uniform(6.0, 25.0)
        s = s_min + rng.uniform(0, 8)
        while s < s_max:  # lamps, trees, kiosks, bins, signs on the sidewalk
            add_street_furniture(boxes, rng, road, s, side)
            s += rng.uniform(6.0, 18.0)
    return boxes


@dataclass(frozen=True)
class MovingCar:
    """A car driving along the road: at frame t it is at arc length ``s0 + speed * t``.

    ``speed`` is signed (m/frame; negative = oncoming, in the left lane).
    """

    s0: float
    speed: float
    lane: float
    seed: int


def moving_cars(rng: np.random.Generator, count: int) -> list[MovingCar]:
    """Alternately a car ahead in the camera's lane, pulling away, and an oncoming car.

    A later car in a lane starts at least 10 m beyond the one before it (farther along the road),
    and its speed along the road is not lower, so no two cars of a lane drive through each other
    (a car is at most 4.8 m long)."""
    cars: list[MovingCar] = []
    for i in range(count):
        seed = int(rng.integers(2**31))
        if i % 2 == 0:
            s0, speed, lane = rng.uniform(11.0, 22.0) + 16.0 * (i // 2), rng.uniform(1.25, 1.55), CAMERA_LANE
        else:
            s0, speed, lane = rng.uniform(35.0, 90.0) + 30.0 * (i // 2), -rng.uniform(0.8, 1.4), -CAMERA_LANE
        if i >= 2:  # the lane's previous car is cars[i - 2]
            s0, speed = max(s0, cars[i - 2].s0 + 10.0), max(speed, cars[i - 2].speed)
        cars.append(MovingCar(float(s0), float(speed), lane, seed))
    return cars


def moving_boxes(road: Road, cars: list[MovingCar], frame: int) -> BoxList:
    """The cuboids of the moving cars at ``frame`` (each car's shape fixed by its seed)."""
    boxes = BoxList()
    for car in cars:
        x, z, psi = road.at(car.s0 + car.speed * frame, car.lane)
        heading = float(psi) + (np.pi if car.speed < 0 else 0.0)
        add_car(boxes, np.random.default_rng(car.seed), float(x), float(z), heading)
    return boxes
