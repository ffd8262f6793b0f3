"""The embedded dataset: a synthetic KITTI-like driving world with exact depth and poses.

``python -m integrations.world --out DIR [--sequences N] [--frames M] [--size HxW] [--seed S]
[--moving-objects K]`` (also ``python -m integrations.sc_depth synth ...``) renders N sequences of M frames of a street seen from a
car's camera (1.65 m above a textured road, KITTI intrinsics scaled to the size, 0.8-1.2 m of
forward motion per frame with smooth turns and small pitch/roll jitter; facades with gaps,
poles, trees, kiosks and parked cars; optional moving cars; a sky at infinity) and writes them
in the layout of SC-Depth's own KITTI preparation, so the same loader reads both::

    DIR/seq_00/000000.jpg ...   frames, JPEG quality 95
    DIR/seq_00/000000.npy ...   depth, float32 metres, camera z (not ray length), 0 = none (sky)
    DIR/seq_00/cam.txt          3x3 intrinsics (np.savetxt)
    DIR/seq_00/poses.txt        KITTI odometry format: per frame the 3x4 camera-to-world pose
                                (12 numbers a line), relative to the first frame (P_0 = I)
    DIR/train.txt val.txt test.txt   sequence names, one a line
    DIR/world.json              the arguments, per-sequence seeds and splits (provenance)

Split: the last sequence is the test sequence, the one before it validation (N >= 3), the rest
training. With N = 2, seq_00 is train *and* val (validation never looks at the test sequence)
and seq_01 test; with N = 1, seq_00 is all three (a smoke-test world).

Every sequence has its own layout, lighting and path, from the seed entropy ``[seed, index]``.
Same arguments, byte-identical files. The output is written into a temporary folder next to
``--out`` and renamed at the end, so a failed or interrupted run leaves nothing half-written.

Conventions: OpenCV camera (x right, y down, z forward), pixel centres at integer coordinates;
``inv(P[t+1]) @ P[t]`` maps points of camera t into camera t+1 (SC-Depth's pose(tgt=t, ref=t+1)).
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np

from ..args import DefaultsHelpFormatter, check_size, size_arg
from . import build as world_build
from . import render as world_render
from . import scene as world_scene

PROG = "python -m integrations.world"  # also ``python -m integrations.sc_depth synth``
JPEG_QUALITY = 95
PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # the folder holding ``integrations``
PARALLEL_MIN_FRAMES = 64  # below this many frames in all, spawning workers costs more than it saves
FORMAT_VERSION = 1


def split_names(names: list[str]) -> dict[str, list[str]]:
    """The train/val/test split of the sequence names (see the module docstring)."""
    if len(names) == 1:
        return {"train": names, "val": names, "test": names}
    if len(names) == 2:
        return {"train": names[:1], "val": names[:1], "test": names[1:]}
    return {"train": names[:-2], "val": names[-2:-1], "test": names[-1:]}


def _check_args(out: Path, sequences: int, frames: int, size: tuple[int, int], seed: int, moving_objects: int) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"--out {out} already exists and is not an empty folder; pick a new one (nothing was written)")
    for name, value in (("sequences", sequences), ("frames", frames), ("seed", seed), ("moving_objects", moving_objects)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool):  # 3.5 failed deep in numpy
            raise ValueError(f"{name} must be an integer, got {value!r}")
    if sequences < 1:
        raise ValueError(f"sequences must be >= 1, got {sequences}")
    if frames < 3:
        raise ValueError(f"frames must be >= 3 (a training triplet needs t-1, t, t+1), got {frames}")
    check_size(size)
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if moving_objects < 0:
        raise ValueError(f"moving_objects must be >= 0, got {moving_objects}")


def render_sequence(folder: Path, entropy: list[int], frames: int, size: tuple[int, int],
                    moving_objects: int, bar: Any = None) -> None:
    """Render one sequence into ``folder`` (frames, depth, cam.txt, poses.txt).

    Args:
        folder: the sequence folder to create (must not exist).
        entropy: seed entropy of the sequence, ``[seed, index]``.
        frames: number of frames; size: (H, W); moving_objects: moving cars.
        bar: anything with ``update(n)``, told about every finished frame (or None).
    """
    folder.mkdir(parents=True)
    scene = world_build.build_scene(entropy, frames, moving_objects)
    K = world_render.kitti_intrinsics(*size)
    renderer = world_render.FrameRenderer(scene, K, size)
    for i in range(frames):
        image, depth, _ = renderer.render(i)
        ok = cv2.imwrite(str(folder / f"{i:06d}.jpg"), image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise OSError(f"could not write {folder / f'{i:06d}.jpg'}")
        np.save(folder / f"{i:06d}.npy", depth.astype(np.float32))
        if bar is not None:
            bar.update(1)
    np.savetxt(folder / "cam.txt", K)
    poses = np.linalg.inv(scene.poses[0]) @ scene.poses  # KITTI convention: the first pose is the identity
    np.savetxt(folder / "poses.txt", poses[:, :3, :4].reshape(frames, 12), fmt="%.12e")


def _cpu_count() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _pump(stream: IO[str], events: queue.Queue, index: int) -> None:
    """Forward a worker's per-frame lines to ``events``, then report its end."""
    for _ in stream:
        events.put(("frame", index))
    events.put(("end", index))


