"""Monocular feature-based visual odometry with OpenCV: the VISO2-M row of DeepVO's Table II.

Per pair of consecutive frames (t, t+1), the classic pipeline (Nister's five-point method in RANSAC):

1. corners in frame t: FAST (``cv2.FastFeatureDetector``) or ORB (``cv2.ORB_create``) keypoints, strongest
   first, at most ``max_features``, spread by a minimum distance;
2. tracked into frame t+1 with pyramidal Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``), kept only when the
   backward track returns within ``fb_threshold`` pixels;
3. ``cv2.findEssentialMat`` (RANSAC, the sequence's ``cam.txt``), ``cv2.recoverPose`` (the cheirality check
   picks R, t among the four decompositions).

recoverPose gives ``x_t+1 = R x_t + t`` with ``|t| = 1``; the pose of frame t+1 in frame t is its inverse.
Monocular scale is unknown: every step has unit length, and the evaluation aligns the trajectory
(``--align scale`` / ``7dof``). VISO2-M recovers the scale from the camera height above the ground
plane; this one does not.

Degenerate pairs (documented in docs/odometry_baselines.md): with fewer than ``min_features`` tracks,
or no essential matrix, or fewer than ``min_inliers`` pose inliers, the previous step's motion is kept
(a constant-velocity model; the identity before the first good step). When the median track moves less
than ``min_parallax`` pixels the camera is taken to stand still: the identity. Each case is counted.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["VOSettings", "FEATURES", "to_gray", "detect", "track", "two_view", "run_sequence", "StepResult", "step", "status_counts"]

FEATURES = ("fast", "orb")


@dataclass(frozen=True)
class VOSettings:
    """The knobs of :func:`run_sequence`.

    OpenCV's usual values, except the FAST threshold (5, not 10) and the corners' spacing (3 px): the world's
    textures are smooth, and at 64x224 the usual values leave ~80 corners (rotation errors of 1-2 degrees on
    a rendered pair of a scene that is not a test sequence, ~0.2 degrees with these).
    """

    features: str = "fast"
    max_features: int = 1500
    min_distance: int = 3
    fast_threshold: int = 5
    fb_threshold: float = 1.0
    ransac_threshold: float = 1.0
    ransac_prob: float = 0.999
    min_features: int = 8
    min_inliers: int = 8
    min_parallax: float = 0.3

    def __post_init__(self) -> None:
        if self.features not in FEATURES:
            raise ValueError(f"features must be one of {FEATURES}, got {self.features!r}")
        for name in ("max_features", "min_features", "min_inliers"):
            if getattr(self, name) < (5 if name != "max_features" else 8):
                raise ValueError(f"{name} must be >= {5 if name != 'max_features' else 8} (the five-point method), "
                                 f"got {getattr(self, name)}")
        for name in ("fb_threshold", "ransac_threshold", "ransac_prob", "min_parallax"):
            if not math.isfinite(getattr(self, name)):  # NaN passes the comparisons below, inf some of them
                raise ValueError(f"{name} must be a finite number, got {getattr(self, name)}")
        for name in ("fb_threshold", "ransac_threshold"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.ransac_prob < 1:
            raise ValueError(f"ransac_prob must be in (0, 1), got {self.ransac_prob}")
        if self.min_parallax < 0:
            raise ValueError(f"min_parallax must be >= 0, got {self.min_parallax}")


@dataclass(frozen=True)
class StepResult:
    """One pair: ``rel`` (4, 4) pose of frame t+1 in frame t; ``status`` ok | few_features | no_essential |
    few_inliers | no_motion; ``tracks`` and ``inliers`` counts."""

    rel: np.ndarray
    status: str
    tracks: int
    inliers: int


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB uint8 (or (H, W)) -> (H, W) uint8 grey."""
    img = np.asarray(image)
    if img.dtype != np.uint8:  # a float frame in [0, 1] became 0/1: no corners, every pair "few_features"
        raise TypeError(f"image must be uint8 (0-255), got {img.dtype}; a float frame in [0, 1] is "
                        "(frame * 255).round().astype(np.uint8)")
    if img.ndim == 2:
        return img.astype(np.uint8, copy=False)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) RGB or (H, W) grey, got shape {img.shape}")
    return cv2.cvtColor(img.astype(np.uint8, copy=False), cv2.COLOR_RGB2GRAY)


def detect(gray: np.ndarray, s: VOSettings) -> np.ndarray:
    """(M, 2) float32 corner positions, strongest first, more than ``min_distance`` apart (in rounded
    pixels along x or y: each taken corner blocks the square of radius ``min_distance`` around it)."""
    if s.features == "fast":
        kps = cv2.FastFeatureDetector_create(threshold=s.fast_threshold, nonmaxSuppression=True).detect(gray)
    else:
        kps = cv2.ORB_create(nfeatures=4 * s.max_features, fastThreshold=s.fast_threshold, edgeThreshold=15
                             ).detect(gray, None)
    kps = sorted(kps, key=lambda k: -k.response)
    taken = np.zeros(gray.shape, bool)
    pts = []
    r = s.min_distance
    for k in kps:  # greedy spatial suppression: spread the corners over the image
        x, y = int(round(k.pt[0])), int(round(k.pt[1]))
        y, x = min(max(y, 0), gray.shape[0] - 1), min(max(x, 0), gray.shape[1] - 1)
        if taken[y, x]:
            continue
        pts.append(k.pt)
        taken[max(0, y - r):y + r + 1, max(0, x - r):x + r + 1] = True
        if len(pts) >= s.max_features:
            break
    return np.asarray(pts, np.float32).reshape(-1, 2)


