"""Vectorised ray casting of the synthetic world, and the frame renderer.

Every pixel's ray is ``d = R K^-1 (u, v, 1)`` with OpenCV pixel coordinates (pixel centres at
integers), so the ray parameter ``t`` of a hit *is* its camera-space depth z. Depth is cast at
the exact pixel centres, so the written depth is exact (not an average across an edge); colour
is anti-aliased with 2x2 coverage samples (at u +- 1/4, v +- 1/4), see ``FrameRenderer``.
Intersections are tested only inside each cuboid's projected bounding rectangle (after clipping
the cuboid to the near plane), so the cost is about the sum of the objects' image areas.
Shading lives in ``shade``.

Shading is view-independent (Lambertian sun + sky ambient, static ground shadows) but for the
distance haze, so a static point has the same colour in every frame up to texture filtering and the
haze's change with its distance (about 0.002 a frame): what makes the ground-truth photometric
reprojection check meaningful.
"""
from __future__ import annotations

import numpy as np

from . import scene as ws
from .build import Scene

GROUND, SKY = -1, -2
NEAR = 0.05  # metres
MAX_GROUND_DEPTH = 300.0  # ground hits further than this are left to the sky (depth 0)
KITTI_K = np.array([[721.5377, 0.0, 609.5593], [0.0, 721.5377, 172.854], [0.0, 0.0, 1.0]])
KITTI_SIZE = (375, 1242)
_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
_SIGNS = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)


def kitti_intrinsics(height: int, width: int) -> np.ndarray:
    """KITTI's left colour camera (P_rect_02 of 2011_09_26) scaled to (height, width).

    Scaled as SC-Depth's KITTI preparation does: row 0 by width / 1242, row 1 by height / 375.
    """
    K = KITTI_K.copy()
    K[0] *= width / KITTI_SIZE[1]
    K[1] *= height / KITTI_SIZE[0]
    return K


def ray_grid(K: np.ndarray, height: int, width: int, ss: int) -> np.ndarray:
    """Camera-space ray directions (z = 1) of a pixel grid with ``ss`` x ``ss`` samples per pixel.

    Sample (i, j) of the grid sits at u = (j + 0.5) / ss - 0.5, v = (i + 0.5) / ss - 0.5.

    Returns:
        (height * ss, width * ss, 3) float32.
    """
    u = (np.arange(width * ss) + 0.5) / ss - 0.5
    v = (np.arange(height * ss) + 0.5) / ss - 0.5
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    grid = np.empty((v.size, u.size, 3), np.float32)
    grid[..., 0] = x[None, :]
    grid[..., 1] = y[:, None]
    grid[..., 2] = 1.0
    return grid


def frame_boxes(scene: Scene, frame: int) -> tuple[dict[str, np.ndarray], int]:
    """Static plus moving cuboids at ``frame``; returns them and the number of static ones."""
    moving = ws.moving_boxes(scene.road, scene.cars, frame).arrays()
    boxes = {k: np.concatenate([scene.static[k], moving[k]]) for k in scene.static}
    return boxes, len(scene.static["yaw"])