def _render_parallel(jobs: list[tuple[str, list[int]]], tmp: Path, frames: int, size: tuple[int, int],
                     moving_objects: int, workers: int, bar: Any) -> None:
    """Render the sequences in ``workers`` child interpreters (sequence i in worker i % workers).

    Plain subprocesses (``python -m integrations.world.worker``), not multiprocessing:
    no fork of a parent that may hold torch/OpenCV threads, and no re-import of the caller's
    ``__main__`` (a script without a ``__name__`` guard stays safe).
    """
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(PACKAGE_ROOT)] + [v for v in [os.environ.get("PYTHONPATH")] if v])
    events: queue.Queue = queue.Queue()
    procs = []
    try:
        for w in range(workers):
            spec = {"jobs": jobs[w::workers], "tmp": str(tmp), "frames": frames, "size": list(size),
                    "moving_objects": moving_objects}
            err = tempfile.TemporaryFile()
            proc = subprocess.Popen([sys.executable, "-m", "integrations.world.worker", json.dumps(spec)],
                                    stdout=subprocess.PIPE, stderr=err, env=env, text=True)
            procs.append((proc, err))
            threading.Thread(target=_pump, args=(proc.stdout, events, w), daemon=True).start()
        running = workers
        while running:
            kind, w = events.get()
            if kind == "frame":
                bar.update(1)
                continue
            running -= 1
            proc, err = procs[w]
            if proc.wait() != 0:
                err.seek(0)
                raise RuntimeError(f"render worker {w} failed:\n{err.read().decode(errors='replace')[-4000:]}")
    finally:
        for proc, err in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
            err.close()


