"""Command-line entry points of the SC-Depth integration: ``train`` (here) and the dispatcher's helpers.

``python -m integrations.sc_depth train --data DIR --out RUN [...]``: options in :mod:`.options`,
the step in :mod:`.trainer`, the loop in :mod:`integrations.loop`. Every error a user can cause (a
missing or damaged file, a bad option) ends in one line on stderr naming the file or option, and
exit status 1 (2 for flags).
"""
from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

from ..loop import make_run_folder
from .options import TrainOptions, parse_train

__all__ = ["prepare_run", "main", "USER_ERRORS", "user_errors_as_one_line"]

# What a user's input can raise; anything else is a bug and keeps its traceback.
USER_ERRORS = (FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError,
               ValueError, FloatingPointError)  # OSError's own messages name the path


def user_errors_as_one_line(work: Callable[[], object]) -> int:
    """Run ``work()``: 0, or for a user error one ``error: ...`` line on stderr and status 1.

    Ctrl-C says ``interrupted`` on one line (status 130). Under torchrun each process that fails says
    so on one line that names its rank (written at once, so that two ranks' lines do not run into each
    other), and a process whose collective operation lost a failed peer says that instead of gloo's
    or NCCL's traceback.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    who = f"error (rank {os.environ.get('RANK', '0')} of {world})" if world > 1 else "error"
    try:
        work()
    except KeyboardInterrupt:  # Ctrl-C: one line, not a traceback (a run resumes from last.pt with --resume)
        sys.stderr.write("interrupted\n")
        sys.stderr.flush()
        return 130
    except USER_ERRORS as e:
        sys.stderr.write(f"{who}: {one_line(e)}\n")
        sys.stderr.flush()
        return 1
    except RuntimeError as e:
        text = str(e)
        if world <= 1 or not any(k in text for k in ("gloo", "NCCL", "Connection closed", "Connection reset")):
            raise
        first = text.strip().splitlines()[0] if text.strip() else type(e).__name__
        sys.stderr.write(f"{who}: another process of this run failed (its error is above), so this one stopped "
                         f"({first[:200]})\n")
        sys.stderr.flush()
        return 1
    return 0


def one_line(e: BaseException) -> str:
    """The message of ``e``; for an error a DataLoader worker raised (``--workers N``), which PyTorch
    re-raises with the worker's whole traceback in its message, the original message alone."""
    text = str(e)
    if text.startswith("Caught ") and "Original Traceback" in text:
        last = text.strip().splitlines()[-1]  # "ValueError: <the reader's message>"
        text = last.split(": ", 1)[1] if last.startswith(type(e).__name__ + ": ") else last
    return text


def prepare_run(opts: TrainOptions) -> None:
    """Check the data and --out, create RUN/ and write config.json (rank 0; a resumed run keeps its config)."""
    if make_run_folder(opts.data, opts.out, opts.resume) and int(os.environ.get("RANK", "0")) == 0:
        opts.save(Path(opts.out) / "config.json")


def main(argv: list[str]) -> int:
    """``train``: parse, train, and turn user errors into one line and exit status 1."""
    from .distributed import DataParallel
    from .trainer import train

    opts = parse_train(argv)
    status = 1
    try:
        status = user_errors_as_one_line(lambda: train(opts))
        return status
    finally:
        DataParallel.close(finished=status == 0)
