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
        frames = FrameDataset(Path(data) / name, size=size)
        depth, poses = predict_sequence(depth_net, pose_net, frames, dev)
        write_kitti_poses(out / f"{name}.txt", poses)
        seq = frames.sequence
        if seq.depth is not None:
            gt = np.stack([frames[i]["depth"][0].numpy() for i in range(len(frames))])
            all_gt.append(gt)
            all_pred.append(depth)
            pick = np.linspace(0, len(frames) - 1, picture_frames).round().astype(int)
            plots.plot_depth_comparison(out / f"depth_{name}.png",
                                        [frames[i]["image"].permute(1, 2, 0).numpy() for i in pick],
                                        gt[pick], depth[pick], [f"{name} #{i}" for i in pick])
        if seq.poses is not None:
            odometry[name] = odometry_metrics(seq.poses, poses, lengths=vo_lengths, step=10, align="scale")
            aligned, scale = align_trajectory(seq.poses, poses, align="scale")
            plots.plot_trajectories(out / f"trajectory_{name}.png", seq.poses, aligned,
                                    f"{name}: t_rel {odometry[name]['t_rel']:.1f}%, r_rel "
                                    f"{odometry[name]['r_rel']:.1f} deg/100m (pred x{scale:.3g})")
    result = {"depth": depth_metrics(np.concatenate(all_gt), np.concatenate(all_pred), min_depth=1e-3,
                                     max_depth=80.0, garg_crop=garg_crop) if all_gt else {},
              "odometry": odometry}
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
        print(f"{name}: t_rel {m['t_rel']:.2f}%  r_rel {m['r_rel']:.2f} deg/100m  ate {m['ate']:.3f} m")
    print(f"wrote {Path(a.out) / 'metrics.json'}")
    return 0
