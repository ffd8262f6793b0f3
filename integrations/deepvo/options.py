"""Every DeepVO training option in one place; saved as ``RUN/config.json`` next to each run.

The fields are declared with SC-Depth's :func:`integrations.sc_depth.options.option` (default, help, range
check, whether it may change on ``--resume``), and the parser is built from them the same way, so the two
trainers' command lines read alike (``--data``, ``--out``, ``--steps``, ``--batch-size``, ``--size``,
``--seed``, ``--train-sequences``, ``--max-frames``, ``--resume``, ``--config``).
"""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from ..args import csv_arg, named_twice, size_arg
from ..sc_depth.options import option, options_parser, parse_options, quiet_options, range_problems, read_options_file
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
                      metavar="RUN", resumable=True)  # a moved or copied run folder resumes where it is
    aug: str = option("none", "augmentation: none, or augundo's colour + occlusion ops", choices=AUGS)
    steps: int = option(1000, "total optimisation steps", low=1, resumable=True)
    batch_size: int = option(4, "sub-sequences per step", low=1)
    min_length: int = option(5, "shortest sub-sequence, in frames", low=2)
    max_length: int = option(15, "longest sub-sequence, in frames", low=2)
    size: tuple[int, int] = option((128, 416), "frame size HxW, multiples of 32", type=size_arg, metavar="HxW")
    seed: int = option(0, "seed of the initialisation, the clips, the augmentations and dropout", low=0,
                       high=2**63 - 1)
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
    progress: bool = option(True, "a progress bar on stderr (--no-progress: none)", flag="--no-progress",
                            action="store_false", resumable=True)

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
    return read_options_file(DeepVOOptions, path, hint=" (not a DeepVO run's config.json?)")


def build_parser(defaults: dict | None = None) -> argparse.ArgumentParser:
    """The ``train`` parser, one flag per :class:`DeepVOOptions` field."""
    return options_parser(DeepVOOptions, "python -m integrations.deepvo train",
                          "Train DeepVO (supervised RCNN visual odometry) on ground-truth poses.", defaults)


def check_options(opts: DeepVOOptions) -> list[str]:
    """Every problem with ``opts``, each naming its flag."""
    problems = range_problems(opts)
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
    problems += [p for p in [named_twice("--train-sequences", opts.train_sequences or [])] if p]
    return problems


def parse_train(argv: list[str]) -> DeepVOOptions:
    """Parse and validate; argparse exits with status 2 and a message naming the flag on bad input."""
    return parse_options(DeepVOOptions, argv, build_parser, read_config, check_options)


def train_options(argv: list[str]) -> DeepVOOptions:
    """``argv`` parsed by train's parser, no checks beyond argparse's; a bad flag is a ValueError
    (:func:`~integrations.sc_depth.options.quiet_options`), for code that builds train command lines."""
    return quiet_options(DeepVOOptions, build_parser(), argv)
