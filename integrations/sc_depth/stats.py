"""The statistics of one training step, named once: the columns of log.csv and val.csv.

Beside the loss terms and the mask fractions, ``log.csv`` carries the diagnostics of the degenerate
early phase (docs/training.md): the predicted translation's norm, its forward component read from
the order of the frames (``t_fwd``) and the part that ignores the order (``t_blind``), and the
target depth's range.
"""
from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import Tensor

from .runfiles import read_log

__all__ = ["STEP_STATS", "LOG_FIELDS", "VAL_FIELDS", "diagnostics", "step_stats", "trapped", "trapped_count"]

STEP_STATS = ("loss", "photo", "smooth", "geometry", "valid_frac", "photo_frac", "auto_frac",
              "t_norm", "t_fwd", "t_blind", "depth_min", "depth_med", "depth_max")
LOG_FIELDS = ["step", *STEP_STATS, "skipped", "lr", "admm_gap", "rho"]  # admm_gap, rho: empty outside ADMM
VAL_FIELDS = ["step", "abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "scale"]  # val.csv


@torch.no_grad()
def diagnostics(depth: Tensor, poses: list[Tensor]) -> list[Tensor]:
    """t_norm, t_fwd, t_blind, depth min / median / max of a step (see STEP_STATS).

    Args:
        depth: (B, 1, H, W) the target depth (finest scale, undone).
        poses: per ref (t-1, t+1), the (B, 6) target -> ref poses.

    Points come closer in the next frame of a camera moving forward, so tz(t -> t+1) < 0 < tz(t -> t-1).
    ``t_fwd`` = (tz(t -> t-1) - tz(t -> t+1)) / 2 is the forward motion the pose net reads from the
    order of its inputs (> 0 moving forward, ~0 when it collapses or ignores the order); ``t_blind`` =
    (tz(t -> t-1) + tz(t -> t+1)) / 2 is the part that ignores the order (~0 for a pose net that uses
    it; < 0 when it predicts "forward" for both refs). NaN without two refs.
    """
    t = torch.stack([p[:, :3] for p in poses])  # (refs, B, 3)
    t_norm = t.norm(dim=-1).mean()
    nan = t_norm.new_tensor(float("nan"))
    two = len(poses) >= 2
    t_fwd = (t[0, :, 2] - t[-1, :, 2]).mean() / 2 if two else nan
    t_blind = (t[0, :, 2] + t[-1, :, 2]).mean() / 2 if two else nan
    d = depth.detach().float()
    return [t_norm, t_fwd, t_blind, d.min(), d.median(), d.max()]


@torch.no_grad()
def step_stats(loss: Tensor, terms: dict[str, Tensor], valid: Tensor | None, depth: Tensor,
               poses: list[Tensor]) -> Tensor:
    """The STEP_STATS of one step, stacked (one all-reduce averages them over the ranks).

    Args:
        loss, terms: :func:`~.model.losses.total_loss`'s outputs.
        valid: the target's (B,1,H,W) undo validity, or None (all valid).
        depth, poses: as :func:`diagnostics`.
    """
    valid_frac = valid.float().mean() if valid is not None else loss.new_tensor(1.0)
    return torch.stack([loss.detach(), terms["photo"], terms["smooth"], terms["geometry"], valid_frac,
                        terms["photo_frac"], terms["auto_frac"], *diagnostics(depth, poses)])


TRAP_WINDOW = 50  # logged steps at the end of a run that decide whether it is trapped
TRAP_RATIO = 0.1  # |mean t_fwd| below this fraction of mean t_norm: the pose net ignores the frame order


def trapped(log_csv: str | Path, window: int = TRAP_WINDOW, ratio: float = TRAP_RATIO) -> bool | None:
    """Whether a run ended in the degenerate early phase (docs/training.md), read from its log.csv.

    A run is *trapped* when, over its last ``window`` logged steps (skipped steps left out), the
    mean forward motion it reads from the frame order is below ``ratio`` times the mean predicted
    translation: ``|mean t_fwd| < ratio * mean t_norm``. None when the log is missing, has no
    ``t_fwd`` column (runs older than the diagnostics) or no finite row.
    """
    rows = read_log(log_csv)
    if not rows or "t_fwd" not in rows[0]:
        return None
    try:
        pairs = [(float(r["t_fwd"]), float(r["t_norm"])) for r in rows
                 if r.get("t_fwd") not in (None, "") and r.get("t_norm") not in (None, "")]  # a cut row has neither
    except ValueError as e:
        raise ValueError(f"{log_csv}: a t_fwd or t_norm value is not a number ({e}): the log is damaged") from None
    pairs = [p for p in pairs if math.isfinite(p[0]) and math.isfinite(p[1])][-window:]
    if not pairs:
        return None
    t_fwd = sum(p[0] for p in pairs) / len(pairs)
    t_norm = sum(p[1] for p in pairs) / len(pairs)
    return abs(t_fwd) < ratio * t_norm


def trapped_count(flags: list[bool | None]) -> str:
    """"k/n" trapped among the runs whose state is known ("-" when none is)."""
    known = [f for f in flags if f is not None]
    return f"{sum(known)}/{len(known)}" if known else "-"
