"""One parametrised invertibility suite over every geometric op and random compositions.

Everything the library claims about geometry is checked here against an independent float64
computation made from ``record.matrix`` alone (the documented continuous-pixel convention:
pixel (i, j) spans [j, j+1) x [i, i+1), centre (j + .5, i + .5)), on the real Middlebury
motorcycle scene (``skimage.data.stereo_motorcycle``: image and real disparity -> depth).
"""
from __future__ import annotations

import functools
import json

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

import augundo
from augundo import (
    HorizontalFlip,
    Resize,
    ResizeDown,
    ResizeUp,
    Rotate,
    Translate,
    VerticalFlip,
)

H, W, B = 96, 320, 4
COLOUR_AND_OCCLUSION = ["BRI", "CON", "SAT", "HUE", "RMI", "RMP"]


# --------------------------------------------------------------------------- data


@functools.lru_cache(maxsize=None)
def _motorcycle() -> dict[str, np.ndarray]:
    """Four 96x320 crops of the motorcycle scene: image, real depth (0 = invalid), smooth depth."""
    import skimage.data

    left, _, disp = skimage.data.stereo_motorcycle()
    size = (W, 216)  # keeps the scene's aspect ratio roughly; 4 vertical crops of 96 rows
    image = cv2.resize(left, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    disp = np.where(np.isfinite(disp), disp, 0.0).astype(np.float32)
    # nearest keeps real depth discontinuities and never mixes an invalid pixel into a valid one
    disp = cv2.resize(disp, size, interpolation=cv2.INTER_NEAREST)
    depth = np.where(disp > 0, 400.0 / np.maximum(disp, 1e-6), 0.0).astype(np.float32)
    offsets = (0, 40, 80, 120)
    image = np.stack([image[o:o + H] for o in offsets])  # (B,H,W,3)
    depth = np.stack([depth[o:o + H] for o in offsets])  # (B,H,W)
    gray = image.mean(-1)
    smooth = np.stack([1.0 + 4.0 * cv2.GaussianBlur(g, (0, 0), 4.0) for g in gray]).astype(np.float32)
    return {"image": image, "depth": depth, "smooth": smooth}


def motorcycle_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    m = _motorcycle()
    g = torch.Generator().manual_seed(seed)
    image = torch.from_numpy(m["image"]).permute(0, 3, 1, 2).contiguous()
    depth = torch.from_numpy(m["depth"])[:, None].contiguous()
    assert (depth > 0).float().mean() > 0.8  # the real depth is mostly valid
    keep = (torch.rand(depth.shape, generator=g) < 0.05) & (depth > 0)
    sparse = torch.where(keep, depth, torch.zeros(()))
    k = torch.tensor([[250.0, 0.0, W / 2 - 0.5], [0.0, 260.0, H / 2 - 0.5], [0.0, 0.0, 1.0]])
    k = k.repeat(B, 1, 1)
    k[:, 0, 2] += torch.linspace(-7.0, 9.0, B)
    k[:, 1, 2] += torch.linspace(3.0, -4.0, B)
    return {"image": image, "depth": depth, "sparse_depth": sparse, "intrinsics": k}


def smooth_depth() -> torch.Tensor:
    return torch.from_numpy(_motorcycle()["smooth"])[:, None].contiguous()


# --------------------------------------------------------------------------- cases


GEOMETRIC_CASES = {
    "hflip": lambda: [HorizontalFlip(p=1.0)],
    "vflip": lambda: [VerticalFlip(p=1.0)],
    "hvflip": lambda: [HorizontalFlip(p=1.0), VerticalFlip(p=1.0)],
    "rotate180": lambda: [Rotate((180.0, 180.0), p=1.0)],
    "translate": lambda: [Translate(0.2, p=1.0)],
    "rotate": lambda: [Rotate((-25.0, 25.0), p=1.0)],
    "resize_down": lambda: [ResizeDown((0.6, 0.9), p=1.0)],
    "resize_up": lambda: [ResizeUp((1.1, 1.4), p=1.0)],
    "resize_both": lambda: [Resize((0.7, 1.3), p=0.5)],
    "all_geometric": lambda: [HorizontalFlip(p=1.0), Translate(0.1, p=1.0), Rotate((-20.0, 20.0), p=1.0),
                              ResizeDown((0.7, 0.9), p=1.0), ResizeUp((1.1, 1.2), p=1.0)],
    "mixed_flip_rotate": lambda: [HorizontalFlip(p=0.5), VerticalFlip(p=0.5), Rotate((-20.0, 20.0), p=0.5)],
}
EXACT_CASES = {"hflip", "vflip", "hvflip", "rotate180"}
PRESET_CASES = [("kitti-mono", 0), ("kitti-mono", 1), ("void-mono", 0), ("void-mono", 3),
                ("kitti-completion", 0), ("kitti-completion", 2), ("void-completion", 0),
                ("void-completion", 5), ("standard", 0)]


def _case_ids() -> list[str]:
    return list(GEOMETRIC_CASES) + [f"{n}-s{s}" for n, s in PRESET_CASES]


def build(case: str, geometric_only: bool = False) -> tuple[augundo.Pipeline, int]:
    """(pipeline, seed) of a case; geometric_only drops the colour/occlusion ops of presets."""
    if case in GEOMETRIC_CASES:
        return augundo.Pipeline(GEOMETRIC_CASES[case]()), 7
    name, seed = case.rsplit("-s", 1)
    have = set(augundo.preset(name).codes)
    disable = [c for c in COLOUR_AND_OCCLUSION if c in have] if geometric_only else ()
    return augundo.preset(name, disable=disable), int(seed)


ALL_CASES = _case_ids()


@functools.lru_cache(maxsize=None)
def _run(case: str, geometric_only: bool = False):
    pipe, seed = build(case, geometric_only)
    batch = motorcycle_batch()
    out, record = pipe(batch, generator=seed)
    return pipe, batch, out, record


def run(case: str, geometric_only: bool = False):
    pipe, batch, out, record = _run(case, geometric_only)
    # hand out copies so one test can never corrupt another's view of the cached run
    return pipe, {k: v.clone() for k, v in batch.items()}, {k: v.clone() for k, v in out.items()}, record


# --------------------------------------------------------------------------- float64 geometry


def centres(h: int, w: int, scale: int = 1) -> torch.Tensor:
    """(h*w, 3) float64 homogeneous full-resolution continuous coordinates of pixel centres of an
    (h, w) grid whose pixels are ``scale`` full-resolution pixels wide."""
    i, j = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    return torch.stack([(j.flatten() + 0.5) * scale, (i.flatten() + 0.5) * scale, torch.ones(h * w, dtype=torch.float64)], 1)


def apply(a: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """(3,3) @ (N,3) points -> (N,2)."""
    return (pts @ a.T)[:, :2]


def is_exact(a: torch.Tensor) -> bool:
    """Whether a (3,3) continuous map is an identity or a flip x -> W - x / y -> H - y."""
    sx, sy = float(a[0, 0]), float(a[1, 1])
    if abs(float(a[0, 1])) > 1e-9 or abs(float(a[1, 0])) > 1e-9 or abs(abs(sx) - 1) > 1e-9 or abs(abs(sy) - 1) > 1e-9:
        return False
    return abs(float(a[0, 2]) - (W if sx < 0 else 0)) < 1e-6 and abs(float(a[1, 2]) - (H if sy < 0 else 0)) < 1e-6


def flip_of(a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """Apply the exact (identity/flip) map ``a`` to a (...,h,w) tensor by indexing."""
    dims = [d for d, s in ((-1, float(a[0, 0])), (-2, float(a[1, 1]))) if s < 0]
    return x.flip(dims) if dims else x


def border_distance(p: torch.Tensor, h: float, w: float) -> torch.Tensor:
    """Signed distance (N,) of continuous points (N,2) to the boundary of [0,w] x [0,h] (>0 inside)."""
    return torch.minimum(torch.minimum(p[:, 0], w - p[:, 0]), torch.minimum(p[:, 1], h - p[:, 1]))


def reference_warp(x: torch.Tensor, a: torch.Tensor, padding: str = "border") -> torch.Tensor:
    """Independent float64 bilinear forward warp of one (C,H,W) map by the continuous map ``a``:
    augmented pixel p reads the original at A^-1 p (grid_sample only as a bilinear sampler)."""
    src = apply(torch.linalg.inv(a), centres(H, W))
    grid = torch.stack([2 * src[:, 0] / W - 1, 2 * src[:, 1] / H - 1], -1).view(1, H, W, 2)
    return F.grid_sample(x[None].double(), grid, mode="bilinear", padding_mode=padding, align_corners=False)[0]


def dilate(mask: torch.Tensor, r: int) -> torch.Tensor:
    return F.max_pool2d(mask.float()[None, None], 2 * r + 1, 1, r)[0, 0] > 0


# --------------------------------------------------------------------------- the suite


@pytest.mark.parametrize("case", ALL_CASES)
def test_undo_restores_depth_on_valid(case: str) -> None:
    """undo(augment(depth)) == depth on valid: exact for flips, tight for the bilinear rest."""
    _, _, _, record = run(case)
    depth = smooth_depth()
    a_all = record.matrix
    pred = torch.stack([flip_of(a_all[b], depth[b]) if is_exact(a_all[b]) else reference_warp(depth[b], a_all[b]).float()
                        for b in range(B)])
    undone, valid = record.undo(pred)
    assert undone.shape == depth.shape and valid.shape == (B, 1, H, W) and valid.dtype == torch.bool
    pts = centres(H, W)
    for b in range(B):
        a = a_all[b]
        if is_exact(a):
            assert bool(valid[b].all())
            assert torch.equal(undone[b], depth[b]), "flip/identity undo must be exact"
            continue
        # away from both frames' borders (border padding there is not a round trip)
        fwd = apply(a, pts)
        interior = (border_distance(fwd, H, W) > 2.0) & (border_distance(pts[:, :2], H, W) > 2.0)
        interior = interior.view(H, W) & valid[b, 0]
        assert interior.float().mean() > 0.3
        # relative error; a half-pixel misregistration would give a mean of ~7e-3 on this depth
        err = ((undone[b, 0] - depth[b, 0]).abs() / depth[b, 0])[interior]
        assert float(err.max()) < 0.02, f"sample {b}: max round-trip error {float(err.max()):.4g}"
        assert float(err.mean()) < 2.5e-3
    if case in EXACT_CASES:
        assert all(is_exact(a) for a in a_all)


@pytest.mark.parametrize("case", ALL_CASES)
def test_undo_real_depth_away_from_edges(case: str) -> None:
    """Same round trip on the REAL motorcycle depth, compared away from depth discontinuities."""
    _, batch, _, record = run(case)
    depth = batch["depth"]
    a_all = record.matrix
    pred = torch.stack([flip_of(a_all[b], depth[b]) if is_exact(a_all[b]) else reference_warp(depth[b], a_all[b]).float()
                        for b in range(B)])
    undone, valid = record.undo(pred)
    pts = centres(H, W)
    for b in range(B):
        a = a_all[b]
        if is_exact(a):
            assert torch.equal(undone[b], depth[b])
            continue
        d = depth[b, 0]
        # depth edges: a jump > 2% to a 4-neighbour, or an invalid pixel; dilated by 3 px
        jump = torch.zeros_like(d, dtype=torch.bool)
        rel = lambda u, v: (u - v).abs() > 0.02 * torch.minimum(u, v)  # noqa: E731
        jump[:, 1:] |= rel(d[:, 1:], d[:, :-1])
        jump[1:, :] |= rel(d[1:], d[:-1])
        edges = dilate(jump | (d == 0), 3)
        fwd = apply(a, pts)
        ok = (border_distance(fwd, H, W) > 2.0) & (border_distance(pts[:, :2], H, W) > 2.0)
        ok = ok.view(H, W) & valid[b, 0] & ~edges
        assert ok.float().mean() > 0.1
        rel_err = ((undone[b, 0] - d).abs() / d)[ok]
        assert float(rel_err.max()) < 0.03
        assert float(rel_err.median()) < 2e-3


@pytest.mark.parametrize("case", ALL_CASES)
def test_nearest_undo_of_nearest_warped_depth_is_exact(case: str) -> None:
    """out['depth'] is a nearest warp with zero fill; a nearest undo of it returns real values:
    undone[x] = D[floor(A^-1 (floor(A x_c) + 1/2))], computed here in float64."""
    _, batch, out, record = run(case)
    undone, valid = record.undo(out["depth"], mode="nearest")
    d = batch["depth"]
    pts = centres(H, W)
    values = torch.unique(d)
    for b in range(B):
        a = record.matrix[b]
        if is_exact(a):
            assert torch.equal(out["depth"][b], flip_of(a, d[b]))
            assert torch.equal(undone[b], d[b])
            continue
        # the nearest warp never invents a value: every output depth is an input depth (or 0)
        assert bool(torch.isin(out["depth"][b], values).all())
        fwd = apply(a, pts)
        p = torch.floor(fwd)
        back = apply(torch.linalg.inv(a), torch.cat([p + 0.5, torch.ones(H * W, 1, dtype=torch.float64)], 1))
        q = torch.floor(back)
        frac = lambda t: (t - torch.round(t)).abs().min(dim=1).values  # noqa: E731
        clear = (frac(fwd) > 1e-3) & (frac(back) > 1e-3)  # not on a rounding boundary
        in_aug = (p[:, 0] >= 0) & (p[:, 0] < W) & (p[:, 1] >= 0) & (p[:, 1] < H)
        in_orig = (q[:, 0] >= 0) & (q[:, 0] < W) & (q[:, 1] >= 0) & (q[:, 1] < H)
        qi, qj = q[:, 1].clamp(0, H - 1).long(), q[:, 0].clamp(0, W - 1).long()
        expected = torch.where(in_orig, d[b, 0][qi, qj].double(), 0.0).to(d.dtype)
        got = undone[b, 0].flatten()
        check = clear & in_aug & valid[b, 0].flatten()
        assert check.float().mean() > 0.3
        assert torch.equal(got[check], expected[check])
        # and where the round trip lands on the pixel itself the value is exactly the original
        home = check & in_orig & (qi == torch.arange(H * W) // W) & (qj == torch.arange(H * W) % W)
        assert home.sum() > 0.1 * check.sum()
        assert torch.equal(got[home], d[b, 0].flatten()[home])


@pytest.mark.parametrize("scale", [1, 2, 4, 8])
@pytest.mark.parametrize("case", ALL_CASES)
def test_valid_agrees_with_matrix(case: str, scale: int) -> None:
    """valid == (A x_c inside the augmented view) at every (multi-scale) pixel centre."""
    _, _, _, record = run(case)
    h, w = H // scale, W // scale
    _, valid = record.undo(torch.zeros(B, 1, h, w))
    assert valid.shape == (B, 1, h, w) and valid.dtype == torch.bool
    pts = centres(h, w, scale)
    for b in range(B):
        fwd = apply(record.matrix[b], pts)
        dist = border_distance(fwd, H, W)
        expected = (dist >= 0).view(h, w)
        disagree = expected != valid[b, 0]
        assert not bool((disagree & (dist.abs().view(h, w) > 1e-4)).any()), (
            f"sample {b}: {int(disagree.sum())} pixels disagree with the matrix")
    if case in ("rotate", "translate", "resize_up"):
        assert not bool(valid.all())  # these views really do lose part of the original
    if case == "resize_down":
        assert bool(valid.all())  # a zoom-out keeps all of the original in view


@pytest.mark.parametrize("scale", [1, 2, 4, 8])
@pytest.mark.parametrize("case", ALL_CASES)
def test_undo_of_coordinate_map_gives_matrix(case: str, scale: int) -> None:
    """Undo a prediction that holds its own continuous (x, y): each valid original pixel must read
    A x_c (bilinear is exact on an affine field), and inverse(A) brings it back to x_c."""
    _, _, _, record = run(case)
    h, w = H // scale, W // scale
    aug = centres(h, w, scale)[:, :2].T.reshape(2, h, w).float()
    undone, valid = record.undo(aug.expand(B, 2, h, w).contiguous())
    pts = centres(h, w, scale)
    for b in range(B):
        a = record.matrix[b]
        ainv = torch.linalg.inv(a)
        assert torch.allclose(apply(ainv, torch.cat([apply(a, pts), pts[:, 2:]], 1)), pts[:, :2], atol=1e-9)
        fwd = apply(a, pts)
        # away from the border, where border padding clamps the field
        ok = (border_distance(fwd, H, W) > 0.5 * scale).view(h, w) & valid[b, 0]
        assert ok.any()
        got = undone[b].permute(1, 2, 0).reshape(-1, 2).double()
        assert torch.allclose(got[ok.flatten()], fwd[ok.flatten()], atol=2e-3), "undo does not read A x"
        back = apply(ainv, torch.cat([got, torch.ones(h * w, 1, dtype=torch.float64)], 1))
        assert torch.allclose(back[ok.flatten()], pts[ok.flatten(), :2], atol=3e-3)


def _documented_matrix(op, size: tuple[int, int]) -> torch.Tensor:
    """(B,3,3) float64 map of one recorded op, written from the documented semantics only."""
    h, w = size
    p = op.params
    n = p["applied"].shape[0]
    m = torch.eye(3, dtype=torch.float64).repeat(n, 1, 1)
    centre = torch.tensor([[1.0, 0.0, w / 2], [0.0, 1.0, h / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    uncentre = torch.linalg.inv(centre)
    for b in range(n):
        if not bool(p["applied"][b]):
            continue
        if op.name == "HorizontalFlip":  # x -> W - x
            m[b] = torch.tensor([[-1.0, 0, w], [0, 1, 0], [0, 0, 1]], dtype=torch.float64)
        elif op.name == "VerticalFlip":  # y -> H - y
            m[b] = torch.tensor([[1.0, 0, 0], [0, -1, h], [0, 0, 1]], dtype=torch.float64)
        elif op.name == "Translate":  # fractions of W and H
            m[b, 0, 2], m[b, 1, 2] = float(p["tx"][b]) * w, float(p["ty"][b]) * h
        elif op.name == "Rotate":  # about the centre, counter-clockwise as displayed (y points down)
            a = np.deg2rad(float(p["angle"][b]))
            lin = torch.tensor([[np.cos(a), np.sin(a), 0], [-np.sin(a), np.cos(a), 0], [0, 0, 1]], dtype=torch.float64)
            m[b] = centre @ lin @ uncentre
        elif op.name in ("Resize", "ResizeDown", "ResizeUp"):  # zoom about the centre
            s = float(p["scale"][b])
            m[b] = centre @ torch.diag(torch.tensor([s, s, 1.0], dtype=torch.float64)) @ uncentre
        else:
            raise AssertionError(op.name)
    return m


@pytest.mark.parametrize("case", ALL_CASES)
def test_matrix_is_the_ordered_product_of_the_documented_ops(case: str) -> None:
    """record.matrix == A_n ... A_1 with each A_k written here from the documented semantics."""
    _, _, _, record = run(case)
    expected = torch.eye(3, dtype=torch.float64).repeat(B, 1, 1)
    geometric = {"HorizontalFlip", "VerticalFlip", "Translate", "Rotate", "Resize", "ResizeDown", "ResizeUp"}
    for op in record.ops:
        if op.name in geometric:
            expected = _documented_matrix(op, (H, W)) @ expected
    assert record.matrix.dtype == torch.float64 and record.matrix.shape == (B, 3, 3)
    assert torch.allclose(record.matrix, expected, atol=1e-9)


def test_composition_order_matters() -> None:
    """Flip then translate is not translate then flip: the pipeline must follow the list order."""
    batch = {"image": torch.rand(2, 3, 32, 64)}
    _, r1 = augundo.Pipeline([HorizontalFlip(p=1.0), Translate(0.3, p=1.0)])(batch, generator=0)
    _, r2 = augundo.Pipeline([Translate(0.3, p=1.0), HorizontalFlip(p=1.0)])(batch, generator=0)
    t1, t2 = r1.ops[1].params["tx"], r2.ops[0].params["tx"]
    assert bool((t1.abs() > 1e-3).all()) and bool((t2.abs() > 1e-3).all())
    # flip first: x -> (W - x) + t W; translate first: x -> W - (x + t W)
    assert torch.allclose(r1.matrix[:, 0, 2], 64 + t1 * 64) and torch.allclose(r2.matrix[:, 0, 2], 64 - t2 * 64)
    assert bool((r1.matrix[:, 0, 0] == -1).all()) and bool((r2.matrix[:, 0, 0] == -1).all())


@pytest.mark.parametrize("case", ALL_CASES)
def test_intrinsics_consistent_with_matrix(case: str) -> None:
    """Project 3-D points with K, move the OpenCV pixels through A (continuous = cv + 1/2), and
    compare with projecting with the returned K'."""
    _, batch, out, record = run(case)
    k, k2 = batch["intrinsics"].double(), out["intrinsics"]
    assert k2.shape == (B, 3, 3) and k2.dtype == batch["intrinsics"].dtype
    assert k2.data_ptr() != batch["intrinsics"].data_ptr()
    g = torch.Generator().manual_seed(1)
    xyz = torch.rand(500, 3, generator=g, dtype=torch.float64) * torch.tensor([20.0, 8.0, 30.0]) + torch.tensor(
        [-10.0, -4.0, 2.0])
    for b in range(B):
        uv = xyz @ k[b].T
        uv = uv[:, :2] / uv[:, 2:]
        cont = torch.cat([uv + 0.5, torch.ones(len(uv), 1, dtype=torch.float64)], 1)
        expected = apply(record.matrix[b], cont) - 0.5
        uv2 = xyz @ k2[b].double().T
        assert torch.allclose(uv2[:, 2], xyz[:, 2], rtol=1e-6)  # an affine map keeps the last row
        got = uv2[:, :2] / uv2[:, 2:]
        assert torch.allclose(got, expected, atol=2e-3, rtol=1e-5)
        a = record.matrix[b]
        if is_exact(a) and float(a[0, 0]) < 0:  # the documented flip formulas
            assert float(k2[b, 0, 0]) == pytest.approx(-float(k[b, 0, 0]), rel=1e-6)
            assert float(k2[b, 0, 2]) == pytest.approx(W - 1 - float(k[b, 0, 2]), abs=1e-4)


def test_intrinsics_hflip_exact_formula() -> None:
    k = torch.tensor([[[721.5, 0.0, 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    batch = {"image": torch.rand(1, 3, 32, 64), "intrinsics": k}
    out, _ = augundo.Pipeline([HorizontalFlip(p=1.0)])(batch, generator=0)
    expected = torch.tensor([[[-721.5, 0.0, 64 - 1 - 609.6], [0.0, 721.5, 172.9], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    assert torch.allclose(out["intrinsics"], expected, atol=1e-9)
    out, _ = augundo.Pipeline([VerticalFlip(p=1.0)])(batch, generator=0)
    assert float(out["intrinsics"][0, 1, 1]) == pytest.approx(-721.5)
    assert float(out["intrinsics"][0, 1, 2]) == pytest.approx(32 - 1 - 172.9)


@pytest.mark.parametrize("case", ALL_CASES)
def test_sparse_points_moved_not_interpolated(case: str) -> None:
    """Each point goes to the pixel containing A x_c, value unchanged; the nearer keeps a shared
    pixel and the other takes a free pixel next to it; nothing is duplicated or interpolated."""
    _, batch, out, record = run(case)
    sp, got_map = batch["sparse_depth"], out["sparse_depth"]
    assert got_map.shape == sp.shape and got_map.dtype == sp.dtype
    removal = any(op.code == "RMP" and bool(op.params["applied"].any()) for op in record.ops)
    for b in range(B):
        a = record.matrix[b]
        src = sp[b, 0]
        got = got_map[b, 0]
        # never interpolated: every output value is one of the input values
        assert bool(torch.isin(got[got > 0], src[src > 0]).all())
        if is_exact(a) and not removal:
            assert torch.equal(got, flip_of(a, src))
            continue
        ii, jj = torch.nonzero(src, as_tuple=True)
        z = src[ii, jj].double()
        dest = torch.floor(apply(a, torch.stack([jj + 0.5, ii + 0.5, torch.ones_like(z)], 1).double()))
        inview = (dest[:, 0] >= 0) & (dest[:, 0] < W) & (dest[:, 1] >= 0) & (dest[:, 1] < H)
        flat = (dest[inview, 1] * W + dest[inview, 0]).long()
        zin = z[inview]
        nearest = torch.full((H * W,), float("inf"), dtype=torch.float64).scatter_reduce(0, flat, zin, "amin")
        targets = torch.unique(flat)
        got_flat = got.flatten().double()
        out_idx = torch.nonzero(got_flat).squeeze(1)
        assert len(out_idx) <= int(inview.sum()), f"sample {b}: more points out than came into view"
        # every output point sits at, or one pixel from, the destination of a point with its value
        landing = {(int(f), float(v)) for f, v in zip(flat.tolist(), zin.tolist())}
        off = [int(i) for i in out_idx if (int(i), float(got_flat[i])) not in landing]
        for i in off:
            same = (zin == got_flat[i]).nonzero().squeeze(1)
            d = dest[inview][same]
            near = (d[:, 0] - i % W).abs().le(1) & (d[:, 1] - i // W).abs().le(1)
            assert bool(near.any()), f"sample {b}: a point appeared at ({i // W}, {i % W}), far from where it belongs"
        if not removal:
            present = got_flat[targets] == nearest[targets]
            assert float(present.double().mean()) >= 0.99, f"sample {b}: only {float(present.double().mean()):.3f}"


def test_sparse_collisions_nearer_wins() -> None:
    """Two points that land in one pixel: the smaller depth keeps it, not the last or the sum; with
    the "neighbour" rule the other moves to the free neighbour nearest its exact destination."""
    sp = torch.zeros(1, 1, 32, 64)
    # Resize 0.5 about the centre: x -> 0.5 x + 16, so columns 20 and 21 (centres 20.5, 21.5)
    # go to 26.25 and 26.75: the same pixel 26; rows 10 -> 0.5*10.5 + 8 = 13.25 -> 13
    sp[0, 0, 10, 20], sp[0, 0, 10, 21] = 7.0, 3.0
    sp[0, 0, 10, 40], sp[0, 0, 10, 41] = 2.0, 9.0
    batch = {"image": torch.rand(1, 3, 32, 64), "sparse_depth": sp}
    drop, rec = augundo.Pipeline([ResizeDown((0.5, 0.5), p=1.0)], sparse_collisions="drop")(batch, generator=0)
    o = drop["sparse_depth"][0, 0]
    assert rec.options["sparse_collisions"] == "drop"
    assert int((o > 0).sum()) == 2 and float(o[13, 26]) == 3.0 and float(o[13, 36]) == 2.0
    moved, rec = augundo.Pipeline([ResizeDown((0.5, 0.5), p=1.0)])(batch, generator=0)
    o = moved["sparse_depth"][0, 0]
    assert rec.options["sparse_collisions"] == "neighbour"
    assert int((o > 0).sum()) == 4 and float(o[13, 26]) == 3.0 and float(o[13, 36]) == 2.0
    # 7 was headed for (26.25, 13.25): the nearest pixel centres are (26.5, 12.5) and (25.5, 13.5),
    # at equal distance; the first in raster order of the neighbourhood wins the tie
    assert float(o[12, 26]) == 7.0
    # 9 was headed for (36.75, 13.25): (36.5, 12.5) and (37.5, 13.5) tie; raster order again
    assert float(o[12, 36]) == 9.0


def test_sparse_point_leaving_view_dropped() -> None:
    sp = torch.zeros(1, 1, 32, 64)
    sp[0, 0, 5, 2], sp[0, 0, 20, 50] = 4.0, 6.0
    # zoom in 2x about the centre: x -> 2x - 32, y -> 2y - 16; (2.5, 5.5) leaves, (50.5, 20.5) -> (69, 25) leaves
    sp[0, 0, 16, 32] = 5.0  # (32.5, 16.5) -> (33, 17)
    out, _ = augundo.Pipeline([ResizeUp((2.0, 2.0), p=1.0)])({"image": torch.rand(1, 3, 32, 64), "sparse_depth": sp},
                                                                generator=0)
    o = out["sparse_depth"][0, 0]
    assert int((o > 0).sum()) == 1 and float(o[17, 33]) == 5.0
    # just past the right / bottom edge: zoom 1.5, x -> 1.5 x - 16, y -> 1.5 y - 8
    sp = torch.zeros(1, 1, 32, 64)
    sp[0, 0, 10, 53] = 4.0  # (53.5, 10.5) -> (64.25, 7.75): x in [W, W+1), must not wrap to the next row
    sp[0, 0, 26, 20] = 6.0  # (20.5, 26.5) -> (14.75, 31.75): inside, pixel (31, 14)
    sp[0, 0, 27, 20] = 7.0  # (20.5, 27.5) -> (14.75, 33.25): below the bottom edge
    out, _ = augundo.Pipeline([ResizeUp((1.5, 1.5), p=1.0)])({"image": torch.rand(1, 3, 32, 64), "sparse_depth": sp},
                                                                generator=0)
    o = out["sparse_depth"][0, 0]
    assert int((o > 0).sum()) == 1 and float(o[31, 14]) == 6.0


@pytest.mark.parametrize("case", [c for c in ALL_CASES])
def test_image_matches_opencv_warp_affine(case: str) -> None:
    """The augmented image equals cv2.warpAffine with M_cv = T(-1/2) A T(1/2), bilinear,
    BORDER_REPLICATE (the default border padding), on the real motorcycle image."""
    _, batch, out, record = run(case, geometric_only=True)
    t = lambda s: np.array([[1.0, 0.0, s], [0.0, 1.0, s], [0.0, 0.0, 1.0]])  # noqa: E731
    pts = centres(H, W)
    for b in range(B):
        a = record.matrix[b].numpy()
        src = batch["image"][b].permute(1, 2, 0).numpy()
        got = out["image"][b].permute(1, 2, 0).numpy()
        if is_exact(record.matrix[b]):
            assert torch.equal(out["image"][b], flip_of(record.matrix[b], batch["image"][b]))
            continue
        m_cv = (t(-0.5) @ a @ t(0.5))[:2]
        ref = cv2.warpAffine(src, m_cv, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        back = apply(torch.linalg.inv(record.matrix[b]), pts)
        interior = (border_distance(back, H, W) > 1.0).view(H, W).numpy()
        diff = np.abs(ref - got)
        assert diff[interior].max() < 1e-3, f"sample {b}: {diff[interior].max():.3g}"
        assert diff.mean() < 1e-3  # border replicate matches border padding too


def test_image_zeros_padding_matches_opencv_constant_border() -> None:
    batch = motorcycle_batch()
    out, record = augundo.Pipeline([Rotate((20.0, 30.0), p=1.0)], image_padding="zeros")(batch, generator=2)
    t = lambda s: np.array([[1.0, 0.0, s], [0.0, 1.0, s], [0.0, 0.0, 1.0]])  # noqa: E731
    for b in range(B):
        m_cv = (t(-0.5) @ record.matrix[b].numpy() @ t(0.5))[:2]
        ref = cv2.warpAffine(batch["image"][b].permute(1, 2, 0).numpy(), m_cv, (W, H), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        assert np.abs(ref - out["image"][b].permute(1, 2, 0).numpy()).max() < 1e-3


def test_mixed_batch_exact_samples_are_index_ops() -> None:
    """In a batch mixing flips and rotations, the flip-only samples are still bit-exact."""
    batch = {"image": torch.rand(8, 3, 32, 64, generator=torch.Generator().manual_seed(0))}
    pipe = augundo.Pipeline([HorizontalFlip(p=0.5), Rotate((-20.0, 20.0), p=0.5)])
    for seed in range(6):
        out, record = pipe(batch, generator=seed)
        kinds = [is_exact(a) for a in record.matrix]
        for b, exact in enumerate(kinds):
            if exact:
                assert torch.equal(out["image"][b], flip_of(record.matrix[b], batch["image"][b]))
        pred = torch.rand(8, 1, 16, 32)
        undone, valid = record.undo(pred)
        for b, exact in enumerate(kinds):
            if exact:
                assert torch.equal(undone[b], flip_of(record.matrix[b], pred[b])) and bool(valid[b].all())
        if 0 < sum(kinds) < 8:
            return
    pytest.fail("no seed gave a batch mixing exact and general samples")


def test_identity_is_exact_copy() -> None:
    batch = motorcycle_batch()
    out, record = augundo.Pipeline([Rotate(p=0.0), Translate(0.2, p=0.0)])(batch, generator=0)
    for key in batch:
        assert torch.equal(out[key], batch[key])
        assert out[key].data_ptr() != batch[key].data_ptr()
    pred = torch.rand(B, 2, H // 2, W // 2)
    undone, valid = record.undo(pred)
    assert torch.equal(undone, pred) and bool(valid.all())


def test_undo_does_not_blend_with_padding() -> None:
    """A constant prediction undoes to exactly that constant at every valid pixel (border padding)."""
    for case in ("rotate", "resize_up", "translate", "all_geometric", "kitti-mono-s0"):
        _, _, _, record = run(case)
        for scale in (1, 4):
            pred = torch.full((B, 1, H // scale, W // scale), 5.0)
            undone, valid = record.undo(pred)
            assert not bool(valid.all())
            assert torch.allclose(undone[valid.expand_as(undone)], torch.tensor(5.0), atol=1e-5)


def test_scale_depth_multiplies_by_zoom() -> None:
    batch = motorcycle_batch()
    out, record = augundo.Pipeline([ResizeUp((1.25, 1.25), p=1.0)], scale_depth=True)(batch, generator=0)
    assert torch.allclose(record.zoom, torch.full((B,), 1.25, dtype=torch.float64))
    plain, _ = augundo.Pipeline([ResizeUp((1.25, 1.25), p=1.0)])(batch, generator=0)
    # the input depth is divided by the zoom (the scene is seen 1.25x closer)
    for key in ("depth", "sparse_depth"):
        assert torch.equal(out[key] > 0, plain[key] > 0)
        assert torch.allclose(out[key], plain[key] / 1.25, rtol=1e-6)
    assert torch.equal(out["image"], plain["image"])
    pred = torch.full((B, 1, H, W), 2.0)
    undone, valid = record.undo(pred, scale_depth=True)
    assert torch.allclose(undone[valid], torch.tensor(2.5))
    undone, valid = record.undo(pred)  # default follows the pipeline's scale_depth=True
    assert torch.allclose(undone[valid], torch.tensor(2.5))
    undone, valid = record.undo(pred, scale_depth=False)  # explicit: values left alone
    assert torch.allclose(undone[valid], torch.tensor(2.0))
    _, plain_record = augundo.Pipeline([ResizeUp((1.25, 1.25), p=1.0)])(batch, generator=0)
    undone, valid = plain_record.undo(pred)  # a plain pipeline's records leave values alone
    assert torch.allclose(undone[valid], torch.tensor(2.0))


# --------------------------------------------------------------------------- randomness and records


def _changes(out: dict, batch: dict, b: int) -> bool:
    return not torch.equal(out["image"][b], batch["image"][b])


def test_per_sample_parameters_differ() -> None:
    batch = motorcycle_batch()
    out, record = augundo.Pipeline([Rotate((-30.0, 30.0), p=1.0), augundo.Brightness((0.5, 1.5), p=1.0)])(
        batch, generator=0)
    angles = record.ops[0].params["angle"]
    assert angles.shape == (B,) and len(set(angles.tolist())) == B
    assert len({tuple(a.flatten().tolist()) for a in record.matrix}) == B
    factors = record.ops[1].params["factor"]
    assert len(set(factors.tolist())) == B


@pytest.mark.parametrize("name", ["kitti-completion", "void-completion", "kitti-mono"])
def test_changing_one_sample_does_not_change_another(name: str) -> None:
    """Contrast means, noise, patches and warps are per sample: editing sample 0 leaves 1..B-1 alone."""
    pipe = augundo.Pipeline(augundo.preset(name).transforms + [augundo.GaussianNoise((0.01, 0.05), p=1.0),
                                                               augundo.Gamma((0.8, 1.2), p=1.0)])
    batch = motorcycle_batch()
    out1, _ = pipe(batch, generator=11)
    edited = dict(batch)
    edited["image"] = batch["image"].clone()
    edited["image"][0] = 1.0 - edited["image"][0]
    edited["depth"] = batch["depth"].clone()
    edited["depth"][0] *= 2.0
    out2, _ = pipe(edited, generator=11)
    assert not torch.equal(out1["image"][0], out2["image"][0])
    for key in ("image", "depth", "sparse_depth", "intrinsics"):
        assert torch.equal(out1[key][1:], out2[key][1:]), key


def test_point_removal_is_per_sample() -> None:
    pipe = augundo.Pipeline([augundo.PointRemoval((0.5, 0.5), p=1.0)])
    batch = motorcycle_batch()
    out1, _ = pipe(batch, generator=3)
    edited = dict(batch)
    edited["sparse_depth"] = batch["sparse_depth"].clone()
    edited["sparse_depth"][0, 0, :10] = 0.0  # sample 0 loses a few points
    out2, _ = pipe(edited, generator=3)
    assert torch.equal(out1["sparse_depth"][1:], out2["sparse_depth"][1:])


@pytest.mark.parametrize("name", ["kitti-completion", "void-completion", "kitti-mono"])
def test_same_seed_same_output_different_seed_different(name: str) -> None:
    pipe = augundo.preset(name)
    batch = motorcycle_batch()
    a, ra = pipe(batch, generator=5)
    b, rb = pipe(batch, generator=torch.Generator().manual_seed(5))
    c, rc = pipe(batch, generator=6)
    for key in batch:
        assert torch.equal(a[key], b[key]), key
    assert ra == rb and ra != rc
    assert not torch.equal(a["image"], c["image"])
    assert not torch.equal(ra.matrix, rc.matrix)


def _replay_pipelines():
    return {
        "occlusion_noise": lambda: augundo.Pipeline([
            augundo.Brightness((0.7, 1.3), p=1.0), augundo.GaussianNoise((0.01, 0.05), p=1.0),
            augundo.Contrast((0.7, 1.3), p=0.5), augundo.PatchRemoval((0.002, 0.01), p=1.0),
            augundo.Gamma((0.7, 1.3), p=0.5), augundo.PointRemoval((0.3, 0.7), p=1.0),
            HorizontalFlip(p=0.5), Rotate((-15.0, 15.0), p=0.7), ResizeUp((1.0, 1.3), p=0.5)]),
        "kitti-completion": lambda: augundo.preset("kitti-completion"),
        "void-completion": lambda: augundo.preset("void-completion"),
        "kitti-mono": lambda: augundo.preset("kitti-mono"),
    }


@pytest.mark.parametrize("name", list(_replay_pipelines()))
def test_replay_from_json_bit_for_bit(name: str) -> None:
    pipe = _replay_pipelines()[name]()
    batch = motorcycle_batch()
    out, record = pipe(batch, generator=21)
    text = json.dumps(record.to_dict())
    again = augundo.Record.from_dict(json.loads(text))
    assert again == record
    assert torch.equal(again.matrix, record.matrix)
    replayed = pipe.replay(batch, again)
    assert set(replayed) == set(out)
    for key in out:
        assert torch.equal(replayed[key], out[key]), key
    # a fresh pipeline object with the same definition replays too
    replayed = _replay_pipelines()[name]().replay(batch, again)
    assert torch.equal(replayed["image"], out["image"]) and torch.equal(replayed["sparse_depth"], out["sparse_depth"])
    pred = torch.rand(B, 1, H // 2, W // 2)
    u1, v1 = record.undo(pred)
    u2, v2 = again.undo(pred)
    assert torch.equal(u1, u2) and torch.equal(v1, v2)
    # the randomness really was exercised (or the test would prove nothing)
    if name == "occlusion_noise":
        other, _ = pipe(batch, generator=22)
        assert not torch.equal(other["image"], out["image"])
        assert (out["sparse_depth"] > 0).sum() < 0.8 * (batch["sparse_depth"] > 0).sum()


# --------------------------------------------------------------------------- gradients, scales, dtypes


def test_undo_gradcheck_float64() -> None:
    h, w = 8, 16
    batch = {"image": torch.rand(3, 3, h, w)}
    pipe = augundo.Pipeline([HorizontalFlip(p=0.5), Rotate((-20.0, 20.0), p=1.0), ResizeUp((1.0, 1.2), p=1.0)])
    _, record = pipe(batch, generator=3)
    _, record_flip = augundo.Pipeline([HorizontalFlip(p=1.0)])(batch, generator=3)
    for rec in (record, record_flip):
        pred = torch.rand(3, 2, h, w, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda p: rec.undo(p)[0], (pred,), eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("case", ["hflip", "rotate", "all_geometric", "kitti-mono-s0", "mixed_flip_rotate"])
def test_undo_backward_flows(case: str) -> None:
    _, _, _, record = run(case)
    pred = torch.rand(B, 1, H // 2, W // 2, requires_grad=True)
    undone, valid = record.undo(pred)
    (undone * valid).sum().backward()
    grad = pred.grad
    assert grad is not None and bool(torch.isfinite(grad).all())
    for b in range(B):
        assert float(grad[b].abs().sum()) > 0
        # each valid output pixel distributes weight 1 over the prediction (bilinear weights sum to 1)
        assert float(grad[b].sum()) == pytest.approx(float(valid[b].sum()), rel=1e-4)


@pytest.mark.parametrize("case", ALL_CASES)
def test_multiscale_undo_agrees_with_full_resolution(case: str) -> None:
    """undo at H/2, H/4, H/8 equals undo at full res area-downsampled, on interior valid pixels.
    An affine field makes both exact (bilinear and area averaging commute with affine maps), so the
    tolerance can be tight; the smooth real depth is checked more loosely."""
    _, _, _, record = run(case)
    g = torch.Generator().manual_seed(0)
    coef = torch.rand(B, 3, generator=g) * torch.tensor([0.02, 0.05, 1.0]) + torch.tensor([0.0, 0.0, 2.0])
    xy = centres(H, W)[:, :2].T.reshape(2, H, W).float()
    field = (coef[:, 0, None, None] * xy[0] + coef[:, 1, None, None] * xy[1] + coef[:, 2, None, None])[:, None]
    depth = smooth_depth()
    aug_depth = torch.stack([reference_warp(depth[b], record.matrix[b]).float() for b in range(B)])
    full, full_valid = record.undo(field)
    full_d, _ = record.undo(aug_depth)
    for k in (2, 4, 8):
        h, w = H // k, W // k
        low, low_valid = record.undo(F.avg_pool2d(field, k))
        ref = F.avg_pool2d(full, k)
        fwd = torch.stack([apply(record.matrix[b], centres(h, w, k)) for b in range(B)])
        interior = (torch.stack([border_distance(f, H, W) for f in fwd]) > k).view(B, 1, h, w)
        ok = interior & low_valid & (F.avg_pool2d(full_valid.float(), k) == 1)
        assert ok.float().mean() > 0.2
        assert torch.allclose(low[ok], ref[ok], atol=1e-3, rtol=1e-4), f"scale 1/{k}"
        # every low-res valid pixel has a (mostly) valid full-res block and vice versa
        block_valid = F.avg_pool2d(full_valid.float(), k)
        assert bool((block_valid[low_valid] > 0).all()) and bool((block_valid[~low_valid] < 1).all())
        low_d, _ = record.undo(F.avg_pool2d(aug_depth, k))
        ref_d = F.avg_pool2d(full_d, k)
        err = (low_d - ref_d).abs()[ok]
        assert float(err.median()) < 0.01 * k and float(err.max()) < 0.1 * k


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
@pytest.mark.parametrize("name", ["kitti-mono", "void-completion"])
def test_half_precision_images(dtype: torch.dtype, name: str) -> None:
    pipe = augundo.preset(name)
    batch = motorcycle_batch()
    half = dict(batch, image=batch["image"].to(dtype))
    ref = dict(batch, image=half["image"].float())
    out_h, rec_h = pipe(half, generator=4)
    out_f, rec_f = pipe(ref, generator=4)
    assert out_h["image"].dtype == dtype and out_h["image"].shape == (B, 3, H, W)
    assert torch.equal(rec_h.matrix, rec_f.matrix)
    tol = 1e-2 if dtype == torch.float16 else 2e-2
    assert (out_h["image"].float() - out_f["image"]).abs().max() < tol
    assert torch.equal(out_h["sparse_depth"], out_f["sparse_depth"])
    pred = torch.rand(B, 1, H // 2, W // 2)
    u_h, v_h = rec_h.undo(pred.to(dtype))
    u_f, v_f = rec_h.undo(pred.to(dtype).float())
    assert u_h.dtype == dtype and torch.equal(v_h, v_f)
    assert (u_h.float() - u_f).abs().max() < tol
    assert torch.equal(pipe.replay(half, rec_h)["image"], out_h["image"])


def test_the_separable_grid_is_torchs_affine_grid() -> None:
    """The private grid builder (planes written into a (2,B,h,w) buffer, returned as a (B,h,w,2) view)
    against ``F.affine_grid``; ``grid_sample`` reads the view exactly like a packed copy of it."""
    from augundo import _functional as fn
    g = torch.Generator().manual_seed(3)
    theta = torch.zeros(5, 3, 3, dtype=torch.float64)
    theta[:, :2] = torch.randn(5, 2, 3, generator=g, dtype=torch.float64)
    theta[:, 2, 2] = 1
    grid = fn.affine_grid(theta, (13, 29), torch.float32, torch.device("cpu"))
    ref = F.affine_grid(theta[:, :2].float(), (5, 1, 13, 29), align_corners=False)
    assert grid.shape == (5, 13, 29, 2) and (grid - ref).abs().max() < 1e-6
    x = torch.rand(5, 3, 13, 29, generator=g)
    assert torch.equal(F.grid_sample(x, grid, align_corners=False), F.grid_sample(x, grid.contiguous(), align_corners=False))
