"""Tests of integrations.sc_depth.model.geometry: pose_vec2mat / euler2mat and inverse_warp (SC-Depth's inverse_warp2)."""
from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from integrations.sc_depth.model.geometry import euler2mat, inverse_warp, pixel2cam, pose_vec2mat

H, W = 32, 96
FX, FY, CX, CY = 80.0, 78.0, 47.3, 15.6


def intrinsics(b: int = 1, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    K = torch.tensor([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]], dtype=dtype)
    return K.expand(b, 3, 3).clone()


# ---------------------------------------------------------------- rotations

def _hand_rotation(rx: float, ry: float, rz: float) -> torch.Tensor:
    """Rx @ Ry @ Rz built entry by entry with math (independent of the implementation)."""
    def mm(a, b):
        return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    c, s = math.cos, math.sin
    Rx = [[1, 0, 0], [0, c(rx), -s(rx)], [0, s(rx), c(rx)]]
    Ry = [[c(ry), 0, s(ry)], [0, 1, 0], [-s(ry), 0, c(ry)]]
    Rz = [[c(rz), -s(rz), 0], [s(rz), c(rz), 0], [0, 0, 1]]
    return torch.tensor(mm(mm(Rx, Ry), Rz), dtype=torch.float64)


def test_euler2mat_matches_hand_built_rx_ry_rz():
    g = torch.Generator().manual_seed(0)
    angles = (torch.rand(6, 3, generator=g, dtype=torch.float64) - 0.5) * 2.0
    R = euler2mat(angles)
    for k in range(6):
        expected = _hand_rotation(*angles[k].tolist())
        torch.testing.assert_close(R[k], expected, rtol=0, atol=1e-12)
    # the order matters: Rz @ Ry @ Rx is a different matrix for generic angles
    rx, ry, rz = angles[0].tolist()
    other = _hand_rotation(0, 0, rz) @ _hand_rotation(0, ry, 0) @ _hand_rotation(rx, 0, 0)
    assert (R[0] - other).abs().max() > 1e-2


def test_rotation_is_orthonormal_with_unit_determinant():
    angles = (torch.rand(16, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64) - 0.5) * 6.0
    R = euler2mat(angles)
    eye = torch.eye(3, dtype=torch.float64).expand(16, 3, 3)
    torch.testing.assert_close(R @ R.transpose(1, 2), eye, rtol=0, atol=1e-12)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(16, dtype=torch.float64), rtol=0, atol=1e-12)


def test_small_rotation_is_right_handed_about_each_axis():
    e = 1e-4
    R = euler2mat(torch.tensor([[0.0, 0.0, e]], dtype=torch.float64))[0]
    assert R[1, 0] == pytest.approx(e, rel=1e-6) and R[0, 1] == pytest.approx(-e, rel=1e-6)  # z: x -> y
    R = euler2mat(torch.tensor([[e, 0.0, 0.0]], dtype=torch.float64))[0]
    assert R[2, 1] == pytest.approx(e, rel=1e-6)  # x: y -> z
    R = euler2mat(torch.tensor([[0.0, e, 0.0]], dtype=torch.float64))[0]
    assert R[0, 2] == pytest.approx(e, rel=1e-6)  # y: z -> x


def test_pose_vec2mat_layout():
    vec = torch.tensor([[0.5, -0.25, 2.0, 0.1, -0.2, 0.3]], dtype=torch.float64)
    T = pose_vec2mat(vec)
    assert T.shape == (1, 3, 4)
    torch.testing.assert_close(T[0, :, 3], vec[0, :3])
    torch.testing.assert_close(T[0, :, :3], _hand_rotation(0.1, -0.2, 0.3), rtol=0, atol=1e-12)
    torch.testing.assert_close(pose_vec2mat(torch.zeros(2, 6))[:, :, :3], torch.eye(3).expand(2, 3, 3))


def test_pose_vec2mat_rejects_wrong_shape():
    with pytest.raises(ValueError, match="vec"):
        pose_vec2mat(torch.zeros(2, 5))


def test_pose_gradients_flow_through_rotation():
    vec = torch.tensor([[0.1, 0.2, 0.3, 0.05, -0.04, 0.03]], requires_grad=True)
    pose_vec2mat(vec).sum().backward()
    assert torch.isfinite(vec.grad).all() and (vec.grad[0, 3:].abs() > 0).all()


# ---------------------------------------------------------------- inverse_warp vs the release's math

