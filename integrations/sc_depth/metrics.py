"""Depth and visual-odometry metrics, KITTI pose files, pose chaining.

Depth (AugUndo supplement Sec. C, Table 1; SC-Depth ``eval_depth.py``; Monodepth2 ``compute_errors``):
per image, pixels with ``min_depth < gt < max_depth`` (optionally inside the Garg/Eigen crop) are kept,
the prediction is median-scaled to the ground truth, clamped to ``[min_depth, max_depth]``, and the
errors are averaged over the image; the reported numbers are means over images.

Odometry (KITTI odometry devkit ``evaluate_odometry.cpp`` as used by DeepVO, and kitti-odom-eval as used
by SC-Depth): both trajectories are re-expressed relative to their first pose, the prediction is
aligned to the ground truth (``align``), then

- ``t_rel`` (%) and ``r_rel`` (deg/100 m): the devkit's drift over every sub-sequence of each length
  in ``lengths`` (in trajectory units, metres for KITTI) starting every ``step`` frames;
- ``ate`` (m): RMSE of aligned positions;
- ``rpe_t`` (m) and ``rpe_r`` (deg): RMSE over consecutive frame pairs of the relative-pose error
  (``rpe_t_mean`` / ``rpe_r_mean`` are the means, which is what kitti-odom-eval prints as RPE).

Pose convention: camera-to-world 4x4 matrices ``P_i`` (a point in camera i maps to the world by
``P_i @ x``), KITTI camera axes (x right, y down, z forward). ``docs/metrics.md`` has the details.
"""

from __future__ import annotations

import math
from os import PathLike
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = [
    "GARG_CROP",
    "depth_metrics",
    "odometry_metrics",
    "align_trajectory",
    "from_first_pose",
    "umeyama",
    "read_kitti_poses",
    "write_kitti_poses",
    "chain_relative_poses",
    "relative_poses",
    "plot_trajectories",  # noqa: F822 - lazy, from .plots (module __getattr__)
    "plot_depth_comparison",  # noqa: F822 - lazy, from .plots
]

#: Garg/Eigen crop as fractions (top, bottom, left, right) of (H, H, W, W); rows [top, bottom), cols [left, right).
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
_DEPTH_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "mae", "imae", "irmse")
_ALIGNS = ("scale", "7dof", "6dof", "none")


