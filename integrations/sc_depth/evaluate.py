"""Evaluate a run: depth on the test sequences and visual odometry by chaining the pose network.

``python -m integrations.sc_depth eval --data DIR --checkpoint RUN --out EVAL [--sequences a,b]
[--vo-lengths 10,20,...] [--garg-crop] [--device cpu|cuda]``

Writes ``EVAL/metrics.json`` = ``{"depth": {...}, "odometry": {"<seq>": {...}}}``, the predicted
trajectory of each sequence in KITTI format (``EVAL/<seq>.txt``, readable by evo), and pictures:
``EVAL/depth_<seq>.png`` (image / ground truth / median-scaled prediction for a few frames) and
``EVAL/trajectory_<seq>.png`` (top view against ground truth).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from . import plots
from .data import FrameDataset, read_split
from .geometry import pose_vec2mat
from .metrics import align_trajectory, chain_relative_poses, depth_metrics, odometry_metrics, write_kitti_poses
from .networks import DispResNet, PoseResNet
from .options import parse_size

DEFAULT_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)


def find_checkpoint(path: str | Path) -> Path:
    """A .pt file, or a run folder (its best.pt, else last.pt)."""
    p = Path(path)
    if p.is_file():
        return p
    for name in ("best.pt", "last.pt"):
        if (p / name).is_file():
            return p / name
    raise FileNotFoundError(f"--checkpoint {p}: no .pt file, and no best.pt or last.pt inside")


def load_networks(path: Path, device: torch.device) -> tuple[DispResNet, PoseResNet, dict]:
    ckpt = torch.load(path, map_location=device, weights_only=False)
    opts = ckpt.get("options", {})
    depth_net = DispResNet(int(opts.get("num_layers", 18))).to(device)
    pose_net = PoseResNet(18).to(device)
    depth_net.load_state_dict(ckpt["depth_net"])
    pose_net.load_state_dict(ckpt["pose_net"])
    return depth_net.eval(), pose_net.eval(), opts


@torch.no_grad()
def predict_sequence(depth_net, pose_net, frames: FrameDataset, device: torch.device, batch: int = 8):
    """Depth of every frame (N,H,W) and camera-to-world poses (N,4,4) chained from frame 0.

    The pose net's ``pose(I_t, I_t+1)`` maps points of frame t into frame t+1, so the pose of
    frame t+1 in frame t is its inverse (SC-Depth's ``test_vo.py``: ``global @ inv(T)``).
    """
    depths, rel = [], []
    prev = None
    for item in DataLoader(frames, batch_size=batch, num_workers=0):
        images = item["image"].to(device)
        depths.append((1.0 / depth_net(images)[0])[:, 0].cpu().numpy())
        seq = images if prev is None else torch.cat([prev, images])
        if seq.shape[0] > 1:
            t = pose_vec2mat(pose_net(seq[:-1], seq[1:])).double().cpu()
            four = torch.eye(4, dtype=torch.float64).repeat(t.shape[0], 1, 1)
            four[:, :3, :] = t
            rel.append(torch.linalg.inv(four).numpy())
        prev = images[-1:]
    return np.concatenate(depths), chain_relative_poses(np.concatenate(rel))


def to_size(x: np.ndarray, size: tuple[int, int], image: bool = False) -> np.ndarray:
    """Resize (N,H,W) depth through inverse depth (as SC-Depth's eval), or (N,3,H,W) images, bilinearly."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    t = torch.from_numpy(np.ascontiguousarray(x)).float()
    if image:
        return F.interpolate(t, size=tuple(size), mode="bilinear", align_corners=False).clamp(0, 1).numpy()
    disp = F.interpolate(1.0 / t[:, None], size=tuple(size), mode="bilinear", align_corners=False)
    return (1.0 / disp[:, 0]).numpy()


def _odometry(out: Path, name: str, gt: np.ndarray, poses: np.ndarray, lengths: tuple[int, ...]) -> dict:
    """KITTI VO metrics of one sequence and its trajectory picture; an error entry if no segment fits."""
    try:
        m = odometry_metrics(gt, poses, lengths=lengths, step=10, align="scale")
    except ValueError as e:
        print(f"warning: {name}: no odometry metrics: {e}", file=sys.stderr)
        return {"error": str(e)}
    aligned, scale = align_trajectory(gt, poses, align="scale")
    plots.plot_trajectories(out / f"trajectory_{name}.png", gt, aligned,
                            f"{name}: t_rel {m['t_rel']:.1f}%, r_rel {m['r_rel']:.1f} deg/100m (pred x{scale:.3g})")
    return m


def _depth(gts: list[np.ndarray], preds: list[np.ndarray], garg_crop: bool) -> dict:
    """Depth metrics over all test frames (per-image means), also when sequences differ in GT size."""
    if not gts:
        return {}
    if len({g.shape[-2:] for g in gts}) == 1:
        return depth_metrics(np.concatenate(gts), np.concatenate(preds), min_depth=1e-3, max_depth=80.0,
                             garg_crop=garg_crop)
    parts = [depth_metrics(g, p, min_depth=1e-3, max_depth=80.0, garg_crop=garg_crop) for g, p in zip(gts, preds)]
    n = np.array([m["n_images"] for m in parts], dtype=float)
    counts = ("n_images", "n_skipped")
    merged = {k: float(np.dot(n, [m[k] for m in parts]) / n.sum()) for k in parts[0] if k not in counts}
    return {**merged, **{k: int(sum(m[k] for m in parts)) for k in counts}}


def evaluate(data: str | Path, checkpoint: str | Path, out: str | Path, sequences: list[str] | None = None,
             vo_lengths: tuple[int, ...] = DEFAULT_LENGTHS, size: tuple[int, int] | None = None,
             garg_crop: bool = False, device: str = "cpu", picture_frames: int = 4) -> dict:
    """Evaluate and write EVAL/; returns the metrics dict."""
    dev = torch.device(device)
    depth_net, pose_net, opts = load_networks(find_checkpoint(checkpoint), dev)
    size = tuple(size or opts.get("size") or (128, 416))
    names = sequences or read_split(data, "test")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    all_gt, all_pred, odometry = [], [], {}
    for name in names:
        frames = FrameDataset(Path(data) / name, size=size, native_depth=True)
        depth, poses = predict_sequence(depth_net, pose_net, frames, dev)
        write_kitti_poses(out / f"{name}.txt", poses)
        seq = frames.sequence
        if seq.depth is not None:
            gt = np.stack([frames[i]["depth"][0].numpy() for i in range(len(frames))])
            depth = to_size(depth, gt.shape[-2:])  # SC-Depth's protocol: prediction resized to the GT
            all_gt.append(gt)
            all_pred.append(depth)
            pick = np.linspace(0, len(frames) - 1, picture_frames).round().astype(int)
            images = to_size(np.stack([frames[i]["image"].numpy() for i in pick]), gt.shape[-2:], image=True)
            plots.plot_depth_comparison(out / f"depth_{name}.png", list(images.transpose(0, 2, 3, 1)),
                                        gt[pick], depth[pick], [f"{name} #{i}" for i in pick])
        if seq.poses is not None:
            odometry[name] = _odometry(out, name, seq.poses, poses, vo_lengths)
    result = {"depth": _depth(all_gt, all_pred, garg_crop), "odometry": odometry}
    (out / "metrics.json").write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    return result


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m integrations.sc_depth eval", description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--checkpoint", required=True, help="run folder (best.pt, else last.pt) or a .pt file")
    p.add_argument("--out", required=True)
    p.add_argument("--sequences", type=lambda s: [t for t in s.split(",") if t], default=None,
                   help="default: the names in test.txt")
    p.add_argument("--vo-lengths", type=lambda s: tuple(int(t) for t in s.split(",") if t), default=DEFAULT_LENGTHS,
                   help="KITTI segment lengths in metres (default 100,...,800; short sequences need shorter)")
    p.add_argument("--size", type=parse_size, default=None, help="default: the run's training size")
    p.add_argument("--garg-crop", action="store_true")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    a = p.parse_args(argv)
    try:
        result = evaluate(a.data, a.checkpoint, a.out, a.sequences, a.vo_lengths, a.size, a.garg_crop, a.device)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    d = result["depth"]
    if d:
        print(f"depth: abs_rel {d['abs_rel']:.4f}  sq_rel {d['sq_rel']:.4f}  rmse {d['rmse']:.3f}  a1 {d['a1']:.4f}")
    for name, m in result["odometry"].items():
        if "error" in m:
            continue
        print(f"{name}: t_rel {m['t_rel']:.2f}%  r_rel {m['r_rel']:.2f} deg/100m  ate {m['ate']:.3f} m")
    print(f"wrote {Path(a.out) / 'metrics.json'}")
    return 0
