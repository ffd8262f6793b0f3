"""How many target pixels reach the photometric mean: the joint mask against the target-only mask.

On the same batches and the same (initial) weights, for ``none`` and ``augundo``:

- ``valid_frac``: target pixels whose undone depth is valid (1 for ``none``);
- ``photo_frac``: target pixels in the photometric mean of the target <- ref terms with the current
  mask (in view AND target validity AND auto-mask, eroded for SSIM);
- ``joint_frac``: the same with the earlier mask, which also required the *reference's* undone
  depth to be valid at the warped location.

The undo should cost no more than its own invalid pixels: photo_frac >= valid_frac x none's photo_frac.

    python benchmarks/loss_masks.py --data data/world --size 64x224 --batch-size 4 --batches 8

The joint mask differs from the current one only where a reference's undone depth can be invalid,
i.e. with the references augmented (``--augment-refs yes``, this script's default; the trainer's
default is ``no``, under which both masks keep the same pixels).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from integrations.args import yes_no_arg  # noqa: E402
from integrations.sc_depth.cli import user_errors_as_one_line  # noqa: E402
from integrations.sc_depth.model.geometry import sample_validity, warp_with_grid  # noqa: E402
from integrations.sc_depth.model.losses import _erode3  # noqa: E402
from integrations.sc_depth.model.networks import normalize_image  # noqa: E402
from integrations.sc_depth.modes import Snippet, make_views  # noqa: E402
from integrations.sc_depth.options import TrainOptions, parse_size  # noqa: E402
from integrations.sc_depth.trainer import Trainer  # noqa: E402


@torch.no_grad()
def joint_fraction(t: Trainer, batch: dict, generator: torch.Generator) -> float:
    """photo_frac under the earlier joint mask, for one batch (views drawn from ``generator``)."""
    views = make_views(t.opts.aug, Snippet.from_batch(batch, t.device), t.pipe, generator,
                       augment_refs=t.opts.augment_refs)
    pred = t.predict(views)
    depths, valids, poses = pred.depths, pred.valids, pred.poses
    tgt = normalize_image(views.loss.tgt)
    fracs = []
    for k, ref in enumerate(views.loss.refs):
        ref = normalize_image(ref)
        warped, in_view, _, _, grid = warp_with_grid(ref, depths[0][0], depths[1 + k][0], poses[k], views.loss.K,
                                                     align_corners=t.opts.align_corners)
        keep = ((tgt - warped).abs().clamp(0, 1).mean(1, keepdim=True) < (tgt - ref).abs().mean(1, keepdim=True))
        mask = in_view.bool() & keep
        if valids[0] is not None:
            mask &= valids[0] & _erode3(valids[0])
        if valids[1 + k] is not None:
            mask &= sample_validity(valids[1 + k], grid, align_corners=t.opts.align_corners)
        fracs.append(mask.float().mean())
    return float(torch.stack(fracs).mean())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True)
    p.add_argument("--size", type=parse_size, default=(64, 224))
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--batches", type=int, default=8)
    p.add_argument("--preset", default="kitti-mono")
    p.add_argument("--train-sequences", default=None)
    p.add_argument("--augment-refs", type=yes_no_arg, default=True, metavar="yes|no",
                   help="augundo's references augmented too (default: yes; with no, every reference depth is "
                        "valid and the joint mask equals the current one)")
    a = p.parse_args(argv)
    return user_errors_as_one_line(lambda: measure(a))  # a wrong --data: one line


def measure(a: argparse.Namespace) -> None:
    """The table: each batch's loss-mask fractions under none and augundo, then mean and min."""
    seqs = a.train_sequences.split(",") if a.train_sequences else None
    with tempfile.TemporaryDirectory() as tmp:
        trainers = {mode: Trainer(TrainOptions(data=a.data, out=str(Path(tmp) / mode), aug=mode, size=a.size,
                                               batch_size=a.batch_size, preset=a.preset, train_sequences=seqs,
                                               val_every=0, progress=False, min_valid=1000,
                                               augment_refs=a.augment_refs))
                    for mode in ("none", "augundo")}
        init = {n: {k: v.clone() for k, v in getattr(trainers["none"], n).state_dict().items()}
                for n in ("depth_net", "pose_net")}
        batches = trainers["none"].batches()
        print("batch  none.photo_frac  augundo.valid_frac  augundo.photo_frac  augundo.joint_frac  "
              "valid_frac*none.photo_frac")
        rows = []
        for i in range(a.batches):
            batch = next(batches)
            out = {}
            for mode, t in trainers.items():
                for n in ("depth_net", "pose_net"):
                    getattr(t, n).load_state_dict(init[n])  # the same weights for every batch and mode
                state = t.aug_generator.get_state()
                joint = joint_fraction(t, batch, torch.Generator().set_state(state))
                for n in ("depth_net", "pose_net"):  # BatchNorm statistics moved in the forward pass
                    getattr(t, n).load_state_dict(init[n])
                t.aug_generator.set_state(state)  # train_step draws the same views as joint_fraction
                stats = t.train_step(batch)
                out[mode] = (stats["valid_frac"], stats["photo_frac"], joint)
            row = (out["none"][1], out["augundo"][0], out["augundo"][1], out["augundo"][2],
                   out["augundo"][0] * out["none"][1])
            rows.append(row)
            print(f"{i:5d}  " + "  ".join(f"{v:17.3f}" for v in row))
        mean = [sum(c) / len(c) for c in zip(*rows)]
        print("mean   " + "  ".join(f"{v:17.3f}" for v in mean))
        print("min    " + "  ".join(f"{min(c):17.3f}" for c in zip(*rows)))


if __name__ == "__main__":
    sys.exit(main())