# ----------------------------------------------------------------------------------------------- depth
def _garg_mask(h: int, w: int) -> np.ndarray:
    """Boolean (h, w) mask of the Garg/Eigen crop, integer bounds truncated as in Monodepth2."""
    top, bottom, left, right = (int(f * s) for f, s in zip(GARG_CROP, (h, h, w, w)))
    mask = np.zeros((h, w), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask


def _image_errors(g: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The ten Table-1 errors of one image, in ``_DEPTH_KEYS`` order, from 1-D valid gt / pred (metres)."""
    diff = p - g
    thresh = np.maximum(g / p, p / g)
    inv_diff = 1000.0 / p - 1000.0 / g  # inverse depth in 1/km when depth is in metres
    return np.array([
        np.mean(np.abs(diff) / g),
        np.mean(diff**2 / g),
        np.sqrt(np.mean(diff**2)),
        np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2)),
        np.mean(thresh < 1.25),
        np.mean(thresh < 1.25**2),
        np.mean(thresh < 1.25**3),
        np.mean(np.abs(diff)),
        np.mean(np.abs(inv_diff)),
        np.sqrt(np.mean(inv_diff**2)),
    ])


def depth_metrics(
    gt: np.ndarray | list[np.ndarray],
    pred: np.ndarray | list[np.ndarray],
    min_depth: float = 1e-3,
    max_depth: float = 80.0,
    garg_crop: bool = False,
    median_scaling: bool = True,
) -> dict[str, float]:
    """Monocular depth errors of AugUndo Table 1 / SC-Depth / Monodepth2, averaged over images.

    Per image: ``valid = (gt > min_depth) & (gt < max_depth)`` (and the Garg crop when ``garg_crop``);
    ``pred *= median(gt[valid]) / median(pred[valid])`` when ``median_scaling``; then
    ``pred = clip(pred, min_depth, max_depth)``; the errors are computed on valid pixels and the
    per-image values are averaged. Images without a valid pixel are skipped (``n_skipped``).

    Args:
        gt: ground-truth depth, shape (N, H, W) or (H, W), float, metres; 0 (or anything outside
            ``(min_depth, max_depth)``, inf included) means "no ground truth". Must not contain NaN.
            A list of (H, W) or (N, H, W) arrays evaluates images of different sizes together
            (sequences with other GT sizes): the same per-image means, median and std of the ratios.
        pred: predicted depth, same shape as ``gt`` (a list of the same shapes), finite. Any positive
            scale when ``median_scaling``.
        min_depth: lower bound of the evaluated range and of the clamp (exclusive for gt).
        max_depth: upper bound of the evaluated range and of the clamp (exclusive for gt).
        garg_crop: also restrict to rows ``[0.40810811 H, 0.99189189 H)``, cols
            ``[0.03594771 W, 0.96405229 W)`` (the KITTI Eigen-split crop).
        median_scaling: scale each prediction by ``median(gt) / median(pred)`` on its valid pixels.

    Returns:
        ``abs_rel``, ``sq_rel`` (m), ``rmse`` (m), ``rmse_log``, ``a1``/``a2``/``a3`` (fraction in [0, 1]
        of pixels with ``max(p/g, g/p) < 1.25, 1.25**2, 1.25**3``), ``mae`` (m), ``imae`` and ``irmse``
        (inverse depth, 1/km: ``1000/p - 1000/g`` with depth in metres, as KITTI depth completion reports),
        ``scale`` (median of the per-image ratios; 1.0 without median scaling), ``scale_std`` (their
        standard deviation), ``scale_std_rel`` (the standard deviation of ratio / scale, the
        scale-consistency figure SC-SfMLearner-Release's ``eval_depth.py`` prints beside the median),
        ``n_images`` (images evaluated) and
        ``n_skipped`` (images without a valid pixel).

    Raises:
        ValueError: if shapes differ or are not 2-D/3-D, ``gt`` has NaN, ``pred`` is not finite, the range
            is empty, ``median(pred)`` on an image's valid pixels is not positive, or no image has a valid pixel.

    Example:
        >>> import numpy as np
        >>> gt = np.array([[2.0, 4.0], [8.0, 0.0]])
        >>> m = depth_metrics(gt, 3.0 * gt)  # a perfect prediction up to scale
        >>> round(m["abs_rel"], 9), m["a1"], round(m["scale"], 9), m["n_images"]
        (0.0, 1.0, 0.333333333, 1)
    """
    listed = _image_list(gt), _image_list(pred)
    if listed[0] != listed[1] or (listed[0] and len(gt) != len(pred)):
        raise ValueError("depth_metrics: gt and pred must both be arrays or both be lists of the same length "
                         "of (H, W) / (N, H, W) arrays")
    gts, preds = (gt, pred) if listed[0] else ([gt], [pred])
    pairs = [_image_stack(g, p) for g, p in zip(gts, preds)]
    # the range test in each ground truth's own precision, as the release's eval (float32 KITTI maps:
    # a stored float32(1e-3) = 1.00000005e-3 is at the bound, not inside it)
    bounds = [_in_dtype((min_depth, max_depth), g) for g in gts]
    if not 0 < min_depth < max_depth:
        raise ValueError(f"depth_metrics: need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
    crops: dict[tuple[int, int], np.ndarray] = {}
    total = sum(len(gs) for gs, _ in pairs)

    errors, ratios = [], []
    images = ((g, p, lo, hi) for (gs, ps), (lo, hi) in zip(pairs, bounds) for g, p in zip(gs, ps))
    for i, (g, p, lo, hi) in enumerate(images):
        valid = (g > lo) & (g < hi)
        if garg_crop:
            if g.shape not in crops:
                crops[g.shape] = _garg_mask(*g.shape)
            valid &= crops[g.shape]
        if not valid.any():
            continue
        g, p = g[valid], p[valid]
        ratio = 1.0
        if median_scaling:
            med = float(np.median(p))
            if med <= 0:
                raise ValueError(f"depth_metrics: pred image {i} has median {med} <= 0 on its valid pixels")
            ratio = float(np.median(g)) / med
        ratios.append(ratio)
        errors.append(_image_errors(g, np.clip(p * ratio, min_depth, max_depth)))
    if not errors:
        raise ValueError(
            f"depth_metrics: no image has a valid gt pixel in ({min_depth}, {max_depth})"
            + (" inside the Garg crop" if garg_crop else "")
            + f" ({total} images)")

    out: dict[str, float] = dict(zip(_DEPTH_KEYS, (float(v) for v in np.mean(errors, axis=0))))
    out["scale"] = float(np.median(ratios))
    out["scale_std"] = float(np.std(ratios))
    out["scale_std_rel"] = float(np.std(np.asarray(ratios) / out["scale"]))  # eval_depth.py's "med | std"
    out["n_images"] = len(errors)
    out["n_skipped"] = total - len(errors)
    return out


def _image_list(x: object) -> bool:
    """A list (or tuple) of image arrays, (H, W) or (N, H, W), as opposed to nested lists of numbers
    (which ``np.asarray`` turns into one array, as before lists were accepted)."""
    return (isinstance(x, (list, tuple)) and len(x) > 0
            and all(isinstance(e, np.ndarray) and e.ndim >= 2 for e in x))


def _in_dtype(values: tuple[float, float], gt: Any) -> tuple[float, float]:
    """``values`` rounded to the precision ``gt`` is stored in (float32, float16), as float64; unchanged
    for float64 and non-float ground truth."""
    dtype = np.asarray(gt).dtype
    if dtype.kind != "f" or dtype.itemsize >= 8:
        return values
    return tuple(float(dtype.type(v)) for v in values)  # type: ignore[return-value]


def _image_stack(gt: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(gt, pred)`` checked and as (N, H, W) float64 (depth_metrics' input rules)."""
    gt, pred = np.asarray(gt, dtype=np.float64), np.asarray(pred, dtype=np.float64)
    if gt.shape != pred.shape:
        raise ValueError(f"depth_metrics: gt and pred must have the same shape, got {gt.shape} and {pred.shape}")
    if gt.ndim not in (2, 3):
        raise ValueError(f"depth_metrics: gt/pred must be (N, H, W) or (H, W), got shape {gt.shape}")
    if np.isnan(gt).any():
        raise ValueError("depth_metrics: gt contains NaN; mark missing ground truth with 0")
    if not np.isfinite(pred).all():
        raise ValueError("depth_metrics: pred contains NaN or inf")
    return (gt[None], pred[None]) if gt.ndim == 2 else (gt, pred)


# ----------------------------------------------------------------------------------------------- poses
def _check_poses(name: str, poses: Any, min_frames: int = 1) -> np.ndarray:
    """(N, 4, 4) float64 copy of ``poses`` ((N, 4, 4) or (N, 3, 4)), checked to be finite rigid-bottom-row."""
    arr = np.asarray(poses, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] not in ((4, 4), (3, 4)) or arr.shape[0] < min_frames:
        raise ValueError(f"{name} must be (N, 4, 4) or (N, 3, 4) with N >= {min_frames}, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    if arr.shape[1] == 3:
        bottom = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), (arr.shape[0], 1, 4))
        return np.concatenate([arr, bottom], axis=1)
    if not np.allclose(arr[:, 3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{name} must have last row [0, 0, 0, 1] (homogeneous rigid transforms)")
    return arr.copy()


def _rotation_angle(poses: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of (..., 4, 4) transforms, the devkit's arccos((trace R - 1) / 2) computed
    as atan2(|vee(R - R^T)| / 2, (trace R - 1) / 2): the same angle for a rotation, but accurate near 0,
    where the arccos turns a rounding error e of the trace into an angle of sqrt(e) (1e-7 -> 0.02 deg)."""
    r = poses[..., :3, :3]
    tr = np.trace(r, axis1=-2, axis2=-1)
    vee = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    return np.arctan2(0.5 * np.linalg.norm(vee, axis=-1), 0.5 * (tr - 1.0))


def relative_poses(poses: np.ndarray) -> np.ndarray:
    """Relative poses ``rel[i] = inv(P_i) @ P_{i+1}`` (frame i+1 in frame i); inverse of ``chain_relative_poses``.

    Args:
        poses: camera-to-world poses, shape (N, 4, 4) or (N, 3, 4), N >= 2.

    Returns:
        (N-1, 4, 4) float64 relative poses T_i_{i+1}.
    """
    p = _check_poses("relative_poses: poses", poses, min_frames=2)
    return np.linalg.inv(p[:-1]) @ p[1:]


def chain_relative_poses(rel: np.ndarray) -> np.ndarray:
    """Compose relative poses into absolute camera-to-world poses starting at the identity.

    Convention: ``rel[i]`` is the pose of frame i+1 expressed in frame i (``T_i_{i+1}``, it maps points
    of camera i+1 into camera i), so ``P_0 = I`` and ``P_{i+1} = P_i @ rel[i]``. A pose network that
    predicts the transform taking points of frame i into frame i+1 (``T_{i+1}_i``) must be inverted
    first, as SC-Depth's ``test_vo.py`` does (``global = global @ inv(T)``).

    Args:
        rel: shape (N-1, 4, 4) or (N-1, 3, 4); N-1 may be 0.

    Returns:
        (N, 4, 4) float64 camera-to-world poses.

    Example:
        >>> step = np.eye(4); step[2, 3] = 1.0  # one metre forward
        >>> chain_relative_poses(np.stack([step, step]))[:, 2, 3].tolist()
        [0.0, 1.0, 2.0]
    """
    rel = _check_poses("chain_relative_poses: rel", rel, min_frames=0)
    out = np.empty((rel.shape[0] + 1, 4, 4))
    out[0] = np.eye(4)
    for i in range(rel.shape[0]):  # sequential by nature; a cumulative matmul
        out[i + 1] = out[i] @ rel[i]
    return out


def read_kitti_poses(path: str | PathLike[str]) -> np.ndarray:
    """Read a KITTI odometry pose file: one pose per line, 12 numbers, the 3x4 [R|t] row-major.

    Blank lines are skipped. The poses are camera-to-world (KITTI ``poses/XX.txt``, evo ``kitti`` format).

    Args:
        path: the text file.

    Returns:
        (N, 4, 4) float64 poses.

    Raises:
        ValueError: naming the file and line for a line without exactly 12 finite numbers, or an empty file.
    """
    rows = []
    with open(path, encoding="utf-8") as f:
        for lineno, line in enumerate(f, start=1):
            fields = line.split()
            if not fields:
                continue
            try:
                values = [float(v) for v in fields]
            except ValueError:
                raise ValueError(f"{path}:{lineno}: expected 12 numbers, got {line.strip()!r}") from None
            if len(values) != 12 or not all(math.isfinite(v) for v in values):
                raise ValueError(f"{path}:{lineno}: expected 12 finite numbers, got {len(values)}: {line.strip()!r}")
            rows.append(values)
    if not rows:
        raise ValueError(f"{path}: no poses in file")
    top = np.asarray(rows, dtype=np.float64).reshape(-1, 3, 4)
    return _check_poses(f"{path}", top)


def write_kitti_poses(path: str | PathLike[str], poses: np.ndarray) -> None:
    """Write poses as a KITTI odometry pose file (12 numbers a line, 3x4 row-major), readable by evo.

    Numbers are written with Python's shortest round-trip repr, so ``read_kitti_poses`` gives them back
    bit for bit. Parent folders are created.

    Args:
        path: the output file.
        poses: camera-to-world poses, shape (N, 4, 4) or (N, 3, 4).
    """
    p = _check_poses("write_kitti_poses: poses", poses)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    lines = (" ".join(repr(float(v)) for v in pose[:3].reshape(-1)) for pose in p)
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


# ----------------------------------------------------------------------------------------------- odometry
def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity (Umeyama 1991) with ``dst ~ s * R @ src + t``.

    Args:
        src: (N, 3) points (the prediction).
        dst: (N, 3) points (the ground truth).
        with_scale: estimate ``s`` (Sim(3), 7 DoF); otherwise ``s = 1`` (SE(3), 6 DoF).

    Returns:
        ``(R, t, s)``: (3, 3) rotation with det +1, (3,) translation, scale.

    Raises:
        ValueError: for fewer than 3 points or ``src`` with no spread.
    """
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or src.shape[0] < 3:
        raise ValueError(f"umeyama: need two (N, 3) arrays with N >= 3, got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = float(np.mean(np.sum(xs**2, axis=1)))
    if var_s <= 1e-24:
        raise ValueError("umeyama: the predicted positions do not move; the alignment is undefined")
    u, d, vt = np.linalg.svd(xd.T @ xs / src.shape[0])
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    rot = u @ np.diag(sign) @ vt
    s = float(np.sum(d * sign) / var_s) if with_scale else 1.0
    return rot, mu_d - s * rot @ mu_s, s


def from_first_pose(poses: np.ndarray) -> np.ndarray:
    """Camera-to-world poses re-expressed relative to the first one, ``inv(P_0) @ P_i`` (the first
    becomes the identity, as KITTI's ground truth starts); (N, 4, 4)."""
    poses = _check_poses("from_first_pose", poses)
    return np.linalg.inv(poses[0]) @ poses


def align_trajectory(gt: np.ndarray, pred: np.ndarray, align: str = "scale") -> tuple[np.ndarray, float]:
    """Align camera-to-world ``pred`` poses ((N, 4, 4) or (N, 3, 4)) to the positions of ``gt`` (same N).

    ``"scale"``: ``s = <gt_t, pred_t> / <pred_t, pred_t>`` over all positions, applied to translations only
    (kitti-odom-eval ``scale_optimization``). ``"7dof"`` / ``"6dof"``: Umeyama Sim(3) / SE(3) on positions;
    the pose becomes ``[R | t] @ P`` with the translation of ``P`` first multiplied by ``s``.
    ``"none"``: unchanged.

    Returns:
        ``(aligned (N, 4, 4), s)``.
    """
    if align not in _ALIGNS:
        raise ValueError(f"align must be one of {_ALIGNS}, got {align!r}")
    gt, pred = _check_poses("align_trajectory: gt", gt), _check_poses("align_trajectory: pred", pred)
    if gt.shape != pred.shape:
        raise ValueError(f"align_trajectory: gt and pred must have the same shape, got {gt.shape} and {pred.shape}")
    out = pred.copy()
    if align == "none":
        return out, 1.0
    if align == "scale":
        den = float(np.sum(pred[:, :3, 3] ** 2))
        if den <= 1e-24:
            raise ValueError("align_trajectory: the predicted positions do not move; align='scale' is undefined")
        s = float(np.sum(gt[:, :3, 3] * pred[:, :3, 3])) / den
        out[:, :3, 3] *= s
        return out, s
    rot, t, s = umeyama(pred[:, :3, 3], gt[:, :3, 3], with_scale=align == "7dof")
    out[:, :3, 3] *= s
    sim = np.eye(4)
    sim[:3, :3], sim[:3, 3] = rot, t
    return sim @ out, s


def _segment_pairs(gt: np.ndarray, lengths: Sequence[float], step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Devkit sub-sequences: (first, last, length) for every ``step``-th first frame and each length.

    ``last`` is the first frame whose cumulative gt path distance exceeds ``dist[first] + length``
    (devkit ``lastFrameFromSegmentLength``); segments running past the end are dropped.
    """
    steps = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)
    dist = np.concatenate([[0.0], np.cumsum(steps)])
    first = np.arange(0, gt.shape[0], step)
    lens = np.asarray(lengths, dtype=np.float64)
    f, ln = np.repeat(first, lens.size), np.tile(lens, first.size)  # devkit order: frame-major
    last = np.searchsorted(dist, dist[f] + ln, side="right")
    keep = last < gt.shape[0]
    return f[keep], last[keep], ln[keep]


def odometry_metrics(
    gt: np.ndarray,
    pred: np.ndarray,
    lengths: Sequence[float] = (100, 200, 300, 400, 500, 600, 700, 800),
    step: int = 10,
    align: str = "scale",
) -> dict[str, float]:
    """KITTI odometry drift (t_rel, r_rel), ATE and RPE of a predicted trajectory.

    Both trajectories are first re-expressed relative to their first pose (``inv(P_0) @ P_i``), then
    ``pred`` is aligned (see ``align``); every metric is computed on the aligned prediction.

    Drift (KITTI devkit ``calcSequenceErrors``): for every ``step``-th first frame i and each length L,
    j is the first frame with ``dist[j] > dist[i] + L`` on the gt path; the error pose
    ``E = inv(inv(gt_i) @ gt_j) @ (inv(pred_i) @ pred_j)`` gives ``t_err = ||t(E)|| / L`` and
    ``r_err = angle(E) / L`` (the devkit writes ``inv(delta_pred) @ delta_gt``, which has the same
    translation norm and angle). ``t_rel = 100 * mean(t_err)`` (%), ``r_rel = mean(r_err) * 180/pi * 100``
    (deg per 100 m), means over all segments of all lengths (not per length first). Despite DeepVO's
    wording "RMSE drift", the devkit averages.

    Args:
        gt: ground-truth camera-to-world poses, (N, 4, 4) or (N, 3, 4), translations in metres.
        pred: predicted camera-to-world poses, same shape (any scale for ``"scale"`` / ``"7dof"``).
        lengths: segment lengths in gt units (metres). Short synthetic sequences need shorter ones,
            e.g. ``(10, 20, ..., 80)`` (``--vo-lengths``).
        step: spacing of the segments' first frames.
        align: ``"scale"`` (least-squares scale on positions, translations only, the SC-Depth paper
            protocol), ``"7dof"`` (Umeyama Sim(3)), ``"6dof"`` (Umeyama SE(3)) or ``"none"``.

    Returns:
        ``t_rel`` (%), ``r_rel`` (deg/100 m), ``ate`` (m, RMSE of aligned positions), ``rpe_t`` (m) and
        ``rpe_r`` (deg): RMSE over the N-1 consecutive pairs of the translation norm / rotation angle of
        ``inv(inv(gt_i) gt_{i+1}) @ (inv(pred_i) pred_{i+1})``, ``rpe_t_mean`` / ``rpe_r_mean`` (their means,
        kitti-odom-eval's RPE), ``scale`` (the alignment scale applied to pred; 1 for ``"6dof"``/``"none"``),
        ``n_segments`` (sub-sequences averaged).

    Raises:
        ValueError: for bad shapes/values, an unknown ``align``, or when no segment fits (sequence shorter
            than the smallest length).
    """
    gt = _check_poses("odometry_metrics: gt", gt, min_frames=2)
    pred = _check_poses("odometry_metrics: pred", pred, min_frames=2)
    if gt.shape != pred.shape:
        raise ValueError(f"odometry_metrics: gt and pred must have the same number of poses, "
                         f"got {gt.shape[0]} and {pred.shape[0]}")
    lens = np.asarray(lengths, dtype=np.float64).reshape(-1)
    if lens.size == 0 or not np.all(np.isfinite(lens) & (lens > 0)):
        raise ValueError(f"odometry_metrics: lengths must be a non-empty sequence of positive numbers, got {lengths}")
    if int(step) != step or step < 1:
        raise ValueError(f"odometry_metrics: step must be a positive integer, got {step}")
    gt, pred = from_first_pose(gt), from_first_pose(pred)
    pred, scale = align_trajectory(gt, pred, align)

    first, last, seg_len = _segment_pairs(gt, lens, int(step))
    if first.size == 0:
        path = float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)))
        raise ValueError(
            f"odometry_metrics: no segment fits: the gt trajectory is {path:.3f} m long ({gt.shape[0]} frames) "
            f"but the smallest of lengths={tuple(lens.tolist())} is {lens.min():g} m; pass shorter lengths "
            f"(--vo-lengths), each shorter than {path:.3f} m, or evaluate a longer sequence")
    seg_err = _rel_error(gt, pred, first, last)
    pair_err = _rel_error(gt, pred, np.arange(gt.shape[0] - 1), np.arange(1, gt.shape[0]))
    t_pair = np.linalg.norm(pair_err[:, :3, 3], axis=1)
    r_pair = np.degrees(_rotation_angle(pair_err))
    return {
        "t_rel": float(100.0 * np.mean(np.linalg.norm(seg_err[:, :3, 3], axis=1) / seg_len)),
        "r_rel": float(np.mean(_rotation_angle(seg_err) / seg_len) * 180.0 / math.pi * 100.0),
        "ate": float(np.sqrt(np.mean(np.sum((gt[:, :3, 3] - pred[:, :3, 3]) ** 2, axis=1)))),
        "rpe_t": float(np.sqrt(np.mean(t_pair**2))),
        "rpe_r": float(np.sqrt(np.mean(r_pair**2))),
        "rpe_t_mean": float(np.mean(t_pair)),
        "rpe_r_mean": float(np.mean(r_pair)),
        "scale": scale,
        "n_segments": int(first.size),
    }


def _rel_error(gt: np.ndarray, pred: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """(K, 4, 4) error poses ``inv(inv(gt_i) gt_j) @ (inv(pred_i) pred_j)`` for index arrays i, j.

    General inverses, as the KITTI devkit's, never the rigid shortcut [R^T, -R^T t]: a pose file's R is
    orthonormal only to its rounding (7 digits, a float32 network output), and the shortcut's error
    came out as degrees of rotation drift (this module's poses all go through ``np.linalg.inv``).
    """
    d_gt = np.linalg.inv(gt[i]) @ gt[j]
    d_pred = np.linalg.inv(pred[i]) @ pred[j]
    return np.linalg.inv(d_gt) @ d_pred


# ----------------------------------------------------------------------------------------------- plots
def __getattr__(name: str) -> Any:
    """Lazy re-export of the plot helpers of ``plots.py`` (keeps matplotlib out of ``import metrics``)."""
    if name in ("plot_trajectories", "plot_depth_comparison"):
        from . import plots

        return getattr(plots, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
