"""Tests of integrations/sc_depth/metrics.py and plots.py: hand-computed depth errors, KITTI drift on
trajectories with known drift, alignment, pose files, pose chaining, plots."""

from __future__ import annotations

import doctest
import math
from pathlib import Path

import numpy as np
import pytest

from integrations.sc_depth import metrics as M
from integrations.sc_depth.metrics import (
    align_trajectory,
    chain_relative_poses,
    depth_metrics,
    odometry_metrics,
    read_kitti_poses,
    relative_poses,
    umeyama,
    write_kitti_poses,
)


# ----------------------------------------------------------------------------------------------- helpers
def rot(axis: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def pose(r: np.ndarray = np.eye(3), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = r, t
    return out


def straight(n: int, step: float = 1.0) -> np.ndarray:
    """n poses along +z, identity rotation, ``step`` metres apart."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = step * np.arange(n)
    return poses


def curvy(n: int = 1000, seed: int = 0) -> np.ndarray:
    """A 3-D driving-like path: 1 m forward steps, smoothly varying yaw and a little pitch."""
    rng = np.random.default_rng(seed)
    yaw = 2.0 * np.sin(np.arange(n - 1) / 40.0) + rng.normal(0, 0.2, n - 1)
    pitch = 0.3 * np.sin(np.arange(n - 1) / 25.0)
    rel = np.stack([pose(rot("y", a) @ rot("x", b), (0.0, 0.0, 1.0)) for a, b in zip(yaw, pitch)])
    return chain_relative_poses(rel)


def devkit_segments(n: int, lengths, step: int = 10, ds: float = 1.0):
    """(first, last, length) of a straight path with ``ds`` spacing, counted the devkit way, by hand."""
    out = []
    for first in range(0, n, step):
        for length in lengths:
            last = first + int(math.floor(length / ds + 1e-9)) + 1  # first frame strictly beyond the length
            if last < n:
                out.append((first, last, length))
    return out


def devkit_loop(gt: np.ndarray, pred: np.ndarray, lengths, step: int = 10) -> tuple[float, float, int]:
    """A literal port of evaluate_odometry.cpp calcSequenceErrors (linear scans, generic inverses)."""
    dist = [0.0]
    for i in range(1, len(gt)):
        dist.append(dist[-1] + float(np.linalg.norm(gt[i, :3, 3] - gt[i - 1, :3, 3])))
    t_errs, r_errs = [], []
    for first in range(0, len(gt), step):
        for length in lengths:
            last = next((i for i in range(first, len(dist)) if dist[i] > dist[first] + length), -1)
            if last == -1:
                continue
            d_gt = np.linalg.inv(gt[first]) @ gt[last]
            d_res = np.linalg.inv(pred[first]) @ pred[last]
            err = np.linalg.inv(d_res) @ d_gt
            r_errs.append(math.acos(max(min(0.5 * (np.trace(err[:3, :3]) - 1.0), 1.0), -1.0)) / length)
            t_errs.append(float(np.linalg.norm(err[:3, 3])) / length)
    return 100.0 * float(np.mean(t_errs)), float(np.mean(r_errs)) * 180.0 / math.pi * 100.0, len(t_errs)


# ----------------------------------------------------------------------------------------------- depth
def test_depth_hand_computed_2x2():
    gt = np.array([[1.0, 2.0], [3.0, 0.0]])  # the 0 is "no ground truth"
    pred = np.array([[2.0, 2.0], [2.0, 5.0]])  # valid preds 2, 2, 2; medians 2 and 2 -> ratio 1
    expected = {
        "abs_rel": (1 / 1 + 0 + 1 / 3) / 3,
        "sq_rel": (1 / 1 + 0 + 1 / 3) / 3,
        "rmse": math.sqrt(2 / 3),
        "rmse_log": math.sqrt((math.log(2) ** 2 + math.log(2 / 3) ** 2) / 3),
        "a1": 1 / 3,  # ratios 2, 1, 1.5
        "a2": 2 / 3,  # 1.5 < 1.5625
        "a3": 2 / 3,  # 2 > 1.953125
        "mae": 2 / 3,
        "imae": 1000 * (0.5 + 0 + (0.5 - 1 / 3)) / 3,
        "irmse": 1000 * math.sqrt((0.25 + 0 + (1 / 6) ** 2) / 3),
    }
    for scaling in (True, False):
        m = depth_metrics(gt, pred, median_scaling=scaling)
        for key, value in expected.items():
            assert m[key] == pytest.approx(value, rel=1e-12), (key, scaling)
        assert m["scale"] == pytest.approx(1.0) and m["n_images"] == 1 and m["n_skipped"] == 0


def test_depth_thresholds_and_squared_error_apart():
    """Ratios 1.1, 1.4, 1.8, 2.5 fall one into each band of 1.25, 1.25^2, 1.25^3, so a mixed-up
    threshold changes a1/a2/a3; errors of 1, 4, 8 and 15 m make sq_rel differ from abs_rel."""
    m = depth_metrics(np.array([[10.0, 10.0, 10.0, 10.0]]), np.array([[11.0, 14.0, 18.0, 25.0]]), median_scaling=False)
    assert (m["a1"], m["a2"], m["a3"]) == (0.25, 0.5, 0.75)
    assert m["abs_rel"] == pytest.approx(0.7, rel=1e-12)
    assert m["sq_rel"] == pytest.approx((1 + 16 + 64 + 225) / 10 / 4, rel=1e-12)  # 7.65
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 16 + 64 + 225) / 4), rel=1e-12)


def test_depth_inverse_units_are_per_km():
    m = depth_metrics(np.array([[10.0]]), np.array([[20.0]]), median_scaling=False)
    assert m["imae"] == pytest.approx(50.0)  # |1/20 - 1/10| 1/m = 0.05 1/m = 50 1/km
    assert m["irmse"] == pytest.approx(50.0)


def test_depth_perfect_prediction():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 70.0, (3, 8, 10))
    gt[:, :2] = 0.0
    m = depth_metrics(gt, gt.copy())
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "mae", "imae", "irmse"):
        assert m[key] == pytest.approx(0.0, abs=1e-9), key
    assert m["a1"] == m["a2"] == m["a3"] == 1.0
    assert m["n_images"] == 3


def test_depth_median_scaling_invariance():
    rng = np.random.default_rng(1)
    gt = rng.uniform(2.0, 60.0, (4, 6, 9))
    pred = gt * rng.uniform(0.7, 1.4, gt.shape) * 0.05  # noisy and at a wrong scale
    m1, m7 = depth_metrics(gt, pred), depth_metrics(gt, 7.0 * pred)
    for key in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "mae", "imae", "irmse"):
        assert m7[key] == pytest.approx(m1[key], rel=1e-9), key
    assert m7["scale"] == pytest.approx(m1["scale"] / 7.0)
    assert m1["abs_rel"] > 0.05  # the noise is really there
    unscaled = depth_metrics(gt, pred, median_scaling=False)
    assert unscaled["abs_rel"] > 0.9 and unscaled["scale"] == 1.0


def test_depth_scale_then_clamp():
    gt = np.array([[10.0, 20.0, 30.0]])
    pred = np.array([[1.0, 2.0, 100.0]])  # ratio 20 / 2 = 10 -> 10, 20, 1000 -> clamped to 80
    m = depth_metrics(gt, pred, max_depth=80.0)
    assert m["abs_rel"] == pytest.approx((50.0 / 30.0) / 3)
    assert m["scale"] == pytest.approx(10.0)
    low = depth_metrics(np.array([[10.0, 20.0]]), np.array([[-5.0, 20.0]]), median_scaling=False, min_depth=0.5)
    assert low["abs_rel"] == pytest.approx((9.5 / 10.0) / 2)  # -5 clamped to min_depth 0.5


def test_depth_range_mask():
    gt = np.array([[0.05, 10.0, 90.0]])
    pred = np.array([[50.0, 10.0, 1.0]])
    m = depth_metrics(gt, pred, min_depth=0.1, max_depth=80.0, median_scaling=False)
    assert m["abs_rel"] == 0.0  # only the 10 m pixel is inside (0.1, 80)


def test_float32_ground_truth_at_a_bound_is_outside_it():
    """float32(1e-3) = 1.00000005e-3 is the bound as stored, not inside it (the release compares in the
    ground truth's float32; it was counted, abs_rel 333 here)."""
    gt, pred = np.float32([[1e-3, 2.0, 3.0]]), np.float32([[1.0, 2.0, 3.0]])
    assert depth_metrics(gt, pred, median_scaling=False)["abs_rel"] == 0.0
    assert depth_metrics([gt], [pred], median_scaling=False)["abs_rel"] == 0.0
    assert depth_metrics(np.float64([[1e-3, 2.0, 3.0]]), pred, median_scaling=False)["abs_rel"] == 0.0  # 1e-3: out
    assert depth_metrics(gt.astype(np.float64), pred, median_scaling=False)["abs_rel"] > 300  # 1.00000005e-3: in


def test_depth_garg_crop_mask():
    h = w = 100  # crop rows [40, 99), cols [3, 96)
    gt = np.full((h, w), 10.0)
    outside = gt.copy()
    for i, j in [(0, 0), (39, 50), (99, 50), (60, 2), (60, 96)]:
        outside[i, j] = 20.0
    assert depth_metrics(gt, outside, garg_crop=True, median_scaling=False)["abs_rel"] == 0.0
    assert depth_metrics(gt, outside, garg_crop=False, median_scaling=False)["abs_rel"] > 0.0
    for i, j in [(40, 3), (98, 95)]:  # corners just inside
        inside = gt.copy()
        inside[i, j] = 20.0
        n_crop = (99 - 40) * (96 - 3)
        m = depth_metrics(gt, inside, garg_crop=True, median_scaling=False)
        assert m["abs_rel"] == pytest.approx(1.0 / n_crop), (i, j)


def test_depth_skips_images_without_gt_and_averages_per_image():
    gt = np.stack([np.full((2, 2), 10.0), np.zeros((2, 2)), np.full((2, 2), 10.0)])
    pred = np.stack([np.full((2, 2), 10.0), np.ones((2, 2)), np.array([[10.0, 10.0], [10.0, 30.0]])])
    m = depth_metrics(gt, pred, median_scaling=False)
    assert m["n_images"] == 2 and m["n_skipped"] == 1
    assert m["abs_rel"] == pytest.approx((0.0 + 0.5) / 2)  # image means averaged, not pixels pooled
    assert m["rmse"] == pytest.approx((0.0 + 10.0) / 2)


def test_depth_over_images_of_different_sizes_is_per_image_over_all_of_them():
    """Sequences with other GT sizes: the ratios' median and std are over every image, not merged per size."""
    rng = np.random.default_rng(0)
    a_gt, b_gt = rng.uniform(1, 50, (3, 4, 6)), rng.uniform(1, 50, (2, 5, 8))
    a_pred = a_gt * rng.uniform(0.5, 2.0, (3, 1, 1)) * rng.uniform(0.9, 1.1, a_gt.shape)
    b_pred = b_gt * rng.uniform(0.5, 2.0, (2, 1, 1)) * rng.uniform(0.9, 1.1, b_gt.shape)
    m = depth_metrics([a_gt, b_gt], [a_pred, b_pred], garg_crop=True)
    each = [depth_metrics(g, p, garg_crop=True) for g, p in [*zip(a_gt, a_pred), *zip(b_gt, b_pred)]]
    assert m["n_images"] == 5 and m["n_skipped"] == 0
    for k in ("abs_rel", "rmse", "a1", "irmse"):
        assert m[k] == pytest.approx(np.mean([e[k] for e in each]), rel=1e-12)
    ratios = [e["scale"] for e in each]
    assert m["scale"] == pytest.approx(np.median(ratios)) and m["scale_std"] == pytest.approx(np.std(ratios))
    assert m["scale_std_rel"] == pytest.approx(np.std(np.array(ratios) / np.median(ratios)))  # the release's "std"
    assert depth_metrics([a_gt], [a_pred]) == depth_metrics(a_gt, a_pred)
    from integrations.sc_depth.evaluate import _depth

    assert _depth([a_gt, b_gt], [a_pred, b_pred], True) == m  # eval's metrics.json
    with pytest.raises(ValueError, match="both be lists"):
        depth_metrics([a_gt], a_pred)
    nested = [[2.0, 4.0], [8.0, 0.0]]  # nested lists of numbers are still one array, as before
    predicted = [[6.0, 12.0], [24.0, 1.0]]
    assert depth_metrics(nested, predicted) == depth_metrics(np.array(nested), np.array(predicted))


@pytest.mark.parametrize(
    "gt, pred, match",
    [
        (np.ones((2, 3)), np.ones((3, 2)), "same shape"),
        (np.ones((1, 1, 2, 2)), np.ones((1, 1, 2, 2)), r"\(N, H, W\)"),
        (np.array([[1.0, np.nan]]), np.ones((1, 2)), "gt contains NaN"),
        (np.ones((1, 2)), np.array([[1.0, np.inf]]), "pred contains"),
        (np.zeros((2, 3, 3)), np.ones((2, 3, 3)), "no image has a valid gt pixel"),
        (np.zeros((0, 3, 3)), np.ones((0, 3, 3)), r"no image has a valid gt pixel .*\(0 images\)"),
        (np.ones((1, 2)), -np.ones((1, 2)), "median"),
    ],
)
def test_depth_errors(gt, pred, match):
    with pytest.raises(ValueError, match=match):
        depth_metrics(gt, pred)


def test_depth_bad_range():
    with pytest.raises(ValueError, match="min_depth"):
        depth_metrics(np.ones((2, 2)), np.ones((2, 2)), min_depth=5.0, max_depth=1.0)


# ----------------------------------------------------------------------------------------------- odometry
@pytest.mark.parametrize("align", ["scale", "7dof", "6dof", "none"])
def test_odometry_perfect_prediction(align):
    gt = curvy()
    m = odometry_metrics(gt, gt.copy(), align=align)
    for key in ("t_rel", "r_rel", "ate", "rpe_t", "rpe_r", "rpe_t_mean", "rpe_r_mean"):
        assert m[key] == pytest.approx(0.0, abs=1e-5), key
    assert m["scale"] == pytest.approx(1.0)
    assert m["n_segments"] > 100


def test_odometry_perfect_prediction_through_float32_steps_scores_no_drift():
    # A pose network's steps are float32: their rotations are orthonormal to ~1e-7 only. The rigid
    # shortcut inverse [R^T, -R^T t] and the arccos of the trace turned that rounding into 0.5 deg /
    # 100 m of r_rel and 0.1 deg of rpe_r for a prediction equal to the ground truth.
    gt = curvy(500, seed=1)
    rel32 = relative_poses(gt).astype(np.float32).astype(np.float64)
    pred = chain_relative_poses(rel32)
    assert np.abs(pred[-1, :3, :3].T @ pred[-1, :3, :3] - np.eye(3)).max() > 1e-8  # not orthonormal
    m = odometry_metrics(gt, pred, lengths=(50, 100, 200), align="none")
    assert m["r_rel"] < 1e-3 and m["rpe_r"] < 1e-4 and m["rpe_r_mean"] < 1e-4
    assert m["t_rel"] < 1e-3


@pytest.mark.parametrize("angle", [1e-7, 1e-4, 0.3, 2.0, 3.1])
def test_rotation_angle_is_accurate_near_zero_and_pi(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    r = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k  # Rodrigues
    assert M._rotation_angle(pose(r)[None])[0] == pytest.approx(angle, rel=1e-9)


def test_odometry_matches_literal_devkit_loop():
    gt = curvy(600, seed=3)
    rng = np.random.default_rng(4)
    rel = relative_poses(gt)
    for r in rel:  # perturb every step: rotation noise and a 5 % noisy length
        r[:3, :3] = r[:3, :3] @ rot("y", rng.normal(0, 0.3)) @ rot("z", rng.normal(0, 0.1))
        r[:3, 3] *= rng.uniform(0.95, 1.05)
    pred = chain_relative_poses(rel)
    lengths = (50, 100, 150, 200)
    t_ref, r_ref, n_ref = devkit_loop(gt, pred, lengths)
    m = odometry_metrics(gt, pred, lengths=lengths, align="none")
    assert m["n_segments"] == n_ref
    assert m["t_rel"] == pytest.approx(t_ref, rel=1e-9)
    assert m["r_rel"] == pytest.approx(r_ref, rel=1e-7)
    assert m["t_rel"] > 1.0 and m["r_rel"] > 1.0


def test_odometry_scaled_trajectory():
    gt = curvy()
    pred = gt.copy()
    pred[:, :3, 3] *= 3.0
    aligned = odometry_metrics(gt, pred, align="scale")
    assert aligned["t_rel"] == pytest.approx(0.0, abs=1e-6)
    assert aligned["ate"] == pytest.approx(0.0, abs=1e-6)
    assert aligned["scale"] == pytest.approx(1.0 / 3.0)
    raw = odometry_metrics(gt, pred, align="none")
    # error = 2 x the gt chord of each segment (the predicted one is 3x as long), over the nominal length
    assert raw["t_rel"] == pytest.approx(devkit_loop(gt, pred, (100, 200, 300, 400, 500, 600, 700, 800))[0])
    assert raw["t_rel"] > 100.0
    assert raw["r_rel"] == pytest.approx(0.0, abs=1e-5)  # rotations are untouched


def test_odometry_constant_translation_drift():
    n = 1001
    gt, pred = straight(n, 1.0), straight(n, 1.02)  # 2 % longer every step
    m = odometry_metrics(gt, pred, align="none")
    segs = devkit_segments(n, (100, 200, 300, 400, 500, 600, 700, 800))
    # a segment of nominal length L spans L + 1 one-metre steps, each 0.02 m too long; divided by L
    expected = 100.0 * np.mean([0.02 * (last - first) / length for first, last, length in segs])
    assert m["n_segments"] == len(segs)
    assert m["t_rel"] == pytest.approx(expected, rel=1e-9)
    assert m["t_rel"] == pytest.approx(2.0, abs=0.03)
    assert m["rpe_t"] == pytest.approx(0.02) and m["rpe_t_mean"] == pytest.approx(0.02)
    assert m["ate"] == pytest.approx(0.02 * math.sqrt(np.mean(np.arange(n) ** 2.0)))
    assert m["r_rel"] == pytest.approx(0.0, abs=1e-9)
    assert odometry_metrics(gt, pred, align="scale")["t_rel"] == pytest.approx(0.0, abs=1e-9)


def test_odometry_constant_yaw_drift():
    n, theta = 1001, 0.1  # degrees of spurious yaw per metre
    step = pose(rot("y", theta), (0.0, 0.0, 1.0))
    pred = chain_relative_poses(np.tile(step, (n - 1, 1, 1)))
    gt = straight(n)
    lengths = (10, 20, 30, 40, 50, 60, 70, 80)
    segs = devkit_segments(n, lengths)
    expected = np.mean([theta * (last - first) / length for first, last, length in segs]) * 100.0
    for align in ("none", "scale"):
        m = odometry_metrics(gt, pred, lengths=lengths, align=align)
        assert m["r_rel"] == pytest.approx(expected, rel=1e-7), align
        assert m["rpe_r"] == pytest.approx(theta, rel=1e-7) and m["rpe_r_mean"] == pytest.approx(theta, rel=1e-7)
        assert m["t_rel"] > 0.5  # a yawing path drifts sideways
    assert expected == pytest.approx(10.0 * np.mean([(last - first) / length for first, last, length in segs]))


def test_odometry_rpe_is_rmse_and_anchored_at_first_pose():
    gt = np.einsum("ij,njk->nik", pose(rot("y", 40.0), (5.0, 1.0, -3.0)), straight(3))  # does not start at I
    rel = np.stack([pose(rot("y", 1.0), (0.0, 0.0, 1.0)), pose(rot("y", 3.0), (0.0, 0.0, 1.3))])
    m = odometry_metrics(gt, chain_relative_poses(rel), lengths=(1,), step=1, align="none")
    assert m["rpe_t"] == pytest.approx(math.sqrt((0.0 + 0.3**2) / 2)) and m["rpe_t_mean"] == pytest.approx(0.15)
    assert m["rpe_r"] == pytest.approx(math.sqrt((1.0 + 9.0) / 2)) and m["rpe_r_mean"] == pytest.approx(2.0)
    same = odometry_metrics(gt, straight(3), lengths=(1,), step=1, align="none")  # pred starts at I: anchored
    assert same["ate"] == pytest.approx(0.0, abs=1e-12) and same["t_rel"] == pytest.approx(0.0, abs=1e-12)


def test_umeyama_recovers_rotated_scaled_shifted_copy():
    gt = curvy(300, seed=5)
    r, s, t = rot("z", 30.0) @ rot("y", -50.0) @ rot("x", 12.0), 2.5, np.array([4.0, -7.0, 30.0])
    pred = gt.copy()
    pred[:, :3, 3] = s * gt[:, :3, 3] @ r.T + t
    r_est, t_est, s_est = umeyama(pred[:, :3, 3], gt[:, :3, 3])
    assert s_est == pytest.approx(1.0 / s)
    np.testing.assert_allclose(r_est, r.T, atol=1e-9)
    np.testing.assert_allclose(t_est, -(r.T @ t) / s, atol=1e-8)
    aligned, scale = align_trajectory(gt, pred, "7dof")
    np.testing.assert_allclose(aligned[:, :3, 3], gt[:, :3, 3], atol=1e-8)
    assert scale == pytest.approx(1.0 / s)
    se3, s6 = align_trajectory(gt, pred, "6dof")
    assert s6 == 1.0 and np.abs(se3[:, :3, 3] - gt[:, :3, 3]).max() > 1.0


def test_odometry_7dof_against_scale_and_6dof():
    gt = curvy(500, seed=6)
    r, s = rot("z", 20.0) @ rot("x", 35.0), 0.2
    positions_only = gt.copy()  # positions of a rotated, scaled, shifted copy; orientations of gt
    positions_only[:, :3, 3] = s * gt[:, :3, 3] @ r.T + np.array([1.0, 2.0, 3.0])
    assert odometry_metrics(gt, positions_only, align="7dof")["ate"] == pytest.approx(0.0, abs=1e-7)
    assert odometry_metrics(gt, positions_only, align="scale")["ate"] > 10.0
    assert odometry_metrics(gt, positions_only, align="6dof")["ate"] > 10.0
    whole = np.einsum("ij,njk->nik", pose(r, (1.0, 2.0, 3.0)), gt)  # the copy as a rigid body, then scaled
    whole[:, :3, 3] = s * whole[:, :3, 3]
    m = odometry_metrics(gt, whole, align="7dof")
    for key in ("t_rel", "r_rel", "ate", "rpe_t", "rpe_r"):  # arccos near 1 limits r_rel to ~1e-6
        assert m[key] == pytest.approx(0.0, abs=1e-5), key
    assert m["scale"] == pytest.approx(1.0 / s)


def test_odometry_no_segment_fits():
    gt = straight(20)
    with pytest.raises(ValueError, match=r"no segment fits.*19\.000 m.*shorter lengths"):
        odometry_metrics(gt, gt.copy())
    m = odometry_metrics(gt, gt.copy(), lengths=(5, 10))
    assert m["n_segments"] == len(devkit_segments(20, (5, 10)))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(pred=straight(9)), "same number of poses"),
        (dict(align="sim3"), "align must be one of"),
        (dict(lengths=()), "lengths"),
        (dict(lengths=(10, -1)), "lengths"),
        (dict(step=0), "step"),
        (dict(gt=np.ones((10, 4))), r"gt must be \(N, 4, 4\)"),
        (dict(pred=np.full((10, 4, 4), np.nan)), "pred contains NaN"),
        (dict(pred=np.tile(np.eye(4), (10, 1, 1))), "do not move"),
    ],
)
def test_odometry_errors(kwargs, match):
    args = dict(gt=straight(10), pred=straight(10), lengths=(2,), step=1, align="scale") | kwargs
    with pytest.raises(ValueError, match=match):
        odometry_metrics(**args)


# ----------------------------------------------------------------------------------------------- poses
def test_kitti_pose_file_round_trip(tmp_path):
    poses = curvy(50, seed=7)
    poses[:, :3, 3] += np.random.default_rng(8).normal(0, 1e-7, (50, 3))  # digits that must survive
    path = tmp_path / "sub" / "09.txt"
    write_kitti_poses(path, poses)
    lines = path.read_text().splitlines()
    assert len(lines) == 50 and all(len(line.split()) == 12 for line in lines)
    np.testing.assert_array_equal(np.loadtxt(path).reshape(-1, 3, 4), poses[:, :3])  # plain-text readers agree
    back = read_kitti_poses(path)
    assert back.shape == (50, 4, 4)
    np.testing.assert_array_equal(back, poses)
    write_kitti_poses(path, poses[:, :3])  # (N, 3, 4) accepted too
    np.testing.assert_array_equal(read_kitti_poses(path), poses)


@pytest.mark.parametrize(
    "text, match",
    [
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", r"bad\.txt:2: expected 12 finite numbers, got 11"),
        ("1 0 0 0 0 1 0 0 0 0 1 x\n", r"bad\.txt:1: expected 12 numbers"),
        ("1 0 0 0 0 1 0 0 0 0 1 nan\n", r"bad\.txt:1: expected 12 finite"),
        ("\n  \n", r"bad\.txt: no poses"),
    ],
)
def test_kitti_pose_file_errors(tmp_path, text, match):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        read_kitti_poses(path)


def test_chain_relative_poses_convention_and_inverse():
    rel = np.stack([pose(rot("y", 90.0)), pose(t=(0.0, 0.0, 1.0))])  # turn right, then 1 m forward
    chained = chain_relative_poses(rel)
    np.testing.assert_allclose(chained[0], np.eye(4))
    np.testing.assert_allclose(chained[2][:3, 3], [1.0, 0.0, 0.0], atol=1e-12)  # forward in the turned frame
    poses = curvy(100, seed=9)
    np.testing.assert_allclose(chain_relative_poses(relative_poses(poses)), poses, atol=1e-9)
    rel = relative_poses(poses)
    np.testing.assert_allclose(relative_poses(chain_relative_poses(rel)), rel, atol=1e-9)
    assert chain_relative_poses(np.zeros((0, 4, 4))).shape == (1, 4, 4)
    with pytest.raises(ValueError, match="rel must be"):
        chain_relative_poses(np.zeros((3, 3, 3)))


# ----------------------------------------------------------------------------------------------- plots
def _is_png(path: Path) -> bool:
    return path.is_file() and path.stat().st_size > 2000 and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_trajectories(tmp_path):
    gt = curvy(200)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.1
    out = M.plot_trajectories(tmp_path / "plots" / "traj.png", gt, pred, "seq 09")
    assert _is_png(out)
    assert _is_png(M.plot_trajectories(tmp_path / "gt_only.png", gt[:, :3, 3], None, ""))
    with pytest.raises(ValueError, match="pred must be"):
        M.plot_trajectories(tmp_path / "x.png", gt, np.ones((5, 2)), "")


def test_plot_depth_comparison(tmp_path):
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 50.0, (2, 32, 96))
    gt[:, :10] = 0.0  # no ground truth: drawn black
    images = [rng.integers(0, 255, (3, 32, 96), dtype=np.uint8), rng.uniform(0, 1, (32, 96, 3))]
    out = M.plot_depth_comparison(tmp_path / "depth.png", images, gt, gt * 0.01, ["a", "b"])
    assert _is_png(out)
    with pytest.raises(ValueError, match="same non-zero number"):
        M.plot_depth_comparison(tmp_path / "d.png", images, gt[:1], gt, None)
    with pytest.raises(ValueError, match=r"pred_depths\[0\]"):
        M.plot_depth_comparison(tmp_path / "d.png", images, gt, gt[:, :5], None)