def _release_inverse_warp2(img, depth, ref_depth, pose, K, padding_mode="zeros"):
    """The math of SC-SfMLearner-Release ``inverse_warp2`` written out independently (in-place masking included)."""
    b, _, h, w = img.shape
    i_range = torch.arange(0, h, dtype=depth.dtype).view(1, h, 1).expand(1, h, w)
    j_range = torch.arange(0, w, dtype=depth.dtype).view(1, 1, w).expand(1, h, w)
    pixel_coords = torch.stack((j_range, i_range, torch.ones(1, h, w, dtype=depth.dtype)), dim=1)
    flat = pixel_coords.expand(b, 3, h, w).reshape(b, 3, -1)
    cam = (K.inverse() @ flat).reshape(b, 3, h, w) * depth
    t = pose[:, :3].unsqueeze(-1)
    x, y, z = pose[:, 3], pose[:, 4], pose[:, 5]  # the release's euler2mat, in the input dtype
    o, i = torch.zeros_like(x), torch.ones_like(x)
    zmat = torch.stack([z.cos(), -z.sin(), o, z.sin(), z.cos(), o, o, o, i], 1).reshape(b, 3, 3)
    ymat = torch.stack([y.cos(), o, y.sin(), o, i, o, -y.sin(), o, y.cos()], 1).reshape(b, 3, 3)
    xmat = torch.stack([i, o, o, o, x.cos(), -x.sin(), o, x.sin(), x.cos()], 1).reshape(b, 3, 3)
    P = K @ torch.cat([xmat @ ymat @ zmat, t], dim=2)
    pc = P[:, :, :3] @ cam.reshape(b, 3, -1) + P[:, :, 3:]
    X, Y, Z = pc[:, 0], pc[:, 1], pc[:, 2].clamp(min=1e-3)
    Xn = 2 * (X / Z) / (w - 1) - 1
    Yn = 2 * (Y / Z) / (h - 1) - 1
    if padding_mode == "zeros":
        Xn[((Xn > 1) + (Xn < -1)).detach()] = 2
        Yn[((Yn > 1) + (Yn < -1)).detach()] = 2
    grid = torch.stack([Xn, Yn], dim=2).reshape(b, h, w, 2)
    warped = F.grid_sample(img, grid, padding_mode=padding_mode, align_corners=False)
    valid = (grid.abs().max(dim=-1)[0] <= 1).unsqueeze(1).float()
    projected = F.grid_sample(ref_depth, grid, padding_mode=padding_mode, align_corners=False)
    return warped, valid.to(img.dtype), projected, Z.reshape(b, 1, h, w)


