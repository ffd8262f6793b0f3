"""Wrap an existing DataLoader: augmentation runs on the batch, where the model runs.

    python examples/wrap_dataloader.py

Any iterable of batches works: dicts, or tuples with ``keys=`` naming their entries.
"""
from __future__ import annotations

import argparse
import sys

import torch
from _common import motorcycle
from torch.utils.data import DataLoader, Dataset

import augundo


class Crops(Dataset):
    """Eight 128x192 crops of the motorcycle scene, as (image, sparse_depth, intrinsics, depth) tuples."""

    def __init__(self) -> None:
        self.scene = motorcycle()

    def __len__(self) -> int:
        return 8

    def __getitem__(self, i: int):
        y, x = 16 * (i % 4), 24 * (i // 4)
        k = self.scene["intrinsics"][0].clone()
        k[0, 2] -= x
        k[1, 2] -= y
        crop = (slice(None), slice(y, y + 128), slice(x, x + 192))
        s = self.scene
        return s["image"][0][crop], s["sparse_depth"][0][crop], k, s["depth"][0][crop]


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)  # --help; no options
    loader = DataLoader(Crops(), batch_size=4)
    device = "cuda" if torch.cuda.is_available() else "cpu"
    pipe = augundo.preset("kitti-completion")
    for step, (out, record, batch) in enumerate(
        augundo.wrap(loader, pipe, device=device, keys=("image", "sparse_depth", "intrinsics", "depth"), generator=0)
    ):
        # stand-in for model(out["image"], out["sparse_depth"]): the augmented ground truth
        pred_aug = out["depth"].clone().requires_grad_()
        pred, valid = record.undo(pred_aug, mode="nearest")  # back in the original frame
        target = batch["depth"]  # the loss uses the ORIGINAL depth / images / K
        mask = valid & (target > 0) & (pred > 0)
        loss = (pred - target).abs()[mask].mean()
        loss.backward()
        print(f"batch {step}: zoom {record.zoom.numpy().round(2)}, valid {valid.float().mean():.1%}, "
              f"L1(undo(augmented depth), depth) on valid pixels {loss.item():.4f} m, "
              f"grad reaches the prediction: {pred_aug.grad is not None}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
