"""Evaluate a run: depth on the test sequences and visual odometry by chaining the pose network.

``python -m integrations.sc_depth eval --data DIR --checkpoint RUN --out EVAL [--sequences a,b]
[--vo-lengths 10,20,...] [--align scale|7dof] [--garg-crop] [--size HxW] [--tta N [--tta-aug A]]
[--device cpu|cuda]``

``--align``: how the predicted trajectory meets the ground truth before the odometry errors:
``scale`` (one least-squares scale, the SC-Depth paper's protocol; default) or ``7dof`` (Umeyama
rotation, translation and scale, as the release's VO evaluation script does).

Writes ``EVAL/metrics.json`` = ``{"depth": {...}, "odometry": {"<seq>": {...}}, "tta": ..., "protocol":
{...}}`` (a sequence on which no segment of ``--vo-lengths`` fits has ``{"error": "..."}`` for its
odometry, said on stderr; docs/training.md), the predicted
trajectory of each sequence in KITTI format (``EVAL/<seq>.txt``, readable by evo), and pictures:
``EVAL/depth_<seq>.png`` (image / ground truth / median-scaled prediction for a few frames) and
``EVAL/trajectory_<seq>.png`` (top view against ground truth).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader

from ..args import (
    NETWORK_MIN_SIDE,
    DefaultsHelpFormatter,
    check_lengths,
    check_size,
    csv_arg,
    length_list_arg,
    network_size_arg,
)
from ..loop import check_out
from ..world.layout import FrameDataset, eval_sequences
from . import plots
from .cli import USER_ERRORS
from .distributed import device_for
from .metrics import align_trajectory, chain_relative_poses, depth_metrics, from_first_pose, odometry_metrics, write_kitti_poses
from .model.geometry import pose_vec2mat
from .model.networks import DispResNet, PoseResNet
from .runfiles import checkpoint_layers, checkpoint_options, first_line, load_weights, read_checkpoint, write_json
from .tta import TTA_AUGS, predict_depth

DEFAULT_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)
ALIGNS = ("scale", "7dof")


def find_checkpoint(path: str | Path) -> Path:
    """A .pt file, or a run folder (its best.pt, else last.pt)."""
    p = Path(path)
    if p.is_file():
        return p
    for name in ("best.pt", "last.pt"):
        if (p / name).is_file():
            return p / name
    if p.suffix == ".pt" and not p.exists():  # a named checkpoint file (best.pt: a run shorter than --val-every has none)
        raise FileNotFoundError(f"--checkpoint {p}: no such file")
    raise FileNotFoundError(f"--checkpoint {p}: no .pt file, and no best.pt or last.pt inside")


def load_networks(path: Path, device: torch.device) -> tuple[DispResNet, PoseResNet, dict]:
    ckpt = read_checkpoint(path, ("depth_net", "pose_net"))
    opts = checkpoint_options(ckpt, path)
    layers = checkpoint_layers(ckpt, path)
    if ckpt.get("channels"):  # an `export --shrink` file: the shrunk networks
        from .pruning.shrink import build_networks

        try:
            return (*build_networks(ckpt, device), opts)
        except (KeyError, TypeError, AttributeError, IndexError, RuntimeError, ValueError) as e:
            raise ValueError(f"{path}: its shrunk networks cannot be built ({first_line(e)}): the file is "
                             "damaged or not an `export --shrink` file") from None
    depth_net = DispResNet(layers).to(device)
    pose_net = PoseResNet(18).to(device)
    load_weights(depth_net, ckpt["depth_net"], path, "depth_net")
    load_weights(pose_net, ckpt["pose_net"], path, "pose_net")
    return depth_net.eval(), pose_net.eval(), opts


@torch.no_grad()
def predict_sequence(depth_net, pose_net, frames: FrameDataset, device: torch.device, batch: int = 8,
                     tta: int = 0, tta_aug: str = "flip+zoom"):
    """Depth of every frame (N,H,W) and camera-to-world poses (N,4,4) chained from frame 0.

    The pose net's ``pose(I_t, I_t+1)`` maps points of frame t into frame t+1, so the pose of
    frame t+1 in frame t is its inverse (SC-Depth's ``test_vo.py``: ``global @ inv(T)``).
    ``tta`` > 1: the depth is the test-time augmentation of :mod:`.tta` (copies drawn from seed 0).
    """
    depths, rel = [], []
    prev = None
    generator = torch.Generator().manual_seed(0)
    for item in DataLoader(frames, batch_size=batch, num_workers=0):
        images = item["image"].to(device)
        depths.append(predict_depth(depth_net, images, tta, tta_aug, generator).cpu().numpy())
        seq = images if prev is None else torch.cat([prev, images])
        if seq.shape[0] > 1:
            t = pose_vec2mat(pose_net(seq[:-1], seq[1:]).double()).cpu()  # R from float64 angles: orthonormal
            four = torch.eye(4, dtype=torch.float64).repeat(t.shape[0], 1, 1)
            four[:, :3, :] = t
            rel.append(torch.linalg.inv(four).numpy())
        prev = images[-1:]
    return np.concatenate(depths), chain_relative_poses(np.concatenate(rel))


def to_size(x: np.ndarray, size: tuple[int, int], image: bool = False) -> np.ndarray:
    """Resize (N,H,W) depth through inverse depth (as SC-Depth's eval), or (N,3,H,W) images, bilinearly."""
    if tuple(x.shape[-2:]) == tuple(size):
        return x
    t = torch.from_numpy(np.ascontiguousarray(x))
    if image:
        return F.interpolate(t.float(), size=tuple(size), mode="bilinear", align_corners=False).clamp(0, 1).numpy()
    disp = F.interpolate(1.0 / t.double()[:, None], size=tuple(size), mode="bilinear", align_corners=False)
    return (1.0 / disp[:, 0]).to(t.dtype).numpy()  # float64 inside: float32 was off by up to 1e-4 relative


def _odometry(out: Path, name: str, gt: np.ndarray, poses: np.ndarray, lengths: tuple[int, ...],
              align: str = "scale") -> dict:
    """KITTI VO metrics of one sequence and its trajectory picture; an error entry if no segment fits."""
    try:
        m = odometry_metrics(gt, poses, lengths=lengths, step=10, align=align)
    except ValueError as e:
        print(f"warning: {name}: no odometry metrics: {e}", file=sys.stderr)
        return {"error": str(e)}
    gt = from_first_pose(gt)  # as odometry_metrics does, so the picture shows what was measured
    aligned, scale = align_trajectory(gt, from_first_pose(poses), align=align)
    plots.plot_trajectories(out / f"trajectory_{name}.png", gt, aligned,
                            f"{name}: t_rel {m['t_rel']:.1f}%, r_rel {m['r_rel']:.1f} deg/100m (pred x{scale:.3g})")
    return m


def _depth(gts: list[np.ndarray], preds: list[np.ndarray], garg_crop: bool) -> dict:
    """Depth metrics over all test frames (per-image means), also when sequences differ in GT size."""
    if not gts:
        return {}
    return depth_metrics(list(gts), list(preds), min_depth=1e-3, max_depth=80.0, garg_crop=garg_crop)


def eval_protocol(data: str | Path, sequences: list[str] | None, vo_lengths, align: str, garg_crop: bool) -> dict:
    """What an evaluation with these options records in ``metrics.json``'s ``protocol`` (the sequences:
    the given ones, else the names in test.txt), but for the input size, which :func:`evaluate` adds
    as ``"size": [H, W]`` once it knows it; the ablation runner compares finished runs with it."""
    names = eval_sequences(data, sequences)
    return {"align": align, "garg_crop": bool(garg_crop), "vo_lengths": [int(n) for n in vo_lengths],
            "sequences": names}


def evaluate(data: str | Path, checkpoint: str | Path, out: str | Path, sequences: list[str] | None = None,
             vo_lengths: tuple[int, ...] = DEFAULT_LENGTHS, size: tuple[int, int] | None = None,
             garg_crop: bool = False, device: str = "cpu", picture_frames: int = 4, align: str = "scale",
             tta: int = 0, tta_aug: str = "flip+zoom") -> dict:
    """Evaluate and write EVAL/; returns the metrics dict (``align``: see the module doc)."""
    if align not in ALIGNS:
        raise ValueError(f"align must be one of {ALIGNS}, got {align!r}")
    vo_lengths = check_lengths(vo_lengths)
    if not isinstance(tta, int) or isinstance(tta, bool) or tta < 0:
        raise ValueError(f"tta must be an integer >= 0 (0 or 1: off), got {tta!r}")
    if tta > 1 and tta_aug not in TTA_AUGS:
        raise ValueError(f"tta_aug must be one of {', '.join(TTA_AUGS)}, got {tta_aug!r}")
    if not isinstance(picture_frames, int) or isinstance(picture_frames, bool) or picture_frames < 0:
        raise ValueError(f"picture_frames must be an integer >= 0 (0: no depth pictures), got {picture_frames!r}")
    check_out(out)  # before the networks load and the sequences run
    dev = device_for(device, 0)
    ckpt_path = find_checkpoint(checkpoint)
    depth_net, pose_net, opts = load_networks(ckpt_path, dev)
    if size is None:
        size = opts.get("size") or (128, 416)
        try:
            check_size(size, NETWORK_MIN_SIDE)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{ckpt_path}: its options say size {size!r} ({e}); pass --size HxW") from None
    size = tuple(size)
    protocol = {**eval_protocol(data, sequences, vo_lengths, align, garg_crop), "size": [int(n) for n in size]}
    names = protocol["sequences"]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    all_gt, all_pred, odometry = [], [], {}
    for name in names:
        frames = FrameDataset(Path(data) / name, size=size, native_depth=True)
        depth, poses = predict_sequence(depth_net, pose_net, frames, dev, tta=tta, tta_aug=tta_aug)
        write_kitti_poses(out / f"{name}.txt", poses)
        seq = frames.sequence
        if seq.depth is not None:
            gt = np.stack([frames[i]["depth"][0].numpy() for i in range(len(frames))])
            depth = to_size(depth, gt.shape[-2:])  # SC-Depth's protocol: prediction resized to the GT
            all_gt.append(gt)
            all_pred.append(depth)
            if picture_frames:
                pick = np.linspace(0, len(frames) - 1, picture_frames).round().astype(int)
                images = to_size(np.stack([frames[i]["image"].numpy() for i in pick]), gt.shape[-2:], image=True)
                plots.plot_depth_comparison(out / f"depth_{name}.png", list(images.transpose(0, 2, 3, 1)),
                                            gt[pick], depth[pick], [f"{name} #{i}" for i in pick])
        if seq.poses is not None:
            odometry[name] = _odometry(out, name, seq.poses, poses, vo_lengths, align)
    result = {"depth": _depth(all_gt, all_pred, garg_crop), "odometry": odometry,
              "tta": {"n": tta, "aug": tta_aug} if tta > 1 else None,
              "protocol": protocol}
    write_json(out / "metrics.json", result)  # atomic: a stopped eval leaves no half file
    return result


def add_eval_args(p: argparse.ArgumentParser, checkpoint: bool = True) -> argparse.ArgumentParser:
    """The flags every odometry/depth eval shares: --data, --checkpoint (when it reads a run), --out,
    --sequences, --vo-lengths."""
    p.add_argument("--data", required=True, metavar="DIR", help="SC-Depth-prepared folder (required)")
    if checkpoint:
        p.add_argument("--checkpoint", required=True, metavar="RUN",
                       help="run folder (best.pt, else last.pt) or a .pt file (required)")
    p.add_argument("--out", required=True, metavar="EVAL", help="folder for metrics.json, trajectories, pictures "
                   "(required)")
    p.add_argument("--sequences", type=csv_arg, default=None, metavar="A,B",
                   help="sequences to evaluate (default: the names in test.txt)")
    p.add_argument("--vo-lengths", type=length_list_arg, default=DEFAULT_LENGTHS, metavar="L1,L2",
                   help="KITTI segment lengths in metres (short sequences need shorter ones)")
    return p


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m integrations.sc_depth eval", description=__doc__.splitlines()[0],
                                formatter_class=DefaultsHelpFormatter)
    add_eval_args(p)
    p.add_argument("--tta", type=int, default=0, metavar="N",
                   help="test-time augmentation of the depth: N copies (the frame and N-1 augmented), undone and "
                        "averaged with augundo.tta; 0 or 1: off")
    p.add_argument("--tta-aug", choices=TTA_AUGS, default="flip+zoom",
                   help="the copies' augmentation: a horizontal flip, and a zoom-in by 1.0-1.1 for flip+zoom")
    p.add_argument("--align", choices=ALIGNS, default="scale",
                   help="trajectory alignment before the odometry errors (the release's VO script: 7dof)")
    p.add_argument("--size", type=network_size_arg, default=None, metavar="HxW", help="input size (default: the run's training size)")
    p.add_argument("--garg-crop", action="store_true", help="evaluate depth inside the Garg crop")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="device")
    return p


def main(argv: list[str]) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    if a.tta < 0:
        p.error(f"--tta must be >= 0 (0 or 1: off), got {a.tta}")
    try:
        result = evaluate(a.data, a.checkpoint, a.out, a.sequences, a.vo_lengths, a.size, a.garg_crop, a.device,
                          align=a.align, tta=a.tta, tta_aug=a.tta_aug)
    except USER_ERRORS as e:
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
