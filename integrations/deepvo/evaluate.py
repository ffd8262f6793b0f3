"""Evaluate a DeepVO run: visual odometry on the test sequences, the LSTM state carried along.

``python -m integrations.deepvo eval --data DIR --checkpoint RUN --out EVAL [--sequences a,b]
[--vo-lengths 10,20,...] [--align none,scale,7dof] [--device cpu|cuda]``

Each test sequence runs through the network in chunks of ``--chunk`` frames; a chunk starts from the
last frame of the one before and from its LSTM state, so the result is that of one pass over the whole
sequence (batch norm in eval mode). The relative poses are chained from frame 0 into a camera-to-world
trajectory. DeepVO predicts metric translations, so ``--align none`` is meaningful; the default reports
none, scale (SC-Depth's protocol) and 7dof. The files are those of every VO eval here
(:mod:`integrations.odometry`): ``EVAL/<seq>.txt``, ``EVAL/metrics.json``, ``EVAL/trajectory_<seq>.png``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ..args import DefaultsHelpFormatter, check_lengths
from ..odometry import align_list_arg, check_aligns, check_out, print_summary, write_outputs
from ..sc_depth.cli import user_errors_as_one_line
from ..sc_depth.distributed import device_for
from ..sc_depth.evaluate import DEFAULT_LENGTHS, add_eval_args, find_checkpoint
from ..sc_depth.runfiles import first_line, load_weights, read_checkpoint
from ..world.layout import eval_sequences, read_sequence
from .data import load_frames, vectors_to_poses
from .model import DeepVO

__all__ = ["load_network", "predict_sequence", "evaluate", "main"]


def load_network(path: Path, device: torch.device) -> tuple[DeepVO, dict]:
    """The network of a DeepVO checkpoint (best.pt / last.pt), in eval mode, and its options."""
    ckpt = read_checkpoint(path, ())
    o = ckpt.get("options") if isinstance(ckpt.get("options"), dict) else {}
    if "model" not in ckpt or "kappa" not in o or "width" not in o:
        raise ValueError(f"{path}: not a DeepVO checkpoint (an SC-Depth run?); train one with "
                         "python -m integrations.deepvo train")
    try:
        hidden = o.get("hidden") or max(1, round(1000 * o["width"]))
        net = DeepVO(tuple(o["size"]), o["width"], hidden, o.get("dropout", 0.0)).to(device)
    except (TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"{path}: its options cannot build a DeepVO network ({first_line(e)})") from None
    load_weights(net, ckpt["model"], path, "model")
    return net.eval(), o


@torch.inference_mode()
def predict_sequence(net: DeepVO, frames: torch.Tensor, device: torch.device, chunk: int = 32) -> np.ndarray:
    """(N, 3, H, W) frames -> (N, 4, 4) camera-to-world poses, one LSTM pass over the whole sequence."""
    if chunk < 2:
        raise ValueError(f"chunk must be >= 2 frames, got {chunk}")
    vectors, state = [], None
    for s in range(0, frames.shape[0] - 1, chunk - 1):
        part = frames[s:s + chunk].to(device)[None]
        if part.shape[1] < 2:
            break
        out, state = net(part, state)
        vectors.append(out[0].double().cpu())
    return vectors_to_poses(torch.cat(vectors).numpy())


def evaluate(data: str | Path, checkpoint: str | Path, out: str | Path, sequences: list[str] | None = None,
             vo_lengths: tuple[int, ...] = DEFAULT_LENGTHS, aligns: tuple[str, ...] = ("none", "scale", "7dof"),
             device: str = "cpu", chunk: int = 32) -> dict:
    """Evaluate and write EVAL/; returns the metrics dict."""
    vo_lengths, aligns = check_lengths(vo_lengths), check_aligns(aligns)
    check_out(out)
    dev = device_for(device, 0)
    path = find_checkpoint(checkpoint)
    net, opts = load_network(path, dev)
    size = tuple(opts["size"])
    names = eval_sequences(data, sequences)
    trajectories = {}
    for name in names:
        seq = read_sequence(Path(data) / name)
        trajectories[name] = (seq.poses, predict_sequence(net, load_frames(seq, size), dev, chunk))
    extra = {"method": "deepvo", "checkpoint": str(path), "aug": opts.get("aug"), "width": opts["width"],
             "hidden": net.hidden, "size": list(size)}
    return write_outputs(out, trajectories, tuple(vo_lengths), tuple(aligns), extra)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m integrations.deepvo eval", description=__doc__.splitlines()[0],
                                formatter_class=DefaultsHelpFormatter)
    add_eval_args(p)
    p.add_argument("--align", type=align_list_arg, default=("none", "scale", "7dof"), metavar="A,B",
                   help="trajectory alignments (none, scale, 7dof, 6dof), the first one in metrics.json's "
                        "'odometry' and the pictures")
    p.add_argument("--chunk", type=int, default=32, metavar="N", help="frames per forward pass (state carried)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="device")
    return p


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    return user_errors_as_one_line(lambda: print_summary(
        evaluate(a.data, a.checkpoint, a.out, a.sequences, a.vo_lengths, a.align, a.device, a.chunk), a.out))
