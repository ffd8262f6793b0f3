"""``python -m integrations.sc_depth export --checkpoint RUN --out FILE [--shrink]``: a run's networks in one file.

Without ``--shrink`` FILE holds the dense weights, zeros at the pruned positions (what ``last.pt``
holds). With ``--shrink`` (filter pruning only) the removed filters, their BatchNorm entries and the
input channels that read them are deleted, so the networks are really smaller and faster
(:mod:`.pruning.shrink`; the outputs stay those of the masked networks). FILE loads with
:func:`integrations.sc_depth.pruning.shrink.build_networks` and with ``eval --checkpoint FILE``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from .model.networks import DispResNet, PoseResNet
from .pruning.shrink import NET_KEYS, kept_channels, shrink
from .runfiles import atomic_write, read_checkpoint

__all__ = ["export", "main"]

FORMAT = "sc_depth-export-1"


def _checkpoint_path(path: str | Path) -> Path:
    p = Path(path)
    return p / "last.pt" if p.is_dir() else p


def export(checkpoint: str | Path, out: str | Path, shrink_filters: bool = False) -> dict:
    """Write the export file; returns it (``channels``: the kept filters per shrunk layer, or None)."""
    path = _checkpoint_path(checkpoint)
    ckpt = read_checkpoint(path, ("depth_net", "pose_net"))
    opts = ckpt.get("options", {})
    pruning = ckpt.get("pruning")
    channels = None
    nets = {"depth_net": DispResNet(int(opts.get("num_layers", 18))), "pose_net": PoseResNet(18)}
    for k, net in nets.items():
        net.load_state_dict(ckpt[k])
    if shrink_filters:
        if pruning is None or pruning.get("method") != "filter" or pruning.get("phase") != "finetune":
            what = "not pruned" if pruning is None else f"--prune {pruning.get('method')}, phase {pruning.get('phase')}"
            raise ValueError(f"--shrink needs a filter-pruned run after hard pruning; {path} is {what}")
        channels = kept_channels(pruning["masks"])
        for net_name, kept in channels.items():
            shrink(nets[NET_KEYS[net_name]], kept)
    result = {"format": FORMAT, "options": opts, "step": ckpt.get("step"), "channels": channels,
              "pruning": None if pruning is None else {"method": pruning.get("method"), "phase": pruning.get("phase")},
              **{k: n.state_dict() for k, n in nets.items()}}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda f: torch.save(result, f))
    result["parameters"] = {k: sum(p.numel() for p in n.parameters()) for k, n in nets.items()}
    return result


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m integrations.sc_depth export", description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, metavar="RUN", help="run folder (its last.pt) or a .pt file (required)")
    p.add_argument("--out", required=True, metavar="FILE", help="the export file to write (required)")
    p.add_argument("--shrink", action="store_true",
                   help="filter pruning: delete the removed filters and the channels that read them")
    return p


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)
    try:
        result = export(a.checkpoint, a.out, a.shrink)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    sizes = ", ".join(f"{k} {v:,} parameters" for k, v in result["parameters"].items())
    print(f"wrote {a.out} ({'shrunk' if result['channels'] else 'dense with zeros'}: {sizes})")
    return 0
