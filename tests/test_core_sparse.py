"""Sparse points under collisions: nothing lost to a rotation or a translation, honest under a zoom-out."""
from __future__ import annotations

import pytest
import torch

import augundo
from augundo import geometry

H, W = 128, 416


def scan_lines(b: int = 1, seed: int = 0) -> torch.Tensor:
    """A scan-line lidar map: a point in every column of every third row, distinct depths in 5-55 m."""
    sp = torch.zeros(b, 1, H, W)
    n = (H + 2) // 3 * W
    order = torch.stack([torch.randperm(n, generator=torch.Generator().manual_seed(seed + i)) for i in range(b)])
    sp[:, :, ::3, :] = (5 + 50 * order / n).view(b, 1, (H + 2) // 3, W)
    return sp


def random_map(b: int = 1, density: float = 0.05, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.where(torch.rand(b, 1, H, W, generator=g) < density, 5 + 50 * torch.rand(b, 1, H, W, generator=g), 0.0)


def survival(sp: torch.Tensor, matrix: torch.Tensor, rule: str = "neighbour") -> torch.Tensor:
    """(B,) fraction of the points whose exact destination is in view that are still in the output."""
    out, _ = augundo.apply_matrix({"image": torch.zeros(sp.shape[0], 3, H, W), "sparse_depth": sp}, matrix,
                                  sparse_collisions=rule)
    fractions = []
    for b in range(sp.shape[0]):
        ii, jj = torch.nonzero(sp[b, 0], as_tuple=True)
        pts = torch.stack([jj + 0.5, ii + 0.5, torch.ones_like(jj)], 1).double()
        d = pts @ matrix[b].T
        inview = ((d[:, 0] >= 0) & (d[:, 0] < W) & (d[:, 1] >= 0) & (d[:, 1] < H)).sum()
        fractions.append(float((out["sparse_depth"][b] > 0).sum()) / float(inview))
    return torch.tensor(fractions)


ANGLES = [-30.0, -25.0, -20.0, -12.5, -5.0, 3.0, 10.0, 17.5, 20.0, 25.0, 29.9, 30.0]


@pytest.mark.parametrize("make", [scan_lines, random_map], ids=["scan-lines", "random-5%"])
def test_rotations_keep_at_least_99_5_percent(make) -> None:
    sp = make(len(ANGLES))
    kept = survival(sp, geometry.rotation(torch.tensor(ANGLES), (H, W)))
    assert float(kept.min()) >= 0.995, dict(zip(ANGLES, kept.tolist()))


def test_twenty_degrees_on_scan_lines_lost_points_before() -> None:
    """The failure this rule fixes: dropping every displaced point keeps only ~96% at 20 degrees."""
    m = geometry.rotation(torch.tensor([20.0]), (H, W))
    drop, neighbour = survival(scan_lines(), m, "drop"), survival(scan_lines(), m)
    assert float(drop) < 0.97 and float(neighbour) >= 0.995


@pytest.mark.parametrize("make", [scan_lines, random_map], ids=["scan-lines", "random-5%"])
def test_translations_keep_every_point(make) -> None:
    g = torch.Generator().manual_seed(3)
    tx, ty = (torch.rand(8, generator=g) - 0.5) * 0.6 * W, (torch.rand(8, generator=g) - 0.5) * 0.6 * H
    kept = survival(make(8), geometry.translation(tx, ty))
    assert bool((kept == 1.0).all()), kept


def test_rotation_and_translation_combined() -> None:
    g = torch.Generator().manual_seed(4)
    ang = (torch.rand(8, generator=g) - 0.5) * 60
    m = geometry.translation(torch.rand(8, generator=g) * 40, torch.rand(8, generator=g) * 10) @ \
        geometry.rotation(ang, (H, W))
    assert float(survival(scan_lines(8), m).min()) >= 0.995


def test_displaced_points_keep_their_depth_and_take_the_nearest_free_neighbour() -> None:
    sp = scan_lines()
    m = geometry.rotation(torch.tensor([25.0]), (H, W))
    out, _ = augundo.apply_matrix({"image": torch.zeros(1, 3, H, W), "sparse_depth": sp}, m)
    got = out["sparse_depth"][0, 0]
    values = sp[sp > 0]
    assert bool(torch.isin(got[got > 0], values).all())  # depths unchanged
    assert int((got > 0).sum()) == len(torch.unique(got[got > 0]))  # no point duplicated (depths are distinct)
    # each point is at most one pixel (Chebyshev) from its exact destination's pixel
    ii, jj = torch.nonzero(sp[0, 0], as_tuple=True)
    d = torch.stack([jj + 0.5, ii + 0.5, torch.ones_like(jj)], 1).double() @ m[0].T
    where = {float(v): (int(r), int(c)) for (r, c), v in zip(torch.nonzero(got).tolist(), got[got > 0].tolist())}
    moved = 0
    for k in range(len(ii)):
        z = float(sp[0, 0, ii[k], jj[k]])
        if z in where:
            r, c = where[z]
            pr, pc = int(d[k, 1].floor()), int(d[k, 0].floor())
            assert abs(r - pr) <= 1 and abs(c - pc) <= 1
            moved += (r, c) != (pr, pc)
    assert moved > 0.02 * len(where)  # collisions did happen and were resolved by moving


def sequential_reference(sp: torch.Tensor, matrix: torch.Tensor) -> torch.Tensor:
    """The documented rule, one point at a time in plain Python (float64 destinations): each pixel's
    nearest point (raster order on equal depths) keeps it; then the displaced points, nearest depth
    first, each take the free pixel of their 3x3 neighbourhood whose centre is nearest to the exact
    destination (raster order of the neighbourhood on equal distances), or are dropped."""
    _, _, h, w = sp.shape
    out = torch.zeros_like(sp)
    for b in range(sp.shape[0]):
        ii, jj = torch.nonzero(sp[b, 0], as_tuple=True)
        pts = []
        for n, (i, j) in enumerate(zip(ii.tolist(), jj.tolist())):
            x, y, _ = (matrix[b].double() @ torch.tensor([j + 0.5, i + 0.5, 1.0], dtype=torch.float64)).tolist()
            if 0 <= x < w and 0 <= y < h:
                pts.append((float(sp[b, 0, i, j]), n, x, y))
        pts.sort()  # nearest first, then raster order
        o, displaced = out[b, 0], []
        for z, _, x, y in pts:
            if o[int(y), int(x)] == 0:
                o[int(y), int(x)] = z
            else:
                displaced.append((z, x, y))
        for z, x, y in displaced:  # already in depth order
            cands = [((c + 0.5 - x) ** 2 + (r + 0.5 - y) ** 2, k, r, c)
                     for k, (dc, dr) in enumerate(((-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)))
                     for r, c in [(int(y) + dr, int(x) + dc)] if 0 <= r < h and 0 <= c < w and o[r, c] == 0]
            if cands:
                _, _, r, c = min(cands)
                o[r, c] = z
    return out


def test_displaced_points_are_placed_nearest_depth_first() -> None:
    """A nearer displaced point is not beaten to a free pixel by a farther one (a review's case: the
    rounds used to try every point's r-th neighbour at once, taken or not, so 1.0 was dropped and 9.0
    took its pixel)."""
    sp = torch.tensor([0.0, 0.7, 1.0, 0.5, 0.0, 0.0, 9.0, 5.0]).view(1, 1, 1, 8)
    m = geometry.about_centre(torch.tensor([[[0.5, 0.0], [0.0, 1.0]]]), (1, 8))  # x -> 0.5 x + 2
    out, _ = augundo.apply_matrix({"image": torch.zeros(1, 3, 1, 8), "sparse_depth": sp}, m)
    assert out["sparse_depth"].flatten().tolist() == pytest.approx([0.0, 0.0, 0.7, 0.5, 1.0, 5.0, 9.0, 0.0])


@pytest.mark.parametrize("seed", range(6))
def test_collisions_match_a_one_point_at_a_time_reference(seed) -> None:
    g = torch.Generator().manual_seed(seed)
    h, w = 12, 17
    density = [0.3, 0.6, 1.0][seed % 3]
    sp = torch.where(torch.rand(2, 1, h, w, generator=g) < density, 1 + torch.randint(0, 40, (2, 1, h, w), generator=g) / 4, 0.0)
    zoom = geometry.scaling(0.5 + 0.5 * torch.rand(2, generator=g), (h, w))
    rot = geometry.rotation((torch.rand(2, generator=g) - 0.5) * 60, (h, w))
    for m in (zoom, rot @ zoom):
        out, _ = augundo.apply_matrix({"image": torch.zeros(2, 3, h, w), "sparse_depth": sp}, m)
        assert torch.equal(out["sparse_depth"], sequential_reference(sp, m)), seed


def test_zoom_out_cannot_keep_every_point_of_a_dense_map() -> None:
    """s < 1 packs more points than pixels: one point per pixel keeps at most ~s^2 of a full map."""
    dense = 5 + 50 * torch.rand(1, 1, H, W, generator=torch.Generator().manual_seed(0))
    for s in (0.6, 0.8):
        kept = float(survival(dense, geometry.scaling(torch.tensor([s]), (H, W))))
        assert s * s - 0.02 <= kept <= s * s + 0.02
    # a sparse map has room: the displaced points find free neighbours
    assert float(survival(random_map(), geometry.scaling(torch.tensor([0.6]), (H, W)))) > 0.99


def test_rule_is_recorded_and_replayed() -> None:
    pipe = augundo.Pipeline([augundo.Rotate((20.0, 20.0), p=1.0), augundo.PointRemoval((0.3, 0.3), p=1.0)],
                            sparse_collisions="drop")
    batch = {"image": torch.rand(2, 3, H, W), "sparse_depth": scan_lines(2)}
    out, record = pipe(batch, generator=0)
    assert record.options["sparse_collisions"] == "drop"
    assert torch.equal(pipe.replay(batch, augundo.Record.from_dict(record.to_dict()))["sparse_depth"], out["sparse_depth"])
    other = augundo.Pipeline(pipe.transforms)  # the default rule: a different configuration
    with pytest.raises(ValueError, match="configured differently"):
        other.replay(batch, record)
    with pytest.raises(ValueError, match="sparse_collisions"):
        augundo.Pipeline([], sparse_collisions="nearest")


def test_equal_depths_on_one_pixel_keep_one_each() -> None:
    sp = torch.zeros(1, 1, 32, 64)
    sp[0, 0, 10, 20] = sp[0, 0, 10, 21] = 4.0  # both land on pixel (13, 26) under a 0.5 zoom
    out, _ = augundo.apply_matrix({"image": torch.zeros(1, 3, 32, 64), "sparse_depth": sp},
                                  geometry.scaling(torch.tensor([0.5]), (32, 64)))
    o = out["sparse_depth"][0, 0]
    assert int((o == 4.0).sum()) == 2 and float(o[13, 26]) == 4.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.float16, torch.bfloat16])
