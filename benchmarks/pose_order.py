"""Is a run in the degenerate phase? Probe its checkpoint: does the pose network use the frames' order?

For every 4th frame t of a training sequence, compares ``pose_net(I_t, I_t+1)`` and the reversed
pair ``pose_net(I_t+1, I_t)`` with the ground-truth relative translation (cosines: +1 and +1 for a
pose network that reads the order; +1 and -1, or -1 and +1, for one that predicts the same motion for
both orders), and the rank correlation of the predicted depth with the ground truth on the
validation frames (negative: an inverted depth). See docs/training.md, "The degenerate early phase".

    python benchmarks/pose_order.py --run runs/augundo --data data/world [--sequence seq_00]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from integrations.sc_depth.cli import user_errors_as_one_line  # noqa: E402
from integrations.sc_depth.evaluate import find_checkpoint, load_networks  # noqa: E402
from integrations.world.layout import FrameDataset, validation_frames  # noqa: E402


def _ranks(x: np.ndarray) -> np.ndarray:
    r = np.empty(len(x))
    r[np.argsort(x, kind="stable")] = np.arange(len(x))
    return r


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Rank correlation (ties broken by order; fine for continuous depths)."""
    return float(np.corrcoef(_ranks(a), _ranks(b))[0, 1])


@torch.no_grad()
def probe(run: str, data: str, sequence: str) -> dict:
    depth_net, pose_net, opts = load_networks(find_checkpoint(run), torch.device("cpu"))
    size = tuple(opts.get("size", (128, 416)))
    frames = FrameDataset(Path(data) / sequence, size=size)
    if frames.sequence.poses is None:
        raise ValueError(f"{Path(data) / sequence}: no poses.txt, nothing to compare with")
    idx = list(range(0, len(frames) - 1, 4))
    a = torch.stack([frames[i]["image"] for i in idx])
    b = torch.stack([frames[i + 1]["image"] for i in idx])
    forward, backward = pose_net(a, b)[:, :3].numpy(), pose_net(b, a)[:, :3].numpy()
    poses = frames.sequence.poses
    gt = np.stack([(np.linalg.inv(poses[i + 1]) @ poses[i])[:3, 3] for i in idx])  # points of t in t+1

    def cos(t, g):
        return float(((t * g).sum(1) / (np.linalg.norm(t, axis=1) * np.linalg.norm(g, axis=1))).mean())

    def vec(v):
        return "(" + ", ".join(f"{x:+.4f}" for x in v.mean(0)) + ")"

    out = {"t(t, t+1)": vec(forward), "t(t+1, t)": vec(backward),
           "gt(t, t+1)": vec(gt), "cos(t, t+1)": cos(forward, gt),
           "cos(t+1, t)": cos(backward, -gt)}
    val = validation_frames(data, size, 32)
    if val is not None:
        pred = np.concatenate([(1 / depth_net(torch.stack([val[i]["image"]]))[0])[:, 0].numpy() for i in range(len(val))])
        gtd = np.stack([val[i]["depth"][0].numpy() for i in range(len(val))])
        keep = (gtd > 0) & (gtd < 80)
        out["val depth rank correlation"] = spearman(pred[keep], gtd[keep])
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="run folder or .pt file")
    p.add_argument("--data", required=True, help="the run's data folder (with poses.txt and depth)")
    p.add_argument("--sequence", default="seq_00", help="a training sequence (default seq_00)")
    a = p.parse_args(argv)

    def work() -> None:
        for k, v in probe(a.run, a.data, a.sequence).items():
            print(f"{k:<28} {v:+.3f}" if isinstance(v, float) else f"{k:<28} {v}")

    return user_errors_as_one_line(work)  # a wrong --run or --data: one line


if __name__ == "__main__":
    sys.exit(main())