def _pixel_rects(boxes: dict[str, np.ndarray], R: np.ndarray, o: np.ndarray, K: np.ndarray,
                 shape: tuple[int, int], ss: int) -> np.ndarray:
    """Per box, the (r0, r1, c0, c1) rectangle of grid samples its image can cover (r0 == r1: none)."""
    n = len(boxes["yaw"])
    rot = np.stack([ws.rot_y(a) for a in boxes["yaw"]]) if n else np.zeros((0, 3, 3))
    corners = boxes["centre"][:, None] + np.einsum("nij,nkj->nki", rot, _SIGNS[None] * boxes["half"][:, None])
    cam = (corners - o) @ R  # (n, 8, 3) camera coordinates
    a, b = np.array(_EDGES).T
    za, zb = cam[:, a, 2], cam[:, b, 2]
    cross = (za - NEAR) * (zb - NEAR) < 0
    w = np.where(cross, (NEAR - za) / np.where(cross, zb - za, 1.0), 0.0)
    clip = cam[:, a] + w[..., None] * (cam[:, b] - cam[:, a])
    pts = np.concatenate([cam, clip], axis=1)
    ok = np.concatenate([cam[..., 2] >= NEAR, cross], axis=1)
    z = np.where(ok, pts[..., 2], 1.0)
    u = ss * (K[0, 0] * pts[..., 0] / z + K[0, 2]) + 0.5 * (ss - 1)
    v = ss * (K[1, 1] * pts[..., 1] / z + K[1, 2]) + 0.5 * (ss - 1)
    big = 1e9
    c0 = np.floor(np.where(ok, u, big).min(1)) - 1
    c1 = np.ceil(np.where(ok, u, -big).max(1)) + 2
    r0 = np.floor(np.where(ok, v, big).min(1)) - 1
    r1 = np.ceil(np.where(ok, v, -big).max(1)) + 2
    h, wd = shape
    rect = np.stack([np.clip(r0, 0, h), np.clip(r1, 0, h), np.clip(c0, 0, wd), np.clip(c1, 0, wd)], 1)
    rect = rect.astype(np.int64)
    empty = (rect[:, 0] >= rect[:, 1]) | (rect[:, 2] >= rect[:, 3]) | ~ok.any(1)
    rect[empty, 1] = rect[empty, 0]
    return rect


