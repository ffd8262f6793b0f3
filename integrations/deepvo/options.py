"""Every DeepVO training option in one place; saved as ``RUN/config.json`` next to each run.

The fields are declared with SC-Depth's :func:`integrations.sc_depth.options.option` (default, help, range
check, whether it may change on ``--resume``), and the parser is built from them the same way, so the two
trainers' command lines read alike (``--data``, ``--out``, ``--steps``, ``--batch-size``, ``--size``,
``--seed``, ``--train-sequences``, ``--max-frames``, ``--resume``, ``--config``).
"""
from __future__ import annotations

import argparse
import json
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any

from ..args import csv_arg, size_arg
from ..sc_depth.options import _flag, _shown, option
from .data import AUGS

__all__ = ["DeepVOOptions", "build_parser", "parse_train", "check_options", "resumable_options", "read_config",
           "OPTIMIZERS"]

OPTIMIZERS = ("adagrad", "adam")


@dataclass
class DeepVOOptions:
    """Options of ``python -m integrations.deepvo train`` (defaults: the paper's, at SC-Depth's frame size)."""

    data: str = option("", "SC-Depth-prepared folder with poses.txt (synthetic world or KITTI)", shown="required",
                       metavar="DIR")
    out: str = option("", "run folder (config.json, log.csv, val.csv, last.pt, best.pt)", shown="required",
                      metavar="RUN")
    aug: str = option("none", "augmentation: none, or augundo's colour + occlusion ops", choices=AUGS)
    steps: int = option(1000, "total optimisation steps", low=1, resumable=True)
    batch_size: int = option(4, "sub-sequences per step", low=1)
    min_length: int = option(5, "shortest sub-sequence, in frames", low=2)
    max_length: int = option(15, "longest sub-sequence, in frames", low=2)
    size: tuple[int, int] = option((128, 416), "frame size HxW, multiples of 32", type=size_arg, metavar="HxW")
    seed: int = option(0, "seed of the initialisation, the clips, the augmentations and dropout")
    train_sequences: list[str] | None = option(None, "sequences to train on", type=csv_arg, metavar="A,B",
                                               shown="the names in train.txt")
    max_frames: int | None = option(None, "keep the first N frames of each sequence", low=3, metavar="N",
                                    type=int, shown="all")
    width: float = option(1.0, "channel multiplier of every CNN layer (1: the paper's Table I)", above=0.0)
    hidden: int | None = option(None, "LSTM hidden units per layer (two layers)", low=1, type=int, metavar="N",
                                shown="1000 x --width")
    dropout: float = option(0.5, "dropout on the CNN features, between and after the LSTM layers", low=0.0,
                            high=0.95)
    kappa: float = option(100.0, "kappa of Eq. 5: the weight of the angles' MSE", low=0.0)
    optimizer: str = option("adagrad", "optimiser (the paper: Adagrad)", choices=OPTIMIZERS)
    lr: float = option(1e-3, "learning rate (the paper: 0.001)", above=0.0)
    pretrained: str | None = option(None, "local state_dict to start from (e.g. FlowNet weights renamed to "
                                    "cnn.*); nothing is downloaded", metavar="PATH")
    checkpoint_every: int = option(100, "write last.pt every N steps (and at the end)", low=1, resumable=True)
    val_every: int = option(50, "loss on the val sequences every N steps; 0: never", low=0, resumable=True)
    val_frames: int | None = option(None, "at most this many frames of each val sequence", low=3, type=int,
                                    metavar="N", resumable=True, shown="all")
    patience: int = option(0, "early stop after this many validations without a better loss; 0: never",
                           low=0, resumable=True)
    resume: bool = option(False, "continue exactly where RUN/last.pt left off", action="store_true", resumable=True)
    device: str = option("cpu", "device", choices=("cpu", "cuda"), resumable=True)
    progress: bool = option(True, "no progress bar", flag="--no-progress", action="store_false", resumable=True,
                            shown="a progress bar")

    @property
    def hidden_size(self) -> int:
        return self.hidden if self.hidden is not None else max(1, round(1000 * self.width))

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True)

    def save(self, path: Path) -> None:
        path.write_text(self.to_json() + "\n")