# ----------------------------------------------------------------------------------------------- docs
def test_doctests_in_module():  # docs/metrics.md runs in tests/test_docs.py
    result = doctest.testmod(M, raise_on_error=False)
    assert result.failed == 0 and result.attempted > 0


def test_from_first_pose_makes_the_first_pose_the_identity_and_keeps_the_motion():
    from integrations.sc_depth.metrics import from_first_pose, relative_poses

    rng = np.random.default_rng(3)
    poses = np.stack([np.eye(4)] * 5)
    for i in range(5):
        c, s = np.cos(0.3 * i + 0.2), np.sin(0.3 * i + 0.2)
        poses[i, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        poses[i, :3, 3] = rng.normal(size=3) + [3.0, -1.0, 2.0]
    based = from_first_pose(poses)
    assert np.allclose(based[0], np.eye(4), atol=1e-12)
    assert np.allclose(relative_poses(based), relative_poses(poses), atol=1e-12)  # the same motion


def _horn_rotation(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The least-squares proper rotation taking centred src to centred dst by Horn's quaternion method
    (1987): no SVD, no reflection fix, det +1 by construction; an independent reference for umeyama."""
    xs, xd = src - src.mean(0), dst - dst.mean(0)
    s = xs.T @ xd  # s[a, b] = sum_i xs_a xd_b
    (sxx, sxy, sxz), (syx, syy, syz), (szx, szy, szz) = s
    n = np.array([[sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
                  [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
                  [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
                  [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz]])
    w, x, y, z = np.linalg.eigh(n)[1][:, -1]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("mirrored", [False, True])
def test_umeyama_on_noisy_and_mirrored_points_is_the_least_squares_similarity(mirrored):
    # Noise-free copies (the other Umeyama tests) cannot tell the Umeyama scale from sqrt(var_d / var_s),
    # and never reach the reflection branch: a mirrored copy does (det(U) det(V) < 0).
    gt = curvy(300, seed=11)[:, :3, 3]
    rng = np.random.default_rng(12)
    pred = 0.4 * gt + rng.normal(0.0, 2.0, gt.shape)
    if mirrored:
        pred[:, 0] *= -1.0
    r, t, s = umeyama(pred, gt)
    assert np.linalg.det(r) == pytest.approx(1.0) and np.allclose(r.T @ r, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r, _horn_rotation(pred, gt), atol=1e-8)  # the optimal proper rotation
    xs, xd = pred - pred.mean(0), gt - gt.mean(0)
    assert s == pytest.approx(np.sum(xd * (xs @ r.T)) / np.sum(xs**2), rel=1e-10)  # optimal scale for that R
    np.testing.assert_allclose(t, gt.mean(0) - s * r @ pred.mean(0), atol=1e-10)


def test_scale_alignment_is_the_least_squares_scale_not_the_ratio_of_norms():
    gt = np.tile(np.eye(4), (4, 1, 1))
    pred = gt.copy()
    gt[:, 2, 3] = [0.0, 1.0, 2.0, 2.0]
    pred[:, 2, 3] = [0.0, 2.0, 2.0, 3.0]
    aligned, s = align_trajectory(gt, pred, "scale")
    assert s == pytest.approx((2.0 + 4.0 + 6.0) / (4.0 + 4.0 + 9.0))  # <gt, pred> / <pred, pred>
    np.testing.assert_allclose(aligned[:, 2, 3], s * pred[:, 2, 3])
    np.testing.assert_allclose(aligned[:, :3, :3], pred[:, :3, :3])  # rotations untouched
