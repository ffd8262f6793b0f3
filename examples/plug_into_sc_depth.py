"""AugUndo in an SC-Depth-style training loop: the few lines that change.

SC-SfMLearner-Release's ``train.py`` computes, per batch::

    tgt_depth, ref_depths = compute_depth(disp_net, tgt_img, ref_imgs)
    poses, poses_inv = compute_pose_with_inv(pose_net, tgt_img, ref_imgs)
    loss_1, loss_3 = compute_photo_and_geometry_loss(tgt_img, ref_imgs, intrinsics, tgt_depth, ref_depths,
                                                     poses, poses_inv, ...)

With AugUndo three things change, marked (1) (2) (3) below: (1) the depth network sees augmented
frames, (2) its depth is undone with the record, back onto the original frames, and (3) the loss is
masked by the undo's validity. The pose network and the loss keep the original frames and K.

Runs on the project's networks and one batch of the embedded synthetic world:

    python examples/plug_into_sc_depth.py
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import augundo  # noqa: E402
from integrations.sc_depth.model import DispResNet, PoseResNet, total_loss  # noqa: E402
from integrations.world import render_world  # noqa: E402
from integrations.world.layout import TripletDataset  # noqa: E402


def compute_pose_with_inv(pose_net, tgt_img, ref_imgs):
    """As released: pose_net(tgt, ref) and pose_net(ref, tgt), two forward passes."""
    return [pose_net(tgt_img, r) for r in ref_imgs], [pose_net(r, tgt_img) for r in ref_imgs]


def augundo_step(disp_net, pose_net, optimizer, batch, pipe, generator, augment_refs=False):
    tgt_img, ref_imgs, intrinsics = batch["image"], list(batch["ref_images"].unbind(1)), batch["intrinsics"]
    frames = [tgt_img, *ref_imgs] if augment_refs else [tgt_img]

    # (1) augment the depth network's inputs (AugUndo's Algorithm 1 augments I_t only); one record for all
    out, record = pipe({"image": torch.cat(frames)}, generator=generator)
    inputs = list(out["image"].chunk(len(frames))) + ref_imgs[len(frames) - 1:]
    depths = [1.0 / disp_net(x)[0] for x in inputs]  # finest scale, as the release's --num-scales 1

    # (2) undo: warp each augmented frame's depth back onto its original frame; `valid` marks what is known
    undone, valid = record.undo(torch.cat(depths[: len(frames)]))
    depths[: len(frames)] = undone.chunk(len(frames))
    valids = list(valid.chunk(len(frames))) + [None] * (len(inputs) - len(frames))

    # the pose network and the loss see the original frames and intrinsics, exactly as released
    poses, poses_inv = compute_pose_with_inv(pose_net, tgt_img, ref_imgs)

    # (3) the loss, masked by the undo's validity (photometric: in view AND target valid AND auto-mask)
    loss, terms = total_loss(tgt_img, ref_imgs, depths[0], depths[1:], poses, poses_inv, intrinsics,
                             valids[0], ref_valids=valids[1:], min_valid=1000)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    return {k: float(v) for k, v in {"loss": loss.detach(), **terms}.items()}


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)  # --help; no options
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        world = render_world(Path(tmp) / "world", sequences=1, frames=6, size=(64, 224), seed=0, progress=False)
        data = TripletDataset(world, "train", size=(64, 224))
        batch = torch.utils.data.default_collate([data[i] for i in range(4)])
    disp_net, pose_net = DispResNet(18), PoseResNet(18)
    optimizer = torch.optim.Adam([*disp_net.parameters(), *pose_net.parameters()], lr=1e-4)
    pipe, generator = augundo.preset("kitti-mono"), torch.Generator().manual_seed(0)
    for step in range(2):
        terms = augundo_step(disp_net, pose_net, optimizer, batch, pipe, generator)
        print(f"step {step + 1}: " + "  ".join(f"{k} {v:.4f}" for k, v in terms.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