def render_world(out: str | Path, sequences: int = 4, frames: int = 120, size: tuple[int, int] = (128, 416),
                 seed: int = 0, moving_objects: int = 2, progress: bool = True, workers: int | None = None) -> Path:
    """Render the synthetic world into ``out`` (SC-Depth's prepared KITTI layout).

    Args:
        out: the folder to create; must not exist or be empty.
        sequences: number of sequences (>= 1), named ``seq_00``, ``seq_01``, ...
        frames: frames per sequence (>= 3).
        size: (height, width) of the frames, multiples of 32.
        seed: master seed (>= 0); sequence i uses the entropy ``[seed, i]``.
        moving_objects: cars driving along the road in each sequence (>= 0).
        progress: show a tqdm progress bar on stderr.
        workers: processes rendering sequences in parallel; None = one per CPU core (at most one
            per sequence) when there are at least ``PARALLEL_MIN_FRAMES`` frames in all, else 1
            (in this process). The files do not depend on it.

    Returns:
        The output folder.

    Raises:
        ValueError: on a bad argument, before anything is written.
    """
    from tqdm import tqdm

    out = Path(out)
    if len(size) != 2 or any(int(v) != v for v in size):
        raise ValueError(f"size must be (height, width) in whole pixels, got {tuple(size)!r}")
    size = (int(size[0]), int(size[1]))
    _check_args(out, sequences, frames, size, seed, moving_objects)
    names = [f"seq_{i:02d}" for i in range(sequences)]
    splits = split_names(names)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        jobs = [(name, [seed, i]) for i, name in enumerate(names)]
        if workers is None:
            workers = min(sequences, _cpu_count()) if sequences * frames >= PARALLEL_MIN_FRAMES else 1
        with tqdm(total=sequences * frames, desc="synth", unit="frame", disable=not progress, file=sys.stderr) as bar:
            if workers <= 1:
                for name, entropy in jobs:
                    render_sequence(tmp / name, entropy, frames, size, moving_objects, bar)
            else:
                _render_parallel(jobs, tmp, frames, size, moving_objects, workers, bar)
        for split, members in splits.items():
            (tmp / f"{split}.txt").write_text("".join(f"{m}\n" for m in members))
        meta = {
            "generator": "integrations.world", "format_version": FORMAT_VERSION,
            "args": {"sequences": sequences, "frames": frames, "size": list(size), "seed": seed,
                     "moving_objects": moving_objects},
            "sequences": {name: {"entropy": [seed, i]} for i, name in enumerate(names)},
            "splits": splits,
            "camera": {"convention": "OpenCV (x right, y down, z forward), pixel centres at integers",
                       "height_m": world_scene.CAMERA_HEIGHT, "intrinsics": "KITTI P_rect_02 (2011_09_26), "
                       "row 0 scaled by W/1242, row 1 by H/375"},
            "depth": "float32 metres, z in camera coordinates at the pixel centre, 0 = no depth (sky)",
            "poses": "3x4 camera-to-world per line (KITTI odometry), first frame = identity",
        }
        (tmp / "world.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        if out.exists():
            out.rmdir()  # existing but empty (checked above)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The ``synth`` command's argument parser (``prog``: the command line its usage shows)."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0],
                                     epilog="Writes SC-Depth's prepared KITTI layout; see docs/world.md.",
                                     formatter_class=DefaultsHelpFormatter)

    parser.add_argument("--out", required=True, type=Path, metavar="DIR",
                        help="folder to create (must not exist, or be empty)")
    parser.add_argument("--sequences", type=int, default=4, metavar="N", help="number of sequences")
    parser.add_argument("--frames", type=int, default=120, metavar="M", help="frames per sequence (>= 3)")
    parser.add_argument("--size", type=size_arg, default="128x416", metavar="HxW", help="frame size, multiples of 32")
    parser.add_argument("--seed", type=int, default=0, metavar="S", help="master seed; sequence i uses [S, i]")
    parser.add_argument("--moving-objects", type=int, default=2, metavar="K", help="moving cars per sequence")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Entry point of ``python -m integrations.world`` and ``... sc_depth synth``; returns the exit status."""
    parser = build_parser(prog)
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        out = render_world(args.out, args.sequences, args.frames, args.size, args.seed, args.moving_objects,
                           progress=not args.no_progress)
    except ValueError as err:
        parser.error(str(err))  # exits with status 2
    except (FileExistsError, NotADirectoryError, PermissionError) as err:  # --out under a file, unwritable
        print(f"{parser.prog}: error: --out {args.out}: {err.strerror or err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # the partial world is removed (render_world's temporary folder)
        print("interrupted", file=sys.stderr)
        return 130
    print(f"wrote {args.sequences} sequences x {args.frames} frames to {out}")
    return 0


def synth_main(argv: list[str]) -> int:
    """``python -m integrations.sc_depth synth``: :func:`main` under that name."""
    return main(argv, prog="python -m integrations.sc_depth synth")


if __name__ == "__main__":
    sys.exit(main())
