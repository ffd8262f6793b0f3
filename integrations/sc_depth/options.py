"""Every training option in one place; saved as ``RUN/config.json`` next to each run."""
from __future__ import annotations

import argparse
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

AUG_MODES = ("none", "standard", "naive", "augundo")


def parse_size(text: str) -> tuple[int, int]:
    """``"HxW"`` -> (H, W), both positive multiples of 32 (the ResNet's stride)."""
    try:
        h, w = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like 128x416, got {text!r}") from None
    if h <= 0 or w <= 0 or h % 32 or w % 32:
        raise argparse.ArgumentTypeError(f"--size {h}x{w}: both sides must be positive multiples of 32")
    return h, w


def _yes_no(text: str) -> bool:
    value = str(text).strip().lower()
    if value not in ("yes", "no"):
        raise argparse.ArgumentTypeError(f"expected yes or no, got {text!r}")
    return value == "yes"


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


@dataclass
class TrainOptions:
    """Options of ``python -m integrations.sc_depth train`` (defaults: SC-Depth v1's release)."""

    data: str = ""
    out: str = ""
    aug: str = "augundo"
    preset: str = "kitti-mono"
    disable: list[str] = field(default_factory=list)
    augment_refs: bool = True
    steps: int = 1000
    batch_size: int = 4
    size: tuple[int, int] = (128, 416)
    seed: int = 0
    train_sequences: list[str] | None = None
    max_frames: int | None = None
    checkpoint_every: int = 100
    val_every: int = 100
    val_frames: int = 32
    resume: bool = False
    device: str = "cpu"
    lr: float = 1e-4
    num_layers: int = 18
    pretrained: str | None = None
    photo_weight: float = 1.0
    smooth_weight: float = 0.1
    geometry_weight: float = 0.5
    num_scales: int = 1
    align_corners: bool = False
    min_valid: int = 10000
    workers: int = 0
    max_bad_steps: int = 5
    progress: bool = True

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True)

    def save(self, path: Path) -> None:
        path.write_text(self.to_json() + "\n")


def build_parser() -> argparse.ArgumentParser:
    d = TrainOptions()
    p = argparse.ArgumentParser(prog="python -m integrations.sc_depth train",
                                description="Train SC-Depth v1 with none|standard|naive|augundo augmentation.")
    p.add_argument("--data", required=True, help="SC-Depth-prepared folder (synthetic world or KITTI)")
    p.add_argument("--out", required=True, help="run folder (config.json, log.csv, last.pt, best.pt)")
    p.add_argument("--aug", choices=AUG_MODES, default=d.aug)
    p.add_argument("--preset", default=d.preset, help="augundo preset for naive/augundo (default kitti-mono)")
    p.add_argument("--disable", type=_csv, default=[], metavar="CODES", help="paper codes to disable, e.g. ROT,TRN")
    p.add_argument("--augment-refs", type=_yes_no, default=d.augment_refs, metavar="yes|no",
                   help="augundo: augment the reference frames' depth-net inputs too (yes) or only the target's "
                        "(no, AugUndo's Algorithm 1)")
    p.add_argument("--steps", type=int, default=d.steps, help="total optimisation steps")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--size", type=parse_size, default=d.size, metavar="HxW")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--train-sequences", type=_csv, default=None, metavar="A,B", help="override train.txt")
    p.add_argument("--max-frames", type=int, default=None, help="keep the first N frames of each sequence")
    p.add_argument("--checkpoint-every", type=int, default=d.checkpoint_every)
    p.add_argument("--val-every", type=int, default=d.val_every, help="validate on val (with GT) every N steps; 0: never")
    p.add_argument("--val-frames", type=int, default=d.val_frames, help="at most this many val frames")
    p.add_argument("--resume", action="store_true", help="continue exactly where RUN/last.pt left off")
    p.add_argument("--device", choices=("cpu", "cuda"), default=d.device)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--num-layers", type=int, choices=(18, 50), default=d.num_layers)
    p.add_argument("--pretrained", default=None, metavar="PATH", help="local torchvision ImageNet ResNet state_dict")
    p.add_argument("--photo-weight", type=float, default=d.photo_weight)
    p.add_argument("--smooth-weight", type=float, default=d.smooth_weight)
    p.add_argument("--geometry-weight", type=float, default=d.geometry_weight)
    p.add_argument("--num-scales", type=int, default=d.num_scales, help="depth scales in the loss (release: 1)")
    p.add_argument("--align-corners", action="store_true", help="fix inverse_warp's half-pixel quirk")
    p.add_argument("--min-valid", type=int, default=d.min_valid,
                   help="mean_on_mask threshold: fewer valid pixels give a zero term (release: 10000)")
    p.add_argument("--workers", type=int, default=d.workers, help="DataLoader workers")
    p.add_argument("--max-bad-steps", type=int, default=d.max_bad_steps,
                   help="stop after this many non-finite losses in a row")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    return p


def parse_train(argv: list[str]) -> TrainOptions:
    """Parse and validate; argparse exits with status 2 and a message on bad flags."""
    parser = build_parser()
    ns = parser.parse_args(argv)
    opts = TrainOptions(**vars(ns))
    problems = []
    if opts.steps < 1:
        problems.append("--steps must be >= 1")
    if opts.batch_size < 1:
        problems.append("--batch-size must be >= 1")
    if opts.checkpoint_every < 1:
        problems.append("--checkpoint-every must be >= 1")
    for flag, value, low in (("--num-scales", opts.num_scales, 1), ("--val-frames", opts.val_frames, 1),
                             ("--max-bad-steps", opts.max_bad_steps, 1), ("--workers", opts.workers, 0),
                             ("--min-valid", opts.min_valid, 0), ("--val-every", opts.val_every, 0)):
        if value < low:
            problems.append(f"{flag} must be >= {low}, got {value}")
    if opts.num_scales > 4:
        problems.append(f"--num-scales must be <= 4 (the decoder's scales), got {opts.num_scales}")
    if not opts.lr > 0:
        problems.append(f"--lr must be > 0, got {opts.lr}")
    if opts.max_frames is not None and opts.max_frames < 3:
        problems.append("--max-frames must be >= 3 (a triplet needs 3 frames)")
    if opts.pretrained is not None and not Path(opts.pretrained).is_file():
        problems.append(f"--pretrained {opts.pretrained}: no such file")
    if opts.aug in ("naive", "augundo"):
        import augundo

        try:
            augundo.preset(opts.preset, disable=opts.disable)
        except ValueError as e:
            problems.append(f"--preset/--disable: {e}")
    if problems:
        parser.error("; ".join(problems))
    return opts