def cast(boxes: dict[str, np.ndarray], R: np.ndarray, o: np.ndarray, K: np.ndarray, rays: np.ndarray,
         ss: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nearest hit of every ray against the ground plane y = 0 and the cuboids.

    Args:
        boxes: struct-of-arrays cuboids.
        R, o: camera-to-world rotation (3, 3) and camera centre (3,).
        K: (3, 3) intrinsics; ``rays`` the matching ``ray_grid(K, H, W, ss)``.

    Returns:
        t: (h, w) float32 ray parameter = camera depth z of the hit (inf for sky).
        hit: (h, w) int32 box index, ``GROUND`` or ``SKY``.
        face: (h, w) int8 face 0..5 (+x, -x, +y, -y, +z, -z local) of box hits.
        dirs: (h, w, 3) float32 world ray directions.
    """
    dirs = rays @ R.T.astype(np.float32)
    dx, dy, dz = (np.ascontiguousarray(dirs[..., i]) for i in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dy > 1e-7, (0.0 - o[1]) / dy, np.inf).astype(np.float32)
    t[t > MAX_GROUND_DEPTH] = np.inf
    hit = np.where(np.isfinite(t), GROUND, SKY).astype(np.int32)
    face = np.zeros(t.shape, np.int8)
    rects = _pixel_rects(boxes, R, o, K, t.shape, ss)
    for i in np.nonzero(rects[:, 0] < rects[:, 1])[0]:
        r0, r1, c0, c1 = rects[i]
        sl = (slice(r0, r1), slice(c0, c1))
        _slab(boxes, int(i), o, dx[sl], dy[sl], dz[sl], t[sl], hit[sl], face[sl])
    return t, hit, face, dirs


def _slab(boxes: dict[str, np.ndarray], i: int, o: np.ndarray, dx: np.ndarray, dy: np.ndarray,
          dz: np.ndarray, t: np.ndarray, hit: np.ndarray, face: np.ndarray) -> None:
    """Slab test of box ``i`` on a window of rays; updates (t, hit, face) in place where nearer."""
    cs, sn = np.cos(boxes["yaw"][i]), np.sin(boxes["yaw"][i])
    rel = o - boxes["centre"][i]
    org = np.array([cs * rel[0] - sn * rel[2], rel[1], sn * rel[0] + cs * rel[2]])
    loc = (np.float32(cs) * dx - np.float32(sn) * dz, dy, np.float32(sn) * dx + np.float32(cs) * dz)
    tmin, tmax = [], []
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for d, p, h in zip(loc, org, boxes["half"][i]):
            inv = np.float32(1.0) / d
            t1, t2 = (np.float32(-h - p)) * inv, (np.float32(h - p)) * inv
            tmin.append(np.minimum(t1, t2))
            tmax.append(np.maximum(t1, t2))
        near = np.maximum(np.maximum(tmin[0], tmin[1]), tmin[2])
        far = np.minimum(np.minimum(tmax[0], tmax[1]), tmax[2])
        ok = (near <= far) & (near > 1e-4) & (near < t)
    if not ok.any():
        return
    axis = np.argmax(np.stack([m[ok] for m in tmin]), axis=0)
    positive = np.choose(axis, [d[ok] for d in loc]) > 0  # entering against +axis: the -axis face
    t[ok] = near[ok]
    hit[ok] = i
    face[ok] = (2 * axis + positive).astype(np.int8)


class FrameRenderer:
    """Renders frames of one scene at a fixed size (ray grids built once).

    Anti-aliasing works like a GPU's multisampling. Each pixel casts ``ss`` x ``ss`` coverage
    samples plus its centre ray. A pixel whose samples all meet the same face as its centre (the
    interior of a surface, most pixels) is shaded once, at the centre, with texture filtering and
    analytic pattern anti-aliasing sized to the whole pixel. Pixels on a geometric edge shade
    every sample and average them (a box filter). Depth is always the centre ray's.

    Args:
        scene: the sequence's scene.
        K: (3, 3) intrinsics of the output images.
        size: (height, width) of the output images.
        ss: coverage samples per pixel and axis.
    """

    def __init__(self, scene: Scene, K: np.ndarray, size: tuple[int, int], ss: int = 2) -> None:
        self.scene, self.K, self.size, self.ss = scene, K, size, ss
        self.rays_colour = ray_grid(K, size[0], size[1], ss)
        self.rays_depth = ray_grid(K, size[0], size[1], 1)
        h, w = size
        # Flat indices of the ss x ss samples of every pixel, (h * w, ss * ss).
        i, j = np.mgrid[0:h, 0:w]
        a, b = np.mgrid[0:ss, 0:ss]
        rows = (i.reshape(-1, 1) * ss + a.reshape(1, -1))
        cols = (j.reshape(-1, 1) * ss + b.reshape(1, -1))
        self.sample_index = rows * (w * ss) + cols

    def render(self, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Image, depth and moving-object mask of ``frame``.

        Returns:
            image: (H, W, 3) uint8 RGB.
            depth: (H, W) float32 camera z in metres, 0 where the ray meets nothing (sky).
            moving: (H, W) bool, True where the pixel centre sees a moving car.
        """
        from .shade import shade

        pose = self.scene.poses[frame]
        R, o = pose[:3, :3], pose[:3, 3]
        boxes, n_static = frame_boxes(self.scene, frame)
        tc, hc, fc, dc = cast(boxes, R, o, self.K, self.rays_depth, 1)
        ts, hs, fs, ds = cast(boxes, R, o, self.K, self.rays_colour, self.ss)
        h, w = self.size
        centre_key = (hc.astype(np.int64) * 8 + fc).ravel()
        sample_key = (hs.astype(np.int64) * 8 + fs).ravel()[self.sample_index]  # (h * w, ss * ss)
        interior = np.all(sample_key == centre_key[:, None], axis=1)
        focal = 0.5 * (self.K[0, 0] + self.K[1, 1])
        radiance = np.empty((h * w, 3), np.float32)
        c = np.nonzero(interior)[0]
        radiance[c] = shade(self.scene, boxes, n_static, o, dc.reshape(-1, 3)[c], tc.ravel()[c], hc.ravel()[c],
                            fc.ravel()[c], focal)
        e = self.sample_index[~interior].ravel()
        if e.size:
            sub = shade(self.scene, boxes, n_static, o, ds.reshape(-1, 3)[e], ts.ravel()[e], hs.ravel()[e],
                        fs.ravel()[e], focal * self.ss)
            radiance[~interior] = sub.reshape(-1, self.ss * self.ss, 3).mean(axis=1)
        light = self.scene.light
        linear = np.clip(radiance.reshape(h, w, 3) * light.exposure.astype(np.float32), 0.0, 1.0)
        image = np.round(255.0 * linear ** np.float32(light.gamma)).astype(np.uint8)
        depth = np.where(hc == SKY, 0.0, tc).astype(np.float32)
        return image, depth, hc >= n_static
