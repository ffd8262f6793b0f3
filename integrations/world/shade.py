"""Shading of ray hits: textures, facade windows, car details, sun and sky light, haze, sky.

All functions work on flat arrays of samples (N,) / (N, 3), linear RGB. The level of detail
of a texture lookup is log2 of the sample's footprint on the surface in texels, with the
footprint ``L / f / sqrt(cos theta)`` (L the ray length, f the focal length in samples,
theta the incidence angle): the geometric mean of the footprint across and along the ray's
direction on the surface, a compromise between blur and aliasing at grazing angles.
"""
from __future__ import annotations

import numpy as np

from . import scene as ws
from . import textures as tx
from .build import BRIGHT, Scene

GROUND, SKY = -1, -2
# Local normals of faces 0..5 (+x, -x, +y, -y, +z, -z).
FACE_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float32)
DETAIL = ((tx.GRAVEL, 2.2 / 1024), (tx.PAVING, 1.6 / 1024), (tx.GRASS, 1.8 / 1024))  # (texture, metres/texel)


def _hash(a: np.ndarray, b: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer cell (a, b)."""
    x = np.sin(a * 12.9898 + b * 78.233 + seed * 0.1234) * 43758.5453
    return x - np.floor(x)


def sky_colour(scene: Scene, d: np.ndarray) -> np.ndarray:
    """Sky radiance along world directions d (N, 3): gradient, clouds, a glow around the sun."""
    light = scene.light
    n = d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
    elev = np.arcsin(np.clip(-n[:, 1], -1, 1))
    a = np.clip(elev / 0.6, 0, 1)[:, None] ** 0.7
    col = light.horizon_rgb * (1 - a) + light.zenith_rgb * a
    h, w = light.clouds.shape
    cu = (np.arctan2(n[:, 0], n[:, 2]) / (2 * np.pi)) * w
    cv = np.clip(elev / (np.pi / 2), 0, 1) * h * 4
    cloud = tx.remap(light.clouds, cu.astype(np.float32), cv.astype(np.float32), wrap=True)[:, None]
    col = col * (1 - cloud) + np.array([0.93, 0.93, 0.94]) * (0.85 + 0.15 * a) * cloud
    glow = np.clip(n @ light.sun.astype(np.float32), 0, 1)[:, None] ** 32
    return (col + 0.4 * glow * light.sun_rgb).astype(np.float32)


def shade_ground(scene: Scene, boxes: dict[str, np.ndarray], n_static: int, p: np.ndarray,
                 footprint: np.ndarray) -> np.ndarray:
    """Radiance of ground points p (N, 3) with footprints (N,) in metres."""
    g, light = scene.ground, scene.light
    u, v = (p[:, 0] - g.x0) / g.cell, (p[:, 2] - g.z0) / g.cell
    lod = np.log2(footprint / g.cell)
    albedo = tx.sample_trilinear(g.albedo, u, v, lod) / 255.0
    aux = tx.sample_trilinear(g.aux, u, v, lod) / 255.0
    weights = [1.0 - aux[:, 0] - aux[:, 1], aux[:, 0], aux[:, 1]]
    detail = np.zeros(len(p), np.float32)
    textures = tx.load_textures()
    for (tid, texel), w in zip(DETAIL, weights):
        sel = np.nonzero(w > 0.004)[0]
        if sel.size:
            lod = np.log2(footprint[sel] / texel)
            s = tx.sample_trilinear(textures[tid], p[sel, 0] / texel, p[sel, 2] / texel, lod)
            detail[sel] += w[sel] * s[:, 0]
    occlusion = np.ones(len(p), np.float32)
    for i in range(n_static, len(boxes["yaw"])):  # soft dark patch under each moving car
        if boxes["pattern"][i] != ws.CAR_BODY:
            continue
        cs, sn = np.cos(boxes["yaw"][i]), np.sin(boxes["yaw"][i])
        rx, rz = p[:, 0] - boxes["centre"][i, 0], p[:, 2] - boxes["centre"][i, 2]
        lx, lz = np.abs(cs * rx - sn * rz), np.abs(sn * rx + cs * rz)
        hx, hz = boxes["half"][i, 0], boxes["half"][i, 2]
        inside = np.clip((hx + 0.35 - lx) * 2, 0, 1) * np.clip((hz + 0.35 - lz) * 2, 0, 1)
        occlusion *= 1.0 - 0.6 * inside
    sun = (light.sun_rgb * -light.sun[1]).astype(np.float32)  # the ground's normal is -y
    irradiance = light.ambient_rgb.astype(np.float32) + sun * (1.0 - aux[:, 2:3])
    bright = aux[:, 3] * np.float32(255.0 / BRIGHT)
    return albedo * (detail * occlusion * bright)[:, None] * irradiance


def _face_coords(f: np.ndarray, loc: tuple[np.ndarray, ...],
                 half: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Face coordinates (u right as seen from outside, v down from the top edge) and face width, metres.

    Args:
        f: (N,) face ids; loc: local hit coordinates (x, y, z), each (N,); half: (3, N) half extents.
    """
    lx, ly, lz = loc
    hx, hy, hz = half
    u = np.select([f == 0, f == 1, f == 4], [lz + hz, hz - lz, hx - lx], lx + hx)
    v = np.where((f == 2) | (f == 3), lz + hz, ly + hy)
    width = np.where(f <= 1, 2 * hz, 2 * hx)
    return u, v, width


def _inside(x: np.ndarray, lo, hi, fp: np.ndarray) -> np.ndarray:
    """Fraction of a sample of width ``fp`` centred at ``x`` that lies in [lo, hi] (analytic anti-aliasing)."""
    return np.clip((x - lo) / fp + 0.5, 0, 1) * np.clip((hi - x) / fp + 0.5, 0, 1)


def _mix(albedo: np.ndarray, weight: np.ndarray, colour) -> None:
    """albedo <- lerp(albedo, colour, weight), in place."""
    albedo += weight[:, None] * (np.asarray(colour, np.float32) - albedo)


def _facade(albedo: np.ndarray, u: np.ndarray, height: np.ndarray, width: np.ndarray, total: np.ndarray,
            vertical: np.ndarray, param: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Windows (with light frames) on a building's vertical faces; edits albedo, returns glass coverage.

    ``param`` is (4, N): floor height, window period, window width fraction, random seed; ``fp``
    the samples' footprints (m): window edges are anti-aliased analytically.
    """
    floor_h, period, frac, seed = param
    level = np.floor(height / floor_h)
    fv = height - level * floor_h
    col = np.floor((u - 0.9) / period)
    fu = np.abs((u - 0.9) - col * period - 0.5 * period)
    half_w = 0.5 * period * np.where(level == 0, np.minimum(frac * 1.5, 0.85), frac)
    sill, top = np.where(level == 0, 0.45, 0.95), 0.85 * floor_h
    allowed = (vertical & ((level + 1) * floor_h < total - 0.4)).astype(np.float32)
    glass = allowed * _inside(u, 0.9, width - 0.9, fp) * _inside(fu, -1.0, half_w, fp) * _inside(fv, sill, top, fp)
    frame = allowed * _inside(u, 0.8, width - 0.8, fp) * _inside(fu, -1.0, half_w + 0.08, fp) \
        * _inside(fv, sill - 0.08, top + 0.08, fp)
    albedo *= 1.0 + 0.35 * np.clip(frame - glass, 0, 1)[:, None]
    np.minimum(albedo, 0.95, out=albedo)
    shade = (0.06 + 0.16 * _hash(level, col, seed))[:, None] * np.array([0.85, 0.95, 1.1], np.float32)
    albedo += glass[:, None] * (shade - albedo)
    return glass


def _car(albedo: np.ndarray, pattern: np.ndarray, f: np.ndarray, u: np.ndarray, height: np.ndarray,
         width: np.ndarray, vertical: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Wheels, sills and lights on car bodies, glass on cabins (anti-aliased); returns glass coverage."""
    body = ((pattern == ws.CAR_BODY) & vertical).astype(np.float32)
    side = body * (f <= 1)
    edge = np.minimum(u, width - u)  # distance to the nearest vertical edge of the face
    r = np.sqrt((edge - 0.8) ** 2 + (height - 0.33) ** 2)
    _mix(albedo, body * np.clip((0.22 - height) / fp + 0.5, 0, 1), 0.05)
    _mix(albedo, side * np.clip((0.33 - r) / fp + 0.5, 0, 1), 0.04)
    _mix(albedo, side * np.clip((0.16 - r) / fp + 0.5, 0, 1), 0.4)
    lamp = body * _inside(height, 0.55, 0.75, fp) * _inside(edge, 0.12, 0.45, fp)
    _mix(albedo, lamp * (f == 4), (0.95, 0.92, 0.8))
    _mix(albedo, lamp * (f == 5), (0.7, 0.05, 0.04))
    cabin = ((pattern == ws.CAR_CABIN) & vertical).astype(np.float32)
    glass = cabin * np.clip((edge - 0.1) / fp + 0.5, 0, 1) * np.clip((height - 0.05) / fp + 0.5, 0, 1)
    _mix(albedo, glass, (0.05, 0.06, 0.08))
    return glass


def box_table(boxes: dict[str, np.ndarray]) -> np.ndarray:
    """Per-box float32 rows: centre(3) half(3) cos sin texel(2) offset(2) tint(3) param(4), (n, 19)."""
    yaw = boxes["yaw"][:, None]
    return np.concatenate([boxes["centre"], boxes["half"], np.cos(yaw), np.sin(yaw), boxes["texel"],
                           boxes["offset"], boxes["tint"], boxes["param"]], 1).astype(np.float32)


def shade_boxes(scene: Scene, boxes: dict[str, np.ndarray], idx: np.ndarray, f: np.ndarray, p: np.ndarray,
                d: np.ndarray, dist: np.ndarray, focal: float) -> np.ndarray:
    """Radiance of cuboid hits: box ids idx (N,), faces f (N,), points p and unit directions d (N, 3)."""
    light = scene.light
    row = np.take(np.ascontiguousarray(box_table(boxes).T), idx, axis=1)  # (19, N), rows contiguous
    cs, sn = row[6], row[7]
    rx, ry, rz = p[:, 0] - row[0], p[:, 1] - row[1], p[:, 2] - row[2]
    loc = (cs * rx - sn * rz, ry, sn * rx + cs * rz)
    half = row[3:6]
    u, v, width = _face_coords(f, loc, half)
    nl = FACE_NORMALS[f]
    nx, ny, nz = cs * nl[:, 0] + sn * nl[:, 2], nl[:, 1], -sn * nl[:, 0] + cs * nl[:, 2]
    cos_in = np.abs(nx * d[:, 0] + ny * d[:, 1] + nz * d[:, 2])
    texel = row[8:10]
    footprint = dist / focal / np.sqrt(np.maximum(cos_in, 0.03))
    albedo = tx.sample_many(tx.load_textures(), boxes["texture"][idx], (u + row[10]) / texel[0],
                            (v + row[11]) / texel[1], np.log2(footprint / np.minimum(texel[0], texel[1])))
    albedo *= row[12:15].T
    pattern = boxes["pattern"][idx]
    vertical = (f <= 1) | (f >= 4)
    height = 2 * half[1] - v
    glass = np.zeros(len(idx), np.float32)
    sel = np.nonzero(pattern == ws.FACADE)[0]
    if sel.size:
        a = albedo[sel]
        glass[sel] = _facade(a, u[sel], height[sel], width[sel], 2 * half[1, sel], vertical[sel], row[15:19, sel],
                             footprint[sel])
        albedo[sel] = a
    sel = np.nonzero((pattern == ws.CAR_BODY) | (pattern == ws.CAR_CABIN))[0]
    if sel.size:
        a = albedo[sel]
        glass[sel] = _car(a, pattern[sel], f[sel], u[sel], height[sel], width[sel], vertical[sel], footprint[sel])
        albedo[sel] = a
    sun = light.sun.astype(np.float32)
    lambert = np.clip(nx * sun[0] + ny * sun[1] + nz * sun[2], 0, 1) * (1.0 - 0.7 * glass)  # glass mirrors the sky
    irradiance = light.ambient_rgb.astype(np.float32) + light.sun_rgb.astype(np.float32) * lambert[:, None]
    return albedo * irradiance + glass[:, None] * (0.08 * light.horizon_rgb).astype(np.float32)


def shade(scene: Scene, boxes: dict[str, np.ndarray], n_static: int, o: np.ndarray, d: np.ndarray,
          t: np.ndarray, hit: np.ndarray, face: np.ndarray, focal: float) -> np.ndarray:
    """Linear radiance of ray samples.

    Args:
        scene: the scene; ``boxes`` its cuboids at this frame, the first ``n_static`` static.
        o: (3,) camera centre; d: (N, 3) float32 world ray directions (camera z = 1).
        t, hit, face: (N,) ray parameter, hit id and face of each sample (see ``world_render.cast``).
        focal: focal length in samples: the sample spacing sets the texture level of detail
            and the anti-aliasing width of the procedural patterns.

    Returns:
        (N, 3) float32 linear RGB.
    """
    out = np.empty((t.size, 3), np.float32)
    sky = np.nonzero(hit == SKY)[0]
    out[sky] = sky_colour(scene, d[sky])
    horizon = scene.light.horizon_rgb.astype(np.float32)
    for ground in (True, False):
        sel = np.nonzero(hit == GROUND)[0] if ground else np.nonzero(hit >= 0)[0]
        ds, ts = d[sel], t[sel]
        norm = np.sqrt(np.einsum("ij,ij->i", ds, ds))
        dist = ts * norm
        p = o.astype(np.float32) + ts[:, None] * ds
        if ground:
            footprint = dist / focal / np.sqrt(np.maximum(np.abs(ds[:, 1]) / norm, 0.03))
            col = shade_ground(scene, boxes, n_static, p, footprint)
        else:
            col = shade_boxes(scene, boxes, hit[sel], face[sel].astype(np.int64), p, ds / norm[:, None], dist, focal)
        haze = np.exp(-dist / np.float32(scene.light.haze))[:, None]
        out[sel] = col * haze + horizon * (1 - haze)
    return out
