"""Evaluate the geometric monocular VO on the test sequences (no training, seconds).

``python -m integrations.geometric_vo eval --data DIR --out EVAL [--sequences a,b] [--vo-lengths 10,20,...]
[--align scale,7dof] [--features fast|orb] [--size HxW]``

Frames are read at their stored size (``--size`` resizes them, with ``cam.txt`` scaled as SC-Depth's
loaders do). The trajectory has unit steps (monocular scale is unknown), so only aligned metrics mean
anything: ``scale`` (SC-Depth's protocol) and ``7dof`` by default. The files are those of every VO eval
here (:mod:`integrations.odometry`), plus, per sequence, how many pairs were degenerate (``"pairs"``).
"""
from __future__ import annotations

import argparse
import time
from dataclasses import asdict
from pathlib import Path

from ..args import DefaultsHelpFormatter, check_lengths, size_arg
from ..odometry import align_list_arg, check_aligns, check_out, print_summary, write_outputs
from ..sc_depth.cli import user_errors_as_one_line
from ..sc_depth.evaluate import DEFAULT_LENGTHS, add_eval_args
from ..world.layout import check_frame_size, eval_sequences, load_image, read_sequence, resize_image, scale_intrinsics, stored_frame_size
from .vo import FEATURES, VOSettings, run_sequence, status_counts

__all__ = ["evaluate", "main"]


def _frames(seq, size):
    for path in seq.frames:
        image = load_image(path)
        check_frame_size(seq, path, image)
        yield image if size is None else resize_image(image, size)  # as the learned methods' frames


def evaluate(data: str | Path, out: str | Path, sequences: list[str] | None = None,
             vo_lengths: tuple[int, ...] = DEFAULT_LENGTHS, aligns: tuple[str, ...] = ("scale", "7dof"),
             settings: VOSettings = VOSettings(), size: tuple[int, int] | None = None) -> dict:
    """Run the VO over every sequence and write EVAL/; returns the metrics dict (``aligns``: scale
    and 7dof only, since the trajectory has unit steps)."""
    vo_lengths, aligns = check_lengths(vo_lengths), check_aligns(aligns)
    unscaled = [a for a in aligns if a not in ("scale", "7dof")]
    if unscaled:
        raise ValueError(f"--align {','.join(unscaled)}: the geometric VO's steps have unit length, so only scale "
                         "and 7dof mean something")
    check_out(out)
    names = eval_sequences(data, sequences)
    trajectories, pairs, seconds = {}, {}, {}
    for name in names:
        seq = read_sequence(Path(data) / name)
        K = seq.K if size is None else scale_intrinsics(seq.K, stored_frame_size(seq), size)
        start = time.perf_counter()
        poses, results = run_sequence(_frames(seq, size), K, settings)
        seconds[name] = round(time.perf_counter() - start, 3)
        trajectories[name] = (seq.poses, poses)
        pairs[name] = status_counts(results)
    extra = {"method": "geometric_vo", "data": str(Path(data).resolve()), "settings": asdict(settings),
             "pairs": pairs, "seconds": seconds, "size": list(size) if size else "stored"}
    return write_outputs(out, trajectories, tuple(vo_lengths), tuple(aligns), extra)


def build_parser() -> argparse.ArgumentParser:
    d = VOSettings()
    p = argparse.ArgumentParser(prog="python -m integrations.geometric_vo eval", description=__doc__.splitlines()[0],
                                formatter_class=DefaultsHelpFormatter)
    add_eval_args(p, checkpoint=False)
    p.add_argument("--align", type=align_list_arg, default=("scale", "7dof"), metavar="A,B",
                   help="trajectory alignments (scale, 7dof; none and 6dof make no sense without scale), the first "
                        "one in metrics.json's 'odometry' and the pictures")
    p.add_argument("--size", type=size_arg, default=None, metavar="HxW",
                   help="resize the frames to HxW, multiples of 32 as the learned methods take (default: as stored)")
    p.add_argument("--features", choices=FEATURES, default=d.features, help="corner detector")
    p.add_argument("--max-features", type=int, default=d.max_features, metavar="N", help="corners per frame")
    p.add_argument("--ransac-threshold", type=float, default=d.ransac_threshold, metavar="PX",
                   help="RANSAC inlier distance to the epipolar line, pixels")
    p.add_argument("--min-parallax", type=float, default=d.min_parallax, metavar="PX",
                   help="median track length below which the camera stands still (identity)")
    return p


def main(argv: list[str]) -> int:
    p = build_parser()
    a = p.parse_args(argv)
    try:
        settings = VOSettings(features=a.features, max_features=a.max_features, ransac_threshold=a.ransac_threshold,
                              min_parallax=a.min_parallax)
    except ValueError as e:
        p.error(str(e))

    def work() -> None:
        result = evaluate(a.data, a.out, a.sequences, a.vo_lengths, a.align, settings, a.size)
        for name, counts in result["pairs"].items():
            print(f"{name}: pairs {counts}, {result['seconds'][name]} s")
        print_summary(result, a.out)

    return user_errors_as_one_line(work)
