"""The files of a run folder: checkpoints with every RNG state, atomic writes, and the CSV logs.

- :func:`atomic_write`: temp file beside the target, fsync, rename (a crash never leaves half a file).
- :func:`read_checkpoint`: ``torch.load`` that names the file and what is wrong with it when it is
  truncated, empty or not a checkpoint (a full disk or a copy cut short), instead of a pickle traceback.
- :func:`rng_states` / :func:`set_rng_states`: the augmentation generator and torch's CPU RNG.
- :class:`CsvLog`: ``log.csv`` / ``val.csv`` with a ``step`` column; rows past a checkpoint are dropped on resume.
"""
from __future__ import annotations

import csv
import io
import json
import os
import pickle
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import torch

__all__ = ["atomic_write", "read_checkpoint", "rng_states", "set_rng_states", "CsvLog", "jsonish"]


def atomic_write(path: Path, write: Callable[[IO[bytes]], Any]) -> None:
    """``write(binary file)`` into a temp file beside ``path``, fsync, rename over ``path``."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)  # atomic: a crash never leaves a half-written file
    finally:
        tmp.unlink(missing_ok=True)


def read_checkpoint(path: str | Path, keys: tuple[str, ...] = ("depth_net",)) -> dict:
    """Load a checkpoint on the CPU; ValueError naming ``path`` if it is damaged or not one of ours.

    Args:
        path: a ``last.pt`` / ``best.pt``.
        keys: entries the checkpoint must have.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such checkpoint")
    if p.stat().st_size == 0:
        raise ValueError(f"{p}: empty checkpoint file (a full disk or an interrupted copy?)")
    try:
        # RNG states must stay on the CPU; weights_only=False: the file holds numpy RNG-free plain data
        ckpt = torch.load(p, map_location="cpu", weights_only=False)
    except (pickle.UnpicklingError, EOFError, RuntimeError, zipfile.BadZipFile, ValueError, AttributeError,
            UnicodeDecodeError, IndexError, KeyError) as e:
        raise ValueError(f"{p}: damaged or not a PyTorch checkpoint (truncated file?): "
                         f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in keys):
        have = sorted(ckpt) if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ValueError(f"{p}: not an SC-Depth run checkpoint (needs {', '.join(keys)}; has {have})")
    return ckpt


def rng_states(generator: torch.Generator) -> dict:
    """This process's RNG states: the augmentation generator and torch's CPU RNG."""
    return {"aug_rng": generator.get_state(), "torch_rng": torch.get_rng_state()}


def set_rng_states(generator: torch.Generator, states: dict) -> None:
    generator.set_state(states["aug_rng"])
    torch.set_rng_state(states["torch_rng"])


def jsonish(v: Any) -> Any:
    """A value as it is stored in config.json (tuples become lists)."""
    return json.loads(json.dumps(v))


class CsvLog:
    """A CSV log with a ``step`` column, written by one process (``active``)."""

    def __init__(self, path: Path, active: bool, fields: list[str]) -> None:
        self.path, self.active, self.fields = Path(path), active, list(fields)

    def start(self) -> None:
        if self.active:
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerow(self.fields)

    def truncate_after(self, step: int) -> None:
        """Keep the rows up to ``step`` (a resumed run logs each step once); atomic."""
        if not self.active:
            return
        if not self.path.exists():
            return self.start()
        try:
            with self.path.open(newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
        except (KeyError, ValueError, TypeError, UnicodeDecodeError, csv.Error) as e:
            raise ValueError(f"{self.path}: damaged log, cannot resume it ({type(e).__name__}: {e})") from None

        def write(f: IO[bytes]) -> None:
            text = io.StringIO()
            w = csv.DictWriter(text, self.fields, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
            f.write(text.getvalue().encode())

        atomic_write(self.path, write)  # a crash here never loses the log

    def write(self, row: dict) -> None:
        if self.active:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, self.fields).writerow({k: row.get(k, "") for k in self.fields})