def track(g0: np.ndarray, g1: np.ndarray, p0: np.ndarray, s: VOSettings) -> tuple[np.ndarray, np.ndarray]:
    """Lucas-Kanade tracks of ``p0`` from g0 into g1, kept when the backward track comes home."""
    if len(p0) == 0:
        return p0, p0
    lk = dict(winSize=(21, 21), maxLevel=3, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(g0, g1, p0.reshape(-1, 1, 2), None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(g1, g0, p1, None, **lk)
    fb = np.linalg.norm(back.reshape(-1, 2) - p0, axis=1)
    h, w = g0.shape
    q = p1.reshape(-1, 2)
    inside = (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    keep = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < s.fb_threshold) & inside
    return p0[keep], q[keep]


def two_view(p0: np.ndarray, p1: np.ndarray, K: np.ndarray, s: VOSettings) -> tuple[np.ndarray | None, str, int]:
    """The pose of view 1 in view 0 ((4, 4), unit translation) from tracks, or (None, why, inliers)."""
    if len(p0) < s.min_features:
        return None, "few_features", 0
    if float(np.median(np.linalg.norm(p1 - p0, axis=1))) < s.min_parallax:
        return np.eye(4), "no_motion", 0
    try:  # tracks on one line (a band of texture, a degenerate scene) fail an assertion inside OpenCV's solver
        E, mask = cv2.findEssentialMat(p0, p1, K, method=cv2.RANSAC, prob=s.ransac_prob,
                                       threshold=s.ransac_threshold)
        if E is None or E.shape[0] < 3 or E.shape[1] != 3:
            return None, "no_essential", 0
        E = E[:3]  # several solutions come stacked (3k, 3): the first has the most RANSAC support
        n, R, t, _ = cv2.recoverPose(E, p0, p1, K, mask=mask)
    except cv2.error:
        return None, "no_essential", 0
    if n < s.min_inliers:
        return None, "few_inliers", int(n)
    forward = np.eye(4)  # x_1 = R x_0 + t: maps points of view 0 into view 1
    forward[:3, :3], forward[:3, 3] = R, t.ravel() / max(np.linalg.norm(t), 1e-12)
    return np.linalg.inv(forward), "ok", int(n)


def step(image0: np.ndarray, image1: np.ndarray, K: np.ndarray, s: VOSettings) -> tuple[np.ndarray | None, str,
                                                                                         int, int]:
    """Detect, track and estimate one pair (RGB or grey images)."""
    g0, g1 = to_gray(image0), to_gray(image1)
    p0, p1 = track(g0, g1, detect(g0, s), s)
    rel, status, inliers = two_view(p0, p1, K, s)
    return rel, status, len(p0), inliers


def run_sequence(images, K: np.ndarray, s: VOSettings = VOSettings()) -> tuple[np.ndarray, list[StepResult]]:
    """Camera-to-world poses (N, 4, 4) from frame 0 of ``images`` (an iterable of (H, W, 3) RGB uint8).

    Degenerate pairs keep the previous motion (identity for no motion); see the module docstring.
    """
    from ..sc_depth.metrics import chain_relative_poses

    K = np.asarray(K, np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all() or np.any(K[2] != (0, 0, 1)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        # OpenCV's error on a bad K was caught per pair as "no_essential": a trajectory of identities
        raise ValueError(f"K must be a 3x3 camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                         f"got {K.tolist() if K.size <= 16 else K.shape}")
    results: list[StepResult] = []
    previous, last = None, np.eye(4)
    for image in images:
        if previous is not None:
            if np.shape(image)[:2] != np.shape(previous)[:2]:  # an OpenCV assertion inside the tracker
                raise ValueError(f"run_sequence: frame {len(results) + 1} is {np.shape(image)[:2]}, the frame before "
                                 f"it {np.shape(previous)[:2]}: a sequence's frames share one size")
            rel, status, tracks, inliers = step(previous, image, K, s)
            if rel is None:
                rel = last
            elif status == "ok":
                last = rel
            results.append(StepResult(rel, status, tracks, inliers))
        previous = image
    if not results:
        raise ValueError("run_sequence: need at least 2 frames")
    return chain_relative_poses(np.stack([r.rel for r in results])), results


def status_counts(results: list[StepResult]) -> dict[str, int]:
    """How many pairs ended in each status."""
    return dict(Counter(r.status for r in results))
