"""Tests of integrations.sc_depth.model.losses: SSIM, the photometric / geometry / smoothness terms, masks."""
from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from integrations.sc_depth.model.losses import (
    SSIM,
    LossWeights,
    mean_on_mask,
    pairwise_loss,
    photo_and_geometry_loss,
    smooth_loss,
    ssim,
    total_loss,
)
from integrations.sc_depth.model.networks import normalize_image

B, H, W = 2, 64, 96
FX, FY, CX, CY = 70.0, 70.0, 47.5, 31.5
Z0 = 5.0


def intrinsics(b: int = B) -> torch.Tensor:
    return torch.tensor([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]]).expand(b, 3, 3).clone()


def shift_scene(d: int = 4, seed: int = 0):
    """A fronto-parallel plane at Z0 seen by two cameras d pixels apart along x (exactly consistent).

    Returns tgt, ref images (B, 3, H, W), depth (B, 1, H, W), pose tgt->ref, pose ref->tgt.
    """
    tex = torch.rand(B, 3, H, W + d, generator=torch.Generator().manual_seed(seed))
    tgt, ref = tex[..., d:d + W].contiguous(), tex[..., :W].contiguous()
    depth = torch.full((B, 1, H, W), Z0)
    tx = d * Z0 / FX
    pose = torch.tensor([[tx, 0.0, 0.0, 0.0, 0.0, 0.0]]).expand(B, 6).clone()
    return tgt, ref, depth, pose, -pose


def smooth_plane_scene(tx: float = 0.3, tz: float = -0.6):
    """A smoothly textured plane at Z0 in the target camera; the ref camera sits at (-tx, 0, -tz)."""
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")

    def render(depth: float, shift: float) -> torch.Tensor:
        X, Y = (u - CX) * depth / FX - shift, (v - CY) * depth / FY
        chans = [0.5 + 0.3 * torch.sin(2 * math.pi * X / 1.7 + p) * torch.cos(2 * math.pi * Y / 1.3 - p) for p in (0, 1, 2)]
        return torch.stack(chans).float().expand(B, 3, H, W).clone()

    tgt, ref = render(Z0, 0.0), render(Z0 + tz, tx)
    pose = torch.tensor([[tx, 0.0, tz, 0.0, 0.0, 0.0]]).expand(B, 6).clone()
    return tgt, ref, torch.full((B, 1, H, W), Z0), torch.full((B, 1, H, W), Z0 + tz), pose, -pose


# ---------------------------------------------------------------- SSIM

