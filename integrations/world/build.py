"""One sequence's scene: layout, camera path, lighting, and the ground map.

The ground (road, markings, kerbs, sidewalks, verges, static shadows) is a top-down raster in
the world x-z plane, drawn once per sequence with anti-aliased polygons and sampled with
trilinear filtering; fine structure comes from tiled photographs (gravel for asphalt, brick
for paving, grass for verges) blended by per-texel weights stored in the map. Shadows of the
static cuboids are their corners projected along the sun onto the ground (sun and scene are
fixed within a sequence, so shading is the same from every viewpoint, which keeps photometric
constancy between frames).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import scene as ws
from .textures import Texture, pyramid

MAX_MAP_CELLS = 10e6  # bound on the ground raster's size; the cell grows for long sequences
SUBPIX = 4  # cv2 drawing: fixed-point bits
BRIGHT = 200  # the ground's brightness channel stores 1.0 as this value


@dataclass(frozen=True)
class Light:
    """Per-sequence lighting and camera response (all linear RGB in [0, ~1.5]).

    Attributes:
        sun: (3,) unit vector towards the sun (world, y down).
        sun_rgb, ambient_rgb: irradiance of the sun and of the sky.
        horizon_rgb, zenith_rgb: sky colour at the horizon and straight up; the haze colour is the horizon's.
        haze: distance (m) at which haze reaches 1 - 1/e.
        exposure: (3,) gain per channel (exposure times white balance).
        gamma: output exponent.
        clouds: (h, w) cloud cover in [0, 1] over (azimuth, elevation).
    """

    sun: np.ndarray
    sun_rgb: np.ndarray
    ambient_rgb: np.ndarray
    horizon_rgb: np.ndarray
    zenith_rgb: np.ndarray
    haze: float
    exposure: np.ndarray
    gamma: float
    clouds: np.ndarray


@dataclass(frozen=True)
class GroundMap:
    """Top-down raster of the ground plane.

    Attributes:
        x0, z0: world position of the raster's corner; ``cell`` metres per texel.
        albedo: RGB uint8 texture (colour / 255).
        aux: uint8 texture with channels (paving weight, grass weight, sun shadow) / 255 and
            brightness (asphalt wear, contact shadows under cars) / ``BRIGHT``.
    """

    x0: float
    z0: float
    cell: float
    albedo: Texture
    aux: Texture


@dataclass(frozen=True)
class Scene:
    """Everything needed to render one sequence.

    Attributes:
        road: the road.
        poses: (F, 4, 4) camera-to-world poses, world = road frame.
        static: struct-of-arrays of static cuboids (see ``BoxList.arrays``).
        cars: the moving cars.
        ground: the ground map.
        light: lighting and camera response.
    """

    road: ws.Road
    poses: np.ndarray
    static: dict[str, np.ndarray]
    cars: list[ws.MovingCar]
    ground: GroundMap
    light: Light


def make_light(rng: np.random.Generator) -> Light:
    """Mild per-sequence differences: sun position, colour temperature, exposure, haze, clouds."""
    azimuth, elevation = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(25, 60))
    sun = np.array([np.cos(elevation) * np.sin(azimuth), -np.sin(elevation), np.cos(elevation) * np.cos(azimuth)])
    warm = rng.uniform(-1, 1)
    sun_rgb = rng.uniform(0.75, 0.95) * np.array([1.0 + 0.06 * warm, 1.0, 1.0 - 0.08 * warm])
    ambient_rgb = rng.uniform(0.35, 0.45) * np.array([0.95, 0.98, 1.05])
    zenith = np.array([0.35, 0.55, 0.9]) * rng.uniform(0.85, 1.05)
    horizon = np.array([0.82, 0.86, 0.9]) * rng.uniform(0.9, 1.05)
    noise = np.tile(rng.standard_normal((64, 256)).astype(np.float32), (1, 3))  # periodic in azimuth
    noise = cv2.GaussianBlur(noise, (0, 0), 3.0)[:, 256:512].copy()
    noise /= noise.std() + 1e-6
    clouds = np.clip((noise - rng.uniform(0.0, 1.2)) * 0.6, 0, 1).astype(np.float32)
    exposure = rng.uniform(0.95, 1.15) * rng.uniform(0.96, 1.04, 3)
    return Light(sun, sun_rgb, ambient_rgb, horizon, zenith, float(rng.uniform(250, 600)),
                 exposure, float(rng.uniform(0.9, 1.05)), clouds)


class _Canvas:
    """Drawing helper: world (x, z) polygons onto the ground raster."""

    def __init__(self, x0: float, z0: float, cell: float, shape: tuple[int, int]) -> None:
        self.x0, self.z0, self.cell, self.shape = x0, z0, cell, shape

    def pts(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        col = (np.asarray(x) - self.x0) / self.cell - 0.5
        row = (np.asarray(z) - self.z0) / self.cell - 0.5
        return np.round(np.stack([col, row], -1) * (1 << SUBPIX)).astype(np.int32)

    def fill(self, image: np.ndarray, polys: list[np.ndarray], value: tuple) -> None:
        if polys:
            cv2.fillPoly(image, polys, value, lineType=cv2.LINE_AA, shift=SUBPIX)

    def strip(self, road: ws.Road, s0: float, s1: float, d0: float, d1: float) -> np.ndarray:
        """Polygon of the road-aligned strip s in [s0, s1], d in [d0, d1]."""
        s = np.linspace(s0, s1, max(2, int((s1 - s0) / 1.0) + 2))
        xa, za, _ = road.at(s, d0)
        xb, zb, _ = road.at(s[::-1], d1)
        return self.pts(np.concatenate([xa, xb]), np.concatenate([za, zb]))


def _markings(road: ws.Road, rng: np.random.Generator, cv: _Canvas, s0: float, s1: float) -> list[np.ndarray]:
    """Dashed centre line, optional parking lines, one or two zebra crossings."""
    polys = []
    dash, gap = rng.uniform(2.5, 3.5), rng.uniform(5.0, 7.0)
    s = s0 + rng.uniform(0, dash + gap)
    while s < s1:
        polys.append(cv.strip(road, s, s + dash, -0.07, 0.07))
        s += dash + gap
    if rng.random() < 0.7:
        polys += [cv.strip(road, s0, s1, side * ws.LANE_WIDTH - 0.06, side * ws.LANE_WIDTH + 0.06) for side in (-1, 1)]
    for _ in range(int(rng.integers(1, 3))):
        sc = rng.uniform(15.0, max(20.0, s1 - 60.0))
        d = -road.kerb + 0.6
        while d + 0.5 < road.kerb - 0.6:
            polys.append(cv.strip(road, sc, sc + 3.0, d, d + 0.5))
            d += 1.0
    return polys


def _shadow_polys(static: dict[str, np.ndarray], sun: np.ndarray, cv: _Canvas) -> list[np.ndarray]:
    """Each static box's 8 corners projected along the sun onto y = 0, as a convex hull."""
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    polys = []
    for c, h, yaw in zip(static["centre"], static["half"], static["yaw"]):
        corners = c + (signs * h) @ ws.rot_y(yaw).T
        tau = -corners[:, 1] / -sun[1]
        ground = corners - tau[:, None] * sun
        polys.append(cv2.convexHull(cv.pts(ground[:, 0], ground[:, 2])))
    return polys