def resumable_options() -> frozenset[str]:
    return frozenset(f.name for f in fields(DeepVOOptions) if f.metadata.get("resumable"))


def read_config(path: str | Path) -> dict:
    """A run's ``config.json`` as a dict of options; ValueError naming the file if it is damaged."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{p}: no such config file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{p}: not a JSON config file ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{p}: a config file must hold a JSON object of options, got {type(data).__name__}")
    unknown = sorted(set(data) - {f.name for f in fields(DeepVOOptions)})
    if unknown:
        raise ValueError(f"{p}: unknown options {', '.join(unknown)} (not a DeepVO run's config.json?)")
    if "size" in data:
        data["size"] = tuple(data["size"])
    return data


def build_parser(defaults: dict | None = None) -> argparse.ArgumentParser:
    """The ``train`` parser, one flag per :class:`DeepVOOptions` field."""
    defaults = defaults or {}
    p = argparse.ArgumentParser(prog="python -m integrations.deepvo train",
                                description="Train DeepVO (supervised RCNN visual odometry) on ground-truth poses.")
    p.add_argument("--config", metavar="FILE", default=None,
                   help="a run's config.json whose options become the defaults; flags given here win (default: none)")
    for f in fields(DeepVOOptions):
        m = f.metadata
        default = defaults.get(f.name, f.default_factory() if f.default is MISSING else f.default)
        kw: dict[str, Any] = dict(dest=f.name, default=default, help=f"{m['help']} (default: {_shown(default, m)})")
        if m["action"]:
            kw["action"] = m["action"]
        else:
            kw["type"] = m["type"] or (type(f.default) if f.default not in (None, MISSING) else str)
            for key in ("choices", "metavar"):
                if m[key]:
                    kw[key] = m[key]
        p.add_argument(m["flag"] or _flag(f.name), **kw)
    return p


def check_options(opts: DeepVOOptions) -> list[str]:
    """Every problem with ``opts``, each naming its flag."""
    problems = []
    for f in fields(DeepVOOptions):
        v, m = getattr(opts, f.name), f.metadata
        if v is None or isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        flag = m["flag"] or _flag(f.name)
        if m["low"] is not None and v < m["low"]:
            problems.append(f"{flag} must be >= {m['low']}, got {v}")
        if m["high"] is not None and v > m["high"]:
            problems.append(f"{flag} must be <= {m['high']}, got {v}")
        if m["above"] is not None and not v > m["above"]:
            problems.append(f"{flag} must be > {m['above']}, got {v}")
    if opts.min_length > opts.max_length:
        problems.append(f"--min-length {opts.min_length} must be <= --max-length {opts.max_length}")
    if opts.max_frames is not None and opts.max_frames < opts.min_length:
        problems.append(f"--max-frames {opts.max_frames} is shorter than --min-length {opts.min_length}")
    if not opts.data:
        problems.append("--data is required (or a --config that names it)")
    if not opts.out:
        problems.append("--out is required")
    if opts.pretrained is not None and not Path(opts.pretrained).is_file():
        problems.append(f"--pretrained {opts.pretrained}: no such file")
    return problems


def parse_train(argv: list[str]) -> DeepVOOptions:
    """Parse and validate; argparse exits with status 2 and a message naming the flag on bad input."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", default=None)
    known, _ = pre.parse_known_args(argv)
    defaults = {}
    if known.config:
        try:
            defaults = read_config(known.config)
        except (FileNotFoundError, ValueError) as e:
            build_parser().error(f"--config: {e}")
        defaults = {k: v for k, v in defaults.items() if k not in ("resume", "out")}
    parser = build_parser(defaults)
    ns = vars(parser.parse_args(argv))
    ns.pop("config")
    opts = DeepVOOptions(**ns)
    problems = check_options(opts)
    if problems:
        parser.error("; ".join(problems))
    return opts