@pytest.mark.parametrize("padding_mode", ["zeros", "border"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_inverse_warp_equals_release_inverse_warp2(padding_mode, dtype):
    g = torch.Generator().manual_seed(3)
    b = 2
    img = torch.rand(b, 3, H, W, generator=g, dtype=dtype)
    depth = 2.0 + 8.0 * torch.rand(b, 1, H, W, generator=g, dtype=dtype)
    ref_depth = 2.0 + 8.0 * torch.rand(b, 1, H, W, generator=g, dtype=dtype)
    pose = torch.tensor([[0.3, -0.1, 0.5, 0.02, -0.03, 0.01], [-0.4, 0.05, -0.8, -0.01, 0.04, -0.02]], dtype=dtype)
    K = intrinsics(b, dtype)
    ours = inverse_warp(img, depth, ref_depth, pose, K, padding_mode)
    ref = _release_inverse_warp2(img, depth, ref_depth, pose, K, padding_mode)
    tol = dict(rtol=1e-6, atol=1e-6) if dtype == torch.float32 else dict(rtol=1e-10, atol=1e-10)
    for name, a, e in zip(["warped", "valid", "projected", "computed"], ours, ref):
        assert a.shape == e.shape and a.dtype == dtype, name
        torch.testing.assert_close(a, e, **tol, msg=name)
    assert 0.2 < ours[1].mean() < 0.95  # the pose moves part of the view out: the test covers both cases


# ---------------------------------------------------------------- analytic cases

def _ramp(b: int = 1, dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, tuple[float, float, float]]:
    a, bb, c = 0.01, -0.02, 0.3
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
    img = (a * u + bb * v + c).expand(b, 3, H, W).clone()
    return img, (a, bb, c)


def test_identity_pose_exact_with_align_corners():
    img = torch.rand(2, 3, H, W, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    depth = torch.full((2, 1, H, W), 5.0, dtype=torch.float64)
    warped, valid, proj, comp = inverse_warp(img, depth, depth * 2, torch.zeros(2, 6, dtype=torch.float64),
                                             intrinsics(2, torch.float64), align_corners=True)
    torch.testing.assert_close(warped, img, rtol=0, atol=1e-9)
    assert valid.bool().all()
    torch.testing.assert_close(comp, depth)
    torch.testing.assert_close(proj, depth * 2)


def test_identity_pose_faithful_mode_has_the_half_pixel_shift():
    """As released, pixel u is sampled at u W/(W-1) - 1/2: a ramp shows it exactly in the interior."""
    img, (a, bb, c) = _ramp()
    depth = torch.full((1, 1, H, W), 5.0, dtype=torch.float64)
    warped, valid, _, _ = inverse_warp(img, depth, depth, torch.zeros(1, 6, dtype=torch.float64),
                                       intrinsics(1, torch.float64))
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    expected = a * (u * W / (W - 1) - 0.5) + bb * (v * H / (H - 1) - 0.5) + c
    torch.testing.assert_close(warped[0, 0, 1:-1, 1:-1], expected[1:-1, 1:-1], rtol=0, atol=1e-9)
    assert valid.bool().all()  # every pixel counts as valid ...
    assert (warped[0, 0, 0, 0] - img[0, 0, 0, 0]).abs() > 0.05  # ... although the corner blends with padding
    noise = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    w_noise = inverse_warp(noise, depth, depth, torch.zeros(1, 6, dtype=torch.float64), intrinsics(1, torch.float64))[0]
    assert (w_noise - noise)[..., 2:-2, 2:-2].abs().max() > 1e-2  # not the identity


@pytest.mark.parametrize("align_corners", [True, False])
def test_translation_on_fronto_parallel_plane_matches_analytic_warp(align_corners):
    z0, tx, tz = 6.0, 0.4, -0.9
    img, (a, bb, c) = _ramp()
    depth = torch.full((1, 1, H, W), z0, dtype=torch.float64)
    ref_depth = torch.full((1, 1, H, W), z0 + tz, dtype=torch.float64)
    pose = torch.tensor([[tx, 0.0, tz, 0.0, 0.0, 0.0]], dtype=torch.float64)
    warped, valid, proj, comp = inverse_warp(img, depth, ref_depth, pose, intrinsics(1, torch.float64),
                                             align_corners=align_corners)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    X, Y = (u - CX) * z0 / FX, (v - CY) * z0 / FY
    u_ref = FX * (X + tx) / (z0 + tz) + CX
    v_ref = FY * Y / (z0 + tz) + CY
    torch.testing.assert_close(comp[0, 0], torch.full((H, W), z0 + tz, dtype=torch.float64))
    exp_valid = (u_ref >= 0) & (u_ref <= W - 1) & (v_ref >= 0) & (v_ref <= H - 1)
    assert torch.equal(valid[0, 0].bool(), exp_valid) and 0.3 < exp_valid.double().mean() < 0.9
    if align_corners:
        su, sv = u_ref, v_ref
    else:  # the release's sampling position
        su, sv = u_ref * W / (W - 1) - 0.5, v_ref * H / (H - 1) - 0.5
    inside = (su >= 0) & (su <= W - 1) & (sv >= 0) & (sv <= H - 1)
    expected = a * su + bb * sv + c
    torch.testing.assert_close(warped[0, 0][inside], expected[inside], rtol=0, atol=1e-9)
    torch.testing.assert_close(proj[0, 0][inside], torch.full_like(expected[inside], z0 + tz))
    assert (warped[0][:, ~exp_valid] == 0).all()  # zeros padding: out of view samples nothing


def test_pure_rotation_warp_does_not_depend_on_depth():
    img = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    pose = torch.tensor([[0.0, 0.0, 0.0, 0.01, -0.02, 0.015]], dtype=torch.float64)
    K = intrinsics(1, torch.float64)
    d1 = torch.full((1, 1, H, W), 3.0, dtype=torch.float64)
    d2 = 1.0 + 20.0 * torch.rand(1, 1, H, W, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    w1, v1, _, c1 = inverse_warp(img, d1, d1, pose, K)
    w2, v2, _, c2 = inverse_warp(img, d2, d2, pose, K)
    torch.testing.assert_close(w1, w2, rtol=0, atol=1e-9)
    assert torch.equal(v1, v2)
    torch.testing.assert_close(c2 / d2, c1 / d1)  # computed depth scales with the depth


def test_border_padding_repeats_edges_instead_of_zeros():
    img = 0.5 + 0.5 * torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(8))
    depth = torch.full((1, 1, H, W), 4.0)
    pose = torch.tensor([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    wz, vz, _, _ = inverse_warp(img, depth, depth, pose, intrinsics())
    wb, vb, _, _ = inverse_warp(img, depth, depth, pose, intrinsics(), "border")
    out = ~vz[0, 0].bool()
    assert out.any() and torch.equal(vz, vb)
    assert (wz[0][:, out] == 0).all() and (wb[0][:, out] >= 0.5).all()


def test_src_valid_marks_pixels_that_sample_invalid_source():
    d = 5  # integer shift: u_ref = u + d
    z0 = 4.0
    img = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    depth = torch.full((1, 1, H, W), z0, dtype=torch.float64)
    pose = torch.tensor([[d * z0 / FX, 0.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    src_valid = torch.ones(1, 1, H, W, dtype=torch.bool)
    src_valid[..., 30:50] = False
    K = intrinsics(1, torch.float64)
    base = inverse_warp(img, depth, depth, pose, K, align_corners=True)
    same = inverse_warp(img, depth, depth, pose, K, align_corners=True, src_valid=torch.ones_like(src_valid))
    for a, e in zip(same, base):
        assert torch.equal(a, e)
    _, valid, _, _ = inverse_warp(img, depth, depth, pose, K, align_corners=True, src_valid=src_valid)
    u = torch.arange(W)
    expected = (u + d <= W - 1) & ~((u + d >= 30) & (u + d < 50))
    assert torch.equal(valid[0, 0].bool(), expected.expand(H, W))


def test_warp_gradients_reach_depth_and_pose():
    img = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(10))
    depth = torch.full((1, 1, H, W), 5.0, requires_grad=True)
    pose = torch.tensor([[0.1, 0.0, 0.2, 0.0, 0.01, 0.0]], requires_grad=True)
    warped, valid, proj, comp = inverse_warp(img, depth, depth.detach() + 0.2, pose, intrinsics())
    (warped.sum() + comp.sum()).backward()
    assert torch.isfinite(depth.grad).all() and depth.grad.abs().sum() > 0
    assert torch.isfinite(pose.grad).all() and (pose.grad.abs() > 0).all()


def test_pixel2cam_backprojects_with_depth():
    depth = torch.full((1, 1, H, W), 2.0, dtype=torch.float64)
    cam = pixel2cam(depth, torch.linalg.inv(intrinsics(1, torch.float64)))
    assert cam.shape == (1, 3, H, W)
    assert cam[0, 0, 3, 10].item() == pytest.approx((10 - CX) * 2.0 / FX)
    assert cam[0, 1, 3, 10].item() == pytest.approx((3 - CY) * 2.0 / FY)
    assert torch.all(cam[0, 2] == 2.0)


@pytest.mark.parametrize("bad", ["depth", "ref_depth", "pose", "K"])
def test_inverse_warp_names_the_bad_input(bad):
    args = dict(img=torch.rand(1, 3, H, W), depth=torch.ones(1, 1, H, W), ref_depth=torch.ones(1, 1, H, W),
                pose=torch.zeros(1, 6), K=intrinsics())
    args[bad] = torch.zeros(2, 2)
    with pytest.raises(ValueError, match=f"`{bad}`"):
        inverse_warp(**args)
    with pytest.raises(ValueError, match="padding_mode"):
        inverse_warp(torch.rand(1, 3, H, W), torch.ones(1, 1, H, W), torch.ones(1, 1, H, W), torch.zeros(1, 6),
                     intrinsics(), "reflection")


def test_src_valid_near_the_border_follows_the_half_pixel_convention():
    """The band of the test above sits at the centre, where align_corners makes no difference; near
    the border a sample_validity with align_corners hard-coded to False marks other pixels."""
    d, z0 = 5, 4.0
    img = torch.rand(1, 3, H, W, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    depth = torch.full((1, 1, H, W), z0, dtype=torch.float64)
    pose = torch.tensor([[d * z0 / FX, 0.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    src_valid = torch.ones(1, 1, H, W, dtype=torch.bool)
    src_valid[..., 80:90] = False
    _, valid, _, _ = inverse_warp(img, depth, depth, pose, intrinsics(1, torch.float64), align_corners=True,
                                  src_valid=src_valid)
    u = torch.arange(W)
    expected = (u + d <= W - 1) & ~((u + d >= 80) & (u + d < 90))
    assert torch.equal(valid[0, 0].bool(), expected.expand(H, W))