def _ssim_by_windows(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Independent SSIM dissimilarity: explicit 3x3 windows of the reflection-padded images (float64)."""
    x, y = x.double(), y.double()
    px, py = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    b, c, h, w = x.shape
    wx = F.unfold(px.reshape(b * c, 1, h + 2, w + 2), 3).reshape(b, c, 9, h, w)
    wy = F.unfold(py.reshape(b * c, 1, h + 2, w + 2), 3).reshape(b, c, 9, h, w)
    mx, my = wx.mean(2), wy.mean(2)
    vx, vy = wx.var(2, unbiased=False), wy.var(2, unbiased=False)
    cxy = ((wx - mx.unsqueeze(2)) * (wy - my.unsqueeze(2))).mean(2)
    c1, c2 = 0.01 ** 2, 0.03 ** 2
    s = (2 * mx * my + c1) * (2 * cxy + c2) / ((mx ** 2 + my ** 2 + c1) * (vx + vy + c2))
    return ((1 - s) / 2).clamp(0, 1)


def test_ssim_matches_an_independent_window_computation():
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 3, 16, 20, generator=g)
    y = (x + 0.2 * torch.randn(2, 3, 16, 20, generator=g)).clamp(0, 1)
    torch.testing.assert_close(ssim(x, y).double(), _ssim_by_windows(x, y), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(SSIM()(x, y), ssim(x, y))


def test_ssim_of_identical_images_is_zero_and_range():
    x = normalize_image(torch.rand(1, 3, 16, 20, generator=torch.Generator().manual_seed(2)))
    assert ssim(x, x).abs().max() < 1e-6
    other = ssim(x, normalize_image(torch.rand(1, 3, 16, 20, generator=torch.Generator().manual_seed(3))))
    assert other.min() >= 0 and other.max() <= 1 and other.mean() > 0.2


# ---------------------------------------------------------------- mean_on_mask

def test_mean_on_mask_threshold_counts_expanded_channels():
    diff = torch.rand(1, 3, 10, 10, generator=torch.Generator().manual_seed(4))
    mask = torch.zeros(1, 1, 10, 10)
    mask[..., :5, :] = 1  # 50 pixels -> 150 entries on a 3-channel map
    torch.testing.assert_close(mean_on_mask(diff, mask, min_valid=149), diff[..., :5, :].mean())
    assert mean_on_mask(diff, mask, min_valid=150) == 0
    assert mean_on_mask(diff[:, :1], mask, min_valid=60) == 0  # 1 channel: only 50 entries


def test_released_threshold_zeroes_losses_on_small_images():
    tgt, ref, depth, pose, pose_inv = shift_scene()
    wrong = pose * 3
    small = dict(tgt_img=tgt[:1, :, :32], ref_imgs=[ref[:1, :, :32]], tgt_depth=depth[:1, :, :32],
                 ref_depths=[depth[:1, :, :32]], poses=[wrong[:1]], poses_inv=[-wrong[:1]], K=intrinsics(1))
    photo, geometry = photo_and_geometry_loss(**small)  # 32 x 96 = 3072 pixels < 10000 / 3
    assert photo == 0 and geometry == 0
    photo, geometry = photo_and_geometry_loss(**small, min_valid=100)
    assert photo > 0.05


# ---------------------------------------------------------------- photometric + geometry

def test_perfectly_consistent_scene_has_zero_loss_and_wrong_pose_does_not():
    tgt, ref, depth, pose, pose_inv = shift_scene()
    kw = dict(K=intrinsics(), align_corners=True, min_valid=100)
    args = (tgt, [ref], depth, [depth])
    photo, geometry = photo_and_geometry_loss(*args, [pose], [pose_inv], with_ssim=False, **kw)
    assert photo.abs() < 1e-4 and geometry.abs() < 1e-6
    # with SSIM only the 1-pixel band next to the out-of-view region (zero padding in its window) remains
    photo_ssim, _ = photo_and_geometry_loss(*args, [pose], [pose_inv], **kw)
    assert photo_ssim < 0.01
    photo_w, geometry_w = photo_and_geometry_loss(*args, [-pose], [pose], **kw)
    assert photo_w > 0.5
    # a wrong depth scale makes the depths inconsistent: D_diff = |z - 2z| / 3z = 1/3 in both directions
    _, geometry_d = photo_and_geometry_loss(tgt, [ref], depth, [2 * depth], [pose], [pose_inv], **kw)
    torch.testing.assert_close(geometry_d, torch.tensor(2 / 3))


@pytest.mark.parametrize("align_corners", [False, True])
def test_smooth_plane_true_pose_beats_wrong_pose(align_corners):
    tgt, ref, tgt_d, ref_d, pose, pose_inv = smooth_plane_scene()
    kw = dict(K=intrinsics(), align_corners=align_corners, min_valid=100)
    photo, geometry = photo_and_geometry_loss(tgt, [ref], tgt_d, [ref_d], [pose], [pose_inv], **kw)
    wrong = pose.clone()
    wrong[:, 2] = -wrong[:, 2]  # forward instead of backward
    photo_w, geometry_w = photo_and_geometry_loss(tgt, [ref], tgt_d, [ref_d], [wrong], [-wrong], **kw)
    assert torch.isfinite(photo) and torch.isfinite(geometry)
    assert photo < 0.2 * photo_w
    assert geometry_w > 0.1
    if align_corners:
        assert geometry < 1e-6
    else:  # the half-pixel quirk: in-view border pixels sample depth blended with the zero padding
        assert 1e-4 < geometry < 0.05 * geometry_w


def test_loss_is_the_sum_of_four_pairwise_terms():
    tgt, ref, depth, pose, pose_inv = shift_scene(seed=5)
    ref2 = torch.rand_like(ref)
    d2 = depth * 1.3
    pose2 = torch.tensor([[0.1, 0.02, -0.2, 0.01, 0.0, -0.01]]).expand(B, 6)
    photo, geometry = photo_and_geometry_loss(tgt, [ref, ref2], depth, [depth, d2], [pose, pose2],
                                              [pose_inv, -pose2], intrinsics(), min_valid=100)
    n = [normalize_image(x) for x in (tgt, ref, ref2)]
    terms = [pairwise_loss(n[0], n[1], depth, depth, pose, intrinsics(), min_valid=100),
             pairwise_loss(n[1], n[0], depth, depth, pose_inv, intrinsics(), min_valid=100),
             pairwise_loss(n[0], n[2], depth, d2, pose2, intrinsics(), min_valid=100),
             pairwise_loss(n[2], n[0], d2, depth, -pose2, intrinsics(), min_valid=100)]
    torch.testing.assert_close(photo, sum(t[0] for t in terms))
    torch.testing.assert_close(geometry, sum(t[1] for t in terms))
    assert all(t[0] > 0 for t in terms)


def test_pairwise_loss_matches_the_released_formula():
    """Rebuild compute_pairwise_loss from inverse_warp outputs by hand."""
    from integrations.sc_depth.model.geometry import inverse_warp
    tgt, ref, tgt_d, ref_d, pose, _ = smooth_plane_scene()
    tgt, ref = normalize_image(tgt), normalize_image(ref)
    ref_d = ref_d * (1 + 0.1 * torch.rand(ref_d.shape, generator=torch.Generator().manual_seed(6)))
    warped, valid, proj, comp = inverse_warp(ref, tgt_d, ref_d, pose, intrinsics())
    diff = (tgt - warped).abs().clamp(0, 1)
    dd = ((comp - proj).abs() / (comp + proj)).clamp(0, 1)
    auto = (diff.mean(1, True) < (tgt - ref).abs().mean(1, True)).float() * valid
    img = (0.15 * diff + 0.85 * _ssim_by_windows(tgt, warped).float()) * (1 - dd)
    exp_photo = (img * auto).sum() / auto.expand_as(img).sum()
    exp_geo = (dd * auto).sum() / auto.sum()
    photo, geo = pairwise_loss(tgt, ref, tgt_d, ref_d, pose, intrinsics(), min_valid=100)
    torch.testing.assert_close(photo, exp_photo, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(geo, exp_geo)
    assert exp_geo > 0.01


def test_auto_mask_removes_static_frames():
    tgt, _, depth, pose, pose_inv = shift_scene()
    static = tgt.clone()  # the camera did not move but the pose says it did
    kw = dict(K=intrinsics(), min_valid=100)
    photo, _ = photo_and_geometry_loss(tgt, [static], depth, [depth], [pose], [pose_inv], **kw)
    assert photo == 0  # identity error is 0 everywhere: every pixel masked
    photo_no_auto, _ = photo_and_geometry_loss(tgt, [static], depth, [depth], [pose], [pose_inv],
                                               with_auto_mask=False, **kw)
    assert photo_no_auto > 0.05


def test_self_discovered_mask_weights_photo_by_one_minus_ddiff():
    tgt, ref, depth, _, _ = shift_scene()
    pose = torch.tensor([[0.2, 0.0, 0.0, 0.0, 0.0, 0.0]]).expand(B, 6)  # wrong pose: non-zero photo error
    kw = dict(K=intrinsics(), align_corners=True, min_valid=100, with_auto_mask=False)
    p_mask, _ = photo_and_geometry_loss(tgt, [ref], depth, [2 * depth], [pose], [-pose], **kw)
    p_plain, _ = photo_and_geometry_loss(tgt, [ref], depth, [2 * depth], [pose], [-pose], with_mask=False, **kw)
    torch.testing.assert_close(p_mask, p_plain * 2 / 3)  # D_diff = 1/3 on every valid pixel
    p_l1, _ = photo_and_geometry_loss(tgt, [ref], depth, [depth], [pose], [-pose], with_ssim=False, **kw)
    p_ssim, _ = photo_and_geometry_loss(tgt, [ref], depth, [depth], [pose], [-pose], **kw)
    assert p_l1 != p_ssim


def test_normalize_flag_equals_prenormalised_inputs():
    tgt, ref, tgt_d, ref_d, pose, pose_inv = smooth_plane_scene()
    a = photo_and_geometry_loss(tgt, [ref], tgt_d, [ref_d], [pose], [pose_inv], intrinsics())
    b = photo_and_geometry_loss(normalize_image(tgt), [normalize_image(ref)], tgt_d, [ref_d], [pose], [pose_inv],
                                intrinsics(), normalize=False)
    c = photo_and_geometry_loss(tgt, [ref], tgt_d, [ref_d], [pose], [pose_inv], intrinsics(), normalize=False)
    torch.testing.assert_close(a, b)
    assert (a[0] - c[0]).abs() > 1e-4


def test_multiscale_upsamples_coarse_depths_to_full_resolution():
    tgt, ref, tgt_d, ref_d, pose, pose_inv = smooth_plane_scene()
    g = torch.Generator().manual_seed(7)
    coarse_t = tgt_d[..., ::2, ::2] * (1 + 0.2 * torch.rand(B, 1, H // 2, W // 2, generator=g))
    coarse_r = ref_d[..., ::2, ::2] * (1 + 0.2 * torch.rand(B, 1, H // 2, W // 2, generator=g))
    args = (tgt, [ref])
    two = photo_and_geometry_loss(*args, [tgt_d, coarse_t], [[ref_d, coarse_r]], [pose], [pose_inv], intrinsics(),
                                  max_scales=2)
    s0 = photo_and_geometry_loss(*args, tgt_d, [ref_d], [pose], [pose_inv], intrinsics())
    up = lambda x: F.interpolate(x, (H, W), mode="nearest")
    s1 = photo_and_geometry_loss(*args, up(coarse_t), [up(coarse_r)], [pose], [pose_inv], intrinsics())
    torch.testing.assert_close(two[0], s0[0] + s1[0])
    torch.testing.assert_close(two[1], s0[1] + s1[1])
    one = photo_and_geometry_loss(*args, [tgt_d, coarse_t], [[ref_d, coarse_r]], [pose], [pose_inv], intrinsics())
    torch.testing.assert_close(one[0], s0[0])  # max_scales=1 (released default) ignores the coarse scales


# ---------------------------------------------------------------- AugUndo validity

def _random_depth_scene():
    tgt, ref, tgt_d, ref_d, pose, pose_inv = smooth_plane_scene()
    g = torch.Generator().manual_seed(8)
    tgt_d = tgt_d * (1 + 0.05 * torch.rand(tgt_d.shape, generator=g))
    ref_d = ref_d * (1 + 0.05 * torch.rand(ref_d.shape, generator=g))
    valid = torch.ones(B, 1, H, W, dtype=torch.bool)
    valid[:, :, 10:40, 20:50] = False
    return tgt, ref, tgt_d, ref_d, pose, pose_inv, valid


def test_all_valid_mask_equals_no_mask():
    tgt, ref, tgt_d, ref_d, pose, pose_inv, _ = _random_depth_scene()
    ones = torch.ones(B, 1, H, W, dtype=torch.bool)
    args = (tgt, [ref], tgt_d, [ref_d], [pose], [pose_inv], intrinsics())
    for a, b in zip(total_loss(*args)[1].values(), total_loss(*args, ones, ref_valids=[ones])[1].values()):
        torch.testing.assert_close(a, b)


def test_target_depth_inside_invalid_region_does_not_matter():
    """Both directions: tgt <- ref drops the invalid target pixels, ref <- tgt the ref pixels sampling them."""
    tgt, ref, tgt_d, ref_d, pose, pose_inv, valid = _random_depth_scene()
    garbage = torch.where(valid, tgt_d, 0.3 + 40 * torch.rand(tgt_d.shape, generator=torch.Generator().manual_seed(9)))
    args = (tgt, [ref])
    rest = ([ref_d], [pose], [pose_inv], intrinsics())
    clean, t_clean = total_loss(*args, tgt_d, *rest, valid)
    dirty, t_dirty = total_loss(*args, garbage, *rest, valid)
    for k in t_clean:
        torch.testing.assert_close(t_dirty[k], t_clean[k], msg=k)
    _, t_unmasked = total_loss(*args, garbage, *rest)  # without the mask the garbage shows
    assert all((t_unmasked[k] - t_clean[k]).abs() > 1e-3 for k in t_clean)
    # the reverse direction alone also ignores it
    n_t, n_r = normalize_image(tgt), normalize_image(ref)
    rev_clean = pairwise_loss(n_r, n_t, ref_d, tgt_d, pose_inv, intrinsics(), ref_valid=valid)
    rev_dirty = pairwise_loss(n_r, n_t, ref_d, garbage, pose_inv, intrinsics(), ref_valid=valid)
    rev_open = pairwise_loss(n_r, n_t, ref_d, garbage, pose_inv, intrinsics())
    torch.testing.assert_close(rev_dirty, rev_clean)
    assert (rev_open[1] - rev_clean[1]).abs() > 1e-3


def test_ref_depth_inside_invalid_ref_region_does_not_matter():
    tgt, ref, tgt_d, ref_d, pose, pose_inv, valid = _random_depth_scene()
    garbage = torch.where(valid, ref_d, 0.3 + 40 * torch.rand(ref_d.shape, generator=torch.Generator().manual_seed(10)))
    kw = dict(ref_valids=[valid])
    _, clean = total_loss(tgt, [ref], tgt_d, [ref_d], [pose], [pose_inv], intrinsics(), **kw)
    _, dirty = total_loss(tgt, [ref], tgt_d, [garbage], [pose], [pose_inv], intrinsics(), **kw)
    for k in clean:
        torch.testing.assert_close(dirty[k], clean[k], msg=k)


def test_valid_mask_must_be_bool_and_shaped():
    tgt, ref, depth, pose, pose_inv = shift_scene()
    args = (tgt, [ref], depth, [depth], [pose], [pose_inv], intrinsics())
    with pytest.raises(TypeError, match="valid"):
        photo_and_geometry_loss(*args, torch.ones(B, 1, H, W))
    with pytest.raises(ValueError, match="valid"):
        photo_and_geometry_loss(*args, torch.ones(B, 1, H, W - 1, dtype=torch.bool))
    with pytest.raises(ValueError, match="poses"):
        photo_and_geometry_loss(tgt, [ref], depth, [depth], [pose, pose], [pose_inv], intrinsics())
    with pytest.raises(ValueError, match="ref_imgs"):
        photo_and_geometry_loss(tgt, [ref[:, :, :10]], depth, [depth], [pose], [pose_inv], intrinsics())


# ---------------------------------------------------------------- smoothness

def test_smoothness_of_constant_depth_is_zero_and_edge_aware():
    img = torch.rand(1, 3, 16, 24, generator=torch.Generator().manual_seed(11))
    assert smooth_loss(torch.full((1, 1, 16, 24), 3.0), img) < 1e-6
    step = torch.ones(1, 1, 16, 24)
    step[..., 12:] = 4.0
    flat = torch.full((1, 3, 16, 24), 0.5)
    edge = flat.clone()
    edge[..., 12:] = 0.9  # an image edge where the depth jumps
    assert smooth_loss(step, edge) < 0.5 * smooth_loss(step, flat)
    assert smooth_loss(step, flat) > 0.01


def test_smoothness_matches_the_released_formula():
    g = torch.Generator().manual_seed(12)
    depth = 1 + 5 * torch.rand(2, 1, 8, 10, generator=g)
    img = torch.rand(2, 3, 8, 10, generator=g)
    n = (img - 0.45) / 0.225
    d = depth / (depth.mean((2, 3), keepdim=True) + 1e-7)
    ex = ((d[..., :, 1:] - d[..., :, :-1]).abs() * torch.exp(-(n[..., :, 1:] - n[..., :, :-1]).abs().mean(1, True))).mean()
    ey = ((d[..., 1:, :] - d[..., :-1, :]).abs() * torch.exp(-(n[..., 1:, :] - n[..., :-1, :]).abs().mean(1, True))).mean()
    torch.testing.assert_close(smooth_loss(depth, img), ex + ey)
    ref_d, ref_i = 1 + torch.rand(2, 1, 8, 10, generator=g), torch.rand(2, 3, 8, 10, generator=g)
    torch.testing.assert_close(smooth_loss([depth, depth[..., ::2, ::2]], img, [ref_d], [ref_i]),
                               smooth_loss(depth, img) + smooth_loss(ref_d, ref_i))


def test_smoothness_ignores_invalid_pixels():
    g = torch.Generator().manual_seed(13)
    depth, img = 1 + torch.rand(1, 1, 12, 16, generator=g), torch.rand(1, 3, 12, 16, generator=g)
    valid = torch.ones(1, 1, 12, 16, dtype=torch.bool)
    valid[..., 3:7, 4:9] = False
    garbage = torch.where(valid, depth, 100 * torch.rand(depth.shape, generator=g))
    torch.testing.assert_close(smooth_loss(garbage, img, valid=valid), smooth_loss(depth, img, valid=valid))
    torch.testing.assert_close(smooth_loss(depth, img, valid=torch.ones_like(valid)), smooth_loss(depth, img))
    assert (smooth_loss(garbage, img) - smooth_loss(depth, img)).abs() > 0.1


# ---------------------------------------------------------------- total

def test_total_loss_weights_and_gradients():
    tgt, ref, tgt_d, ref_d, pose, pose_inv = smooth_plane_scene()
    tgt_d = tgt_d.clone().requires_grad_(True)
    ref_d = ref_d.clone().requires_grad_(True)
    p = (pose + 0.01).requires_grad_(True)
    pi = (pose_inv - 0.01).requires_grad_(True)
    loss, terms = total_loss(tgt, [ref], tgt_d, [ref_d], [p], [pi], intrinsics())
    assert LossWeights() == LossWeights(photo=1.0, smooth=0.1, geometry=0.5)
    torch.testing.assert_close(loss.detach(), terms["photo"] + 0.1 * terms["smooth"] + 0.5 * terms["geometry"])
    assert set(terms) == {"photo", "smooth", "geometry", "photo_frac", "auto_frac"} and not any(t.requires_grad for t in terms.values())
    loss.backward()
    for name, t in [("tgt_depth", tgt_d), ("ref_depth", ref_d), ("pose", p), ("pose_inv", pi)]:
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0, name
    loss2, _ = total_loss(tgt, [ref], tgt_d, [ref_d], [p], [pi], intrinsics(), weights=LossWeights(2.0, 0.0, 0.0))
    torch.testing.assert_close(loss2.detach(), 2 * terms["photo"])


def test_the_target_from_reference_term_alone_has_a_gradient_through_its_weight():
    """M = 1 - D_diff weights the photometric term and must carry the gradient to the reference depth
    (the geometry term and the reverse direction gave it one anyway, so a detached M passed)."""
    tgt, ref, tgt_d, ref_d, pose, _ = smooth_plane_scene()
    ref_d = ref_d.clone().requires_grad_(True)
    photo, _ = pairwise_loss(normalize_image(tgt), normalize_image(ref), tgt_d, ref_d, pose + 0.01, intrinsics())
    photo.backward()
    assert ref_d.grad.abs().sum() > 0


def test_smoothness_is_normalised_over_the_valid_pixels_alone():
    g = torch.Generator().manual_seed(13)
    depth, img = 1 + torch.rand(1, 1, 12, 16, generator=g), torch.rand(1, 3, 12, 16, generator=g)
    valid = torch.zeros(1, 1, 12, 16, dtype=torch.bool)
    valid[..., :8] = True
    torch.testing.assert_close(smooth_loss(depth, img, valid=valid), smooth_loss(depth[..., :8], img[..., :8]))


def test_photo_frac_counts_the_pixels_that_reach_the_photometric_mean():
    """SSIM's 3x3 window erodes the photometric mask by a pixel at its edges: fewer pixels reach the
    mean than with L1 alone (a photo_frac of the undo validity alone did not see it)."""
    tgt, ref, tgt_d, ref_d, pose, pose_inv, valid = _random_depth_scene()
    args = (tgt, [ref], tgt_d, [ref_d], [pose], [pose_inv], intrinsics(), valid)
    assert total_loss(*args)[1]["photo_frac"] < total_loss(*args, with_ssim=False)[1]["photo_frac"]


def test_the_l1_residual_is_clamped_at_one():
    """The release clamps |I_t - I_ref'| to [0, 1]; the smooth-plane residuals never reach 1."""
    from integrations.sc_depth.model.geometry import inverse_warp

    tgt, ref, depth, pose, _ = shift_scene()
    n_t, n_r = normalize_image(tgt), normalize_image(ref)
    photo, _ = pairwise_loss(n_t, n_r, depth, depth, 3 * pose, intrinsics(), with_ssim=False, with_mask=False,
                             with_auto_mask=False, min_valid=100, align_corners=True)
    warped, v, _, _ = inverse_warp(n_r, depth, depth, 3 * pose, intrinsics(), align_corners=True)
    assert ((n_t - warped).abs() * v > 1).any()
    torch.testing.assert_close(photo, ((n_t - warped).abs().clamp(max=1) * v).sum() / v.expand_as(warped).sum())
