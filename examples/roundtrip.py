"""Augment -> predict -> undo on a real photo with real depth (Middlebury Motorcycle).

    python examples/roundtrip.py            # writes examples/out/roundtrip.png (--out DIR: elsewhere)

Stands in for the network with the augmented ground-truth depth (``out["depth"]`` is warped
exactly like a prediction would be), so the undone map matches the original depth wherever
``valid`` is True up to the resampling of two warps (nearest there and back, through a rotation and
a zoom): the printed error is that round-trip error of the warp itself, a few thousandths.
"""
from __future__ import annotations

import torch
from _common import motorcycle, out_folder, rgb, save_grid

import augundo


def main(argv: list[str] | None = None) -> None:
    out_dir = out_folder(__doc__, argv)
    one = motorcycle()
    batch = {k: v.repeat(4, 1, 1, 1) if v.ndim == 4 else v.repeat(4, 1, 1) for k, v in one.items()}
    pipe = augundo.Pipeline([
        augundo.Brightness((0.6, 1.4), p=1.0), augundo.Hue((-0.1, 0.1), p=1.0),
        augundo.PatchRemoval(density=(0.002, 0.004), p=1.0), augundo.PointRemoval(rate=(0.6, 0.7), p=0.5),
        augundo.HorizontalFlip(p=0.5), augundo.Rotate((-20, 20), p=1.0), augundo.ResizeDown((0.7, 0.9), p=0.5),
    ])
    out, record = pipe(batch, generator=torch.Generator().manual_seed(3))
    pred_aug = out["depth"]  # a perfect "network" on the augmented view
    pred, valid = record.undo(pred_aug, mode="nearest")
    gt = batch["depth"]
    both = valid & (gt > 0) & (pred > 0)
    err = ((pred - gt).abs()[both] / gt[both]).mean()
    print(f"valid: {valid.float().mean():.1%} of original pixels; mean |undo - gt| / gt on valid = {err:.2e}")
    print(f"sparse points: {int((batch['sparse_depth'] > 0).sum())} in, {int((out['sparse_depth'] > 0).sum())} out")
    print("K of sample 0 after augmentation:\n", out["intrinsics"][0])
    rows = []
    for b in range(2):
        rows.append([
            ("original", rgb(batch["image"][b])), ("augmented (network input)", rgb(out["image"][b])),
            ("augmented depth = 'prediction'", pred_aug[b, 0].numpy()), ("undone", pred[b, 0].numpy()),
            ("valid", valid[b, 0].numpy()),
        ])
    path = save_grid(out_dir / "roundtrip.png", rows, "augment -> predict -> undo (Middlebury Motorcycle)")
    print("wrote", path)


if __name__ == "__main__":
    main()
