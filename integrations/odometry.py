"""The outputs every visual-odometry evaluation writes, whatever made the trajectory.

SC-Depth's eval (:mod:`integrations.sc_depth.evaluate`), DeepVO's (:mod:`integrations.deepvo`) and the
geometric VO's (:mod:`integrations.geometric_vo`) write the same trajectory files and the same
``"odometry"`` entry, so one reader compares them:

- ``EVAL/<seq>.txt``: the predicted camera-to-world trajectory in KITTI format, chained from frame 0
  (unaligned; readable by evo and :func:`integrations.sc_depth.metrics.read_kitti_poses`);
- ``EVAL/metrics.json``: ``{"odometry": {"<seq>": {...}}, ...}`` with the keys of
  :func:`~integrations.sc_depth.metrics.odometry_metrics` (t_rel, r_rel, ate, rpe_t, rpe_r, ...) under
  the first alignment asked for. The baselines (:func:`write_outputs`) also write
  ``"align": "<first>"`` and ``"odometry_by_align": {"<align>": {"<seq>": {...}}}``; SC-Depth's eval
  writes its depth metrics beside them and records its alignment in ``"protocol"``;
- ``EVAL/trajectory_<seq>.png``: the top view against the ground truth, under the first alignment.

The metrics are SC-Depth's own functions (KITTI devkit drift, Umeyama alignment), imported, not copied.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .args import csv_arg
from .loop import check_out
from .sc_depth.evaluate import _odometry
from .sc_depth.metrics import odometry_metrics, write_kitti_poses
from .sc_depth.runfiles import write_json

__all__ = ["ALIGNS", "align_list_arg", "check_aligns", "sequence_metrics", "write_outputs", "print_summary"]

ALIGNS = ("none", "scale", "7dof", "6dof")


def align_list_arg(text: str) -> tuple[str, ...]:
    """argparse ``type=`` for ``--align a,b``: alignments of :data:`ALIGNS`, the first one the main one."""
    names = tuple(csv_arg(text))
    bad = [a for a in names if a not in ALIGNS]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"--align takes a comma list of {', '.join(ALIGNS)}, got {text!r}")
    return tuple(dict.fromkeys(names))


def check_aligns(aligns: object) -> tuple[str, ...]:
    """The Python API's ``aligns``: one or more of :data:`ALIGNS`; ValueError before any work (an
    unknown one was recorded as every sequence's error, after the inference)."""
    names = (aligns,) if isinstance(aligns, str) else tuple(aligns)
    bad = [a for a in names if a not in ALIGNS]
    if not names or bad:
        raise ValueError(f"aligns must be one or more of {', '.join(ALIGNS)}, got {aligns!r}")
    return names


def sequence_metrics(out: Path, name: str, gt: np.ndarray, poses: np.ndarray, lengths: tuple[int, ...],
                     aligns: tuple[str, ...]) -> dict[str, dict]:
    """Per alignment, the odometry metrics of one sequence (an ``{"error": ...}`` entry if none fits).

    The first alignment also draws ``out/trajectory_<name>.png`` (SC-Depth's eval's picture).
    """
    result = {aligns[0]: _odometry(out, name, gt, poses, lengths, aligns[0])}
    for align in aligns[1:]:
        try:
            result[align] = odometry_metrics(gt, poses, lengths=lengths, step=10, align=align)
        except ValueError as e:
            result[align] = {"error": str(e)}
    return result


def write_outputs(out: str | Path, trajectories: dict[str, tuple[np.ndarray | None, np.ndarray]],
                  lengths: tuple[int, ...], aligns: tuple[str, ...], extra: dict | None = None) -> dict:
    """Write every sequence's pose file, picture and metrics, then ``metrics.json``; returns its dict.

    Args:
        out: the eval folder (created).
        trajectories: ``{seq: (gt poses (N,4,4) or None, predicted poses (N,4,4))}``.
        lengths: ``--vo-lengths`` (metres).
        aligns: alignments, the first one the main (``"odometry"``) one.
        extra: more entries for metrics.json (the method, its settings, counts).
    """
    check_out(out)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    by_align: dict[str, dict] = {a: {} for a in aligns}
    for name, (gt, poses) in trajectories.items():
        write_kitti_poses(out / f"{name}.txt", poses)
        if gt is None:
            print(f"warning: {name}: no poses.txt, so no odometry metrics (its trajectory is in {name}.txt)",
                  file=sys.stderr)
            continue
        for align, m in sequence_metrics(out, name, gt, poses, lengths, aligns).items():
            by_align[align][name] = m
    result = {"odometry": by_align[aligns[0]], "align": aligns[0], "odometry_by_align": by_align,
              "vo_lengths": list(lengths), **(extra or {})}
    write_json(out / "metrics.json", result)  # atomic: a stopped eval leaves no half file
    return result


def print_summary(result: dict, out: str | Path, file=None) -> None:
    """One line per sequence and alignment: t_rel, r_rel, ATE (on ``file``, default stdout)."""
    file = file or sys.stdout
    for align, seqs in result["odometry_by_align"].items():
        for name, m in seqs.items():
            if "error" not in m:
                print(f"{name} [align {align}]: t_rel {m['t_rel']:.2f}%  r_rel {m['r_rel']:.2f} deg/100m  "
                      f"ate {m['ate']:.3f} m", file=file)
    print(f"wrote {Path(out) / 'metrics.json'}", file=file)