def test_points_are_the_nonzero_values_and_negative_zero_is_none(dtype) -> None:
    """Points are found on the float bits read as integers; -0.0 (sign bit set) must still be no point."""
    from augundo._functional import Points

    g = torch.Generator().manual_seed(0)
    sp = torch.where(torch.rand(2, 1, 9, 13, generator=g) < 0.2, 1 + 5 * torch.rand(2, 1, 9, 13, generator=g), 0.0)
    sp = sp.to(dtype)
    signed = sp.clone()
    signed[sp == 0] = -0.0
    assert bool(torch.signbit(signed[sp == 0]).all())
    for m in (sp, signed):
        pts = Points.from_map(m)
        want = sp[:, 0].nonzero()
        assert torch.equal(torch.stack([pts.b, pts.i, pts.j], 1), want)
        assert torch.equal(pts.z, sp[:, 0][sp[:, 0] != 0]) and bool((pts.z > 0).all())
    pipe, image = augundo.Pipeline([augundo.Rotate((10.0, 10.0), p=1.0)]), torch.rand(2, 3, 9, 13)
    out_a, _ = pipe({"image": image, "sparse_depth": sp.float()}, generator=0)
    out_b, _ = pipe({"image": image, "sparse_depth": signed.float()}, generator=0)
    assert torch.equal(out_a["sparse_depth"], out_b["sparse_depth"])