def make_ground(rng: np.random.Generator, road: ws.Road, static: dict[str, np.ndarray], light: Light,
                s0: float, s1: float) -> GroundMap:
    """Rasterise the ground between arc lengths s0 and s1 (and 60 m either side)."""
    ss = np.linspace(s0, s1, 200)
    xs, zs = [], []
    for d in (-60.0, 60.0):
        x, z, _ = road.at(ss, d)
        xs.append(x)
        zs.append(z)
    x0, x1 = np.min(xs) - 5, np.max(xs) + 5
    z0, z1 = np.min(zs) - 5, np.max(zs) + 5
    cell = max(0.06, float(np.sqrt((x1 - x0) * (z1 - z0) / MAX_MAP_CELLS)), max(x1 - x0, z1 - z0) / 16000)
    shape = (int(np.ceil((z1 - z0) / cell)), int(np.ceil((x1 - x0) / cell)))
    cv = _Canvas(float(x0), float(z0), cell, shape)
    k, sw = road.kerb, road.sidewalk

    def rgb(c: tuple, jitter: float = 0.05) -> tuple:
        return tuple(float(v) for v in np.clip(np.asarray(c) * rng.uniform(1 - jitter, 1 + jitter, 3), 0, 1) * 255)

    albedo = np.empty(shape + (3,), np.uint8)
    albedo[:] = rgb((0.34, 0.38, 0.22), 0.1)
    paving, grass = np.zeros(shape, np.uint8), np.full(shape, 255, np.uint8)
    sidewalks = [cv.strip(road, s0, s1, side * k, side * (k + sw)) for side in (-1, 1)]
    road_poly = [cv.strip(road, s0, s1, -k, k)]
    for polys, colour, pave in ((sidewalks, rgb((0.6, 0.58, 0.55)), 255), (road_poly, rgb((0.3, 0.3, 0.31), 0.08), 0)):
        cv.fill(albedo, polys, colour)
        cv.fill(paving, polys, (pave,))
        cv.fill(grass, polys, (0,))
    kerbs = [cv.strip(road, s0, s1, side * k - 0.18, side * k + 0.02) for side in (-1, 1)]
    cv.fill(albedo, kerbs, rgb((0.68, 0.67, 0.64)))
    cv.fill(albedo, _markings(road, rng, cv, s0, s1), rgb((0.88, 0.88, 0.85), 0.03))

    blur = max(1, round(0.12 / cell))
    shadow = np.zeros(shape, np.uint8)
    cv.fill(shadow, _shadow_polys(static, light.sun, cv), (255,))
    shadow = _soften(shadow, blur)
    occlusion = np.zeros(shape, np.uint8)  # dark contact patches under parked cars
    under = [p for p, pat in zip(_footprints(static, cv, grow=0.15), static["pattern"]) if pat == ws.CAR_BODY]
    cv.fill(occlusion, under, (153,))
    wear = rng.standard_normal((max(2, shape[0] // 40), max(2, shape[1] // 40))).astype(np.float32)
    wear = cv2.GaussianBlur(wear, (0, 0), 1.5)
    wear = np.clip(BRIGHT * (1 + 0.35 * wear / (wear.std() + 1e-6)), 150, 255).astype(np.uint8)
    wear = cv2.resize(wear, shape[::-1], interpolation=cv2.INTER_LINEAR)
    bright = cv2.multiply(wear, 255 - _soften(occlusion, 3 * blur), scale=1 / 255)
    aux = np.stack([paving, grass, shadow, bright], -1)
    for im in (albedo, aux):  # plain verge at the border: clamped lookups beyond the map see no streaks
        edge = im[2, 2].copy()
        im[:2], im[-2:], im[:, :2], im[:, -2:] = edge, edge, edge, edge
    return GroundMap(float(x0), float(z0), cell, Texture("ground", pyramid(albedo), wrap=False),
                     Texture("ground_aux", pyramid(aux), wrap=False))


def _soften(mask: np.ndarray, radius: int) -> np.ndarray:
    """Two box-filter passes of half-width ``radius`` texels (a cheap near-Gaussian blur)."""
    k = (2 * radius + 1, 2 * radius + 1)
    return cv2.blur(cv2.blur(mask, k), k)


def _footprints(static: dict[str, np.ndarray], cv: _Canvas, grow: float) -> list[np.ndarray]:
    polys = []
    for c, h, yaw in zip(static["centre"], static["half"], static["yaw"]):
        local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * (h[[0, 2]] + grow)
        cs, sn = np.cos(yaw), np.sin(yaw)
        x = c[0] + cs * local[:, 0] + sn * local[:, 1]
        z = c[2] - sn * local[:, 0] + cs * local[:, 1]
        polys.append(cv.pts(x, z))
    return polys


def build_scene(entropy: list[int], frames: int, moving_objects: int) -> Scene:
    """The scene of one sequence, fully determined by ``entropy`` (e.g. ``[seed, index]``)."""
    road_rng, path_rng, layout_rng, ground_rng, light_rng, car_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(entropy).spawn(6))
    s_min, s_max = -50.0, 1.25 * frames + 140.0
    road = ws.make_road(road_rng, s_min - 10, s_max + 10)
    poses, _ = ws.camera_path(path_rng, road, frames)
    static = ws.layout(layout_rng, road, s_min, s_max).arrays()
    light = make_light(light_rng)
    ground = make_ground(ground_rng, road, static, light, s_min, s_max)
    cars = ws.moving_cars(car_rng, moving_objects)
    return Scene(road, poses, static, cars, ground, light)
