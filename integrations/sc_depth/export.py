"""``python -m integrations.sc_depth export --checkpoint RUN --out FILE [--shrink]``: a run's networks in one file.

Without ``--shrink`` FILE holds the dense weights, zeros at the pruned positions (what ``last.pt``
holds). With ``--shrink`` (filter pruning only) the removed filters, their BatchNorm entries and the
input channels that read them are deleted, so the networks are really smaller and faster
(:mod:`.pruning.shrink`; the outputs stay those of the masked networks). FILE loads with
:func:`integrations.sc_depth.pruning.shrink.build_networks` and with ``eval --checkpoint FILE``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch

from ..args import DefaultsHelpFormatter
from ..loop import check_out
from .cli import user_errors_as_one_line
from .model.networks import DispResNet, PoseResNet
from .pruning.admm import layer_tensors
from .pruning.layers import prunable_layers
from .pruning.shrink import NET_KEYS, kept_channels, shrink
from .runfiles import atomic_write, checkpoint_layers, checkpoint_options, load_weights, read_checkpoint

__all__ = ["export", "main"]

FORMAT = "sc_depth-export-1"


def _checkpoint_path(path: str | Path) -> Path:
    p = Path(path)
    return p / "last.pt" if p.is_dir() else p


def export(checkpoint: str | Path, out: str | Path, shrink_filters: bool = False) -> dict:
    """Write the export file; returns it (``channels``: the kept filters per shrunk layer, or None).

    Raises:
        FileNotFoundError: no such checkpoint.
        ValueError: naming the file, when it is damaged, not a run's checkpoint (an export file
            itself: export from the run), or, with ``shrink_filters``, not filter-pruned; or when
            ``out`` is a folder or the checkpoint itself.
        FileExistsError: a file stands where ``out``'s folder would be.
    """
    path = _checkpoint_path(checkpoint)
    out = Path(out)
    if out.is_dir():
        raise ValueError(f"--out {out} is a folder; name the file to write")
    check_out(out, file=True)
    if out.resolve() == path.resolve():  # the export would replace the run's checkpoint, which --resume needs
        raise ValueError(f"--out {out} is the checkpoint it exports ({path}); name another file")
    ckpt = read_checkpoint(path, ("depth_net", "pose_net"))
    if ckpt.get("format") == FORMAT:
        raise ValueError(f"{path}: already an export file; export from the run folder or its last.pt")
    opts = checkpoint_options(ckpt, path)
    nets = {"depth_net": DispResNet(checkpoint_layers(ckpt, path)), "pose_net": PoseResNet(18)}
    for k, net in nets.items():
        load_weights(net, ckpt[k], path, k)
    pruning = ckpt.get("pruning")
    if pruning is not None and not isinstance(pruning, dict):
        raise ValueError(f"{path}: its 'pruning' entry is a {type(pruning).__name__}, not a pruning state: "
                         "the file is damaged or not an SC-Depth checkpoint")
    channels = None
    if shrink_filters:
        if pruning is None or pruning.get("method") != "filter" or pruning.get("phase") != "finetune":
            what = "not pruned" if pruning is None else f"--prune {pruning.get('method')}, phase {pruning.get('phase')}"
            raise ValueError(f"--shrink needs a filter-pruned run after hard pruning; {path} is {what}")
        channels = _kept(pruning.get("masks"), nets, path)
        for net_name, kept in channels.items():
            shrink(nets[NET_KEYS[net_name]], kept)
    result = {"format": FORMAT, "options": opts, "step": ckpt.get("step"), "channels": channels,
              "pruning": None if pruning is None else {"method": pruning.get("method"), "phase": pruning.get("phase")},
              **{k: n.state_dict() for k, n in nets.items()}}
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda f: torch.save(result, f))
    result["parameters"] = {k: sum(p.numel() for p in n.parameters()) for k, n in nets.items()}
    return result


def _kept(masks: object, nets: dict[str, torch.nn.Module], path: Path) -> dict[str, dict[str, list[int]]]:
    """The kept filters of each pruned layer; ValueError naming the file when the masks are missing,
    name no pruned layer of the networks, or have another shape than that layer's weight (the
    checks of a pruning resume, :func:`~.pruning.admm.layer_tensors`)."""
    weights = {ly.name: ly.conv.weight for ly in prunable_layers({n: nets[k] for n, k in NET_KEYS.items()})}
    try:
        masks = layer_tensors(masks, "masks", weights, every=False)
    except ValueError as e:
        raise ValueError(f"{path}: its pruning state: {e}: the file is damaged") from None
    if not masks:
        raise ValueError(f"{path}: its pruning state has no masks: the file is damaged")
    return kept_channels(masks)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m integrations.sc_depth export", description=__doc__.splitlines()[0],
                                formatter_class=DefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, metavar="RUN", help="run folder (its last.pt) or a .pt file (required)")
    p.add_argument("--out", required=True, metavar="FILE", help="the export file to write (required)")
    p.add_argument("--shrink", action="store_true",
                   help="filter pruning: delete the removed filters and the channels that read them")
    return p


def main(argv: list[str]) -> int:
    a = build_parser().parse_args(argv)

    def work() -> None:
        result = export(a.checkpoint, a.out, a.shrink)
        sizes = ", ".join(f"{k} {v:,} parameters" for k, v in result["parameters"].items())
        print(f"wrote {a.out} ({'shrunk' if result['channels'] else 'dense with zeros'}: {sizes})")

    return user_errors_as_one_line(work)
