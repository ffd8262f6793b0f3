"""The files of a run folder: checkpoints with every RNG state, atomic writes, and the CSV logs.

- :func:`atomic_write`: temp file beside the target, fsync, rename (a crash never leaves half a file).
- :func:`read_checkpoint`: ``torch.load`` that names the file and what is wrong with it when it is
  truncated, empty or not a checkpoint (a full disk or a copy cut short), instead of a pickle traceback.
- :func:`rng_states` / :func:`set_rng_states`: the augmentation generator and torch's CPU RNG.
- :class:`CsvLog`: ``log.csv`` / ``val.csv`` with a ``step`` column; rows past a checkpoint are dropped on resume.
- :func:`read_log` / :func:`last_step`: read such a log back (the studies' readers of finished runs).
"""
from __future__ import annotations

import csv
import io
import json
import os
import pickle
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import torch

from ..args import flag_name

__all__ = ["atomic_write", "read_checkpoint", "checkpoint_options", "checkpoint_layers", "check_optimizer_state",
           "load_optimizer_state", "read_json", "write_json", "rng_states", "set_rng_states", "cuda_rng_states",
           "set_cuda_rng_states", "CsvLog", "read_log", "last_step",
           "Checkpoints", "jsonish", "load_init_weights", "first_line", "load_weights"]


def atomic_write(path: Path, write: Callable[[IO[bytes]], Any]) -> None:
    """``write(binary file)`` into a temp file beside ``path``, fsync, rename over ``path``.

    The rename makes the write atomic for a crash or a kill of the process; the fsync of the file
    before it, and of the folder after it (where the system allows a folder to be opened: POSIX),
    make it survive a power cut or an OS crash too. ``AUGUNDO_FSYNC=0`` in the environment skips
    both (about 0.5 s per checkpoint of the SC-Depth networks on a VM disk): the test suite sets
    it, since it never cuts the power.
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    sync = os.environ.get("AUGUNDO_FSYNC", "1") != "0"
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            if sync:
                os.fsync(f.fileno())
        os.replace(tmp, path)  # atomic: a crash never leaves a half-written file
    finally:
        tmp.unlink(missing_ok=True)
    if sync and hasattr(os, "O_DIRECTORY"):  # the rename itself, on disk
        folder = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)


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
        # on the CPU: RNG states must stay there; weights_only=False: options and RNG states are plain objects
        ckpt = torch.load(p, map_location="cpu", weights_only=False)
    except PermissionError:  # an OSError, but not damage: its own message names the file
        raise
    except (pickle.UnpicklingError, EOFError, RuntimeError, zipfile.BadZipFile, ValueError, AttributeError,
            UnicodeDecodeError, IndexError, KeyError, ImportError, OSError) as e:  # OSError: some cut-short zips
        raise ValueError(f"{p}: damaged or not a PyTorch checkpoint (truncated file?): "
                         f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in keys):
        have = f"has {sorted(ckpt)}" if isinstance(ckpt, dict) else f"holds a {type(ckpt).__name__}, not a dict"
        raise ValueError(f"{p}: not an SC-Depth run checkpoint (needs {', '.join(keys)}; {have})")
    return ckpt


def first_line(e: Exception) -> str:
    """``Type: first line of the message`` (``...`` when it has more lines)."""
    lines = str(e).strip().splitlines()
    return f"{type(e).__name__}: {lines[0] if lines else ''}{' ...' if len(lines) > 1 else ''}"


def load_weights(net: torch.nn.Module, state: object, path: Path | str, key: str) -> None:
    """``net.load_state_dict(state)``; ValueError naming the file and entry when the weights do not fit
    (a checkpoint of another network, or one with the right keys and the wrong contents)."""
    try:
        net.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError, KeyError, ValueError) as e:
        raise ValueError(f"{path}: its {key!r} weights do not fit the network ({first_line(e)})") from None


def rng_states(generator: torch.Generator) -> dict:
    """This process's RNG states: the augmentation generator and torch's CPU RNG."""
    return {"aug_rng": generator.get_state(), "torch_rng": torch.get_rng_state()}


def set_rng_states(generator: torch.Generator, states: dict) -> None:
    generator.set_state(states["aug_rng"])
    torch.set_rng_state(states["torch_rng"])


def cuda_rng_states(on_cuda: bool) -> list | None:
    """CUDA's RNG states for a checkpoint of a run that trains on a GPU (its dropout and other draws
    there), else None: a CPU run on a machine with a GPU creates no CUDA context to read them."""
    return torch.cuda.get_rng_state_all() if on_cuda else None


def set_cuda_rng_states(states: list | None, on_cuda: bool) -> None:
    """Restore :func:`cuda_rng_states` on a resume (on a GPU, of a run saved on a GPU)."""
    if states is not None and on_cuda:
        torch.cuda.set_rng_state_all(states)


def jsonish(v: Any) -> Any:
    """A value as it is stored in config.json (tuples become lists)."""
    return json.loads(json.dumps(v))


PATH_OPTIONS = frozenset({"data", "init", "pretrained", "pose_pretrained"})
"""Options that name a file or folder: the same one however it is spelled (compared resolved)."""
IMAGENET_FILES = frozenset({"pretrained", "pose_pretrained"})
"""The ImageNet weights a fresh run starts from: a resume takes every weight from last.pt, so these
may be left out, or the file moved, on --resume."""
SET_OPTIONS = frozenset({"disable", "prune_nets"})
"""Options whose lists are sets: the same in any order."""


def same_option(key: str, stored: Any, given: Any) -> bool:
    """Whether a checkpoint's stored option and this run's are the same setting: folders and files
    compared resolved (relative ones from the current folder), set-like lists in any order, the rest
    as config.json stores them."""
    if key in PATH_OPTIONS and stored is not None and given is not None:
        return Path(str(stored)).resolve() == Path(str(given)).resolve()
    if key in SET_OPTIONS and isinstance(stored, list) and isinstance(given, (list, tuple)):
        return sorted(map(str, stored)) == sorted(map(str, given))
    return jsonish(stored) == jsonish(given)


def read_log(path: str | Path) -> list[dict[str, str]] | None:
    """The rows of a run's ``log.csv`` or ``val.csv`` as dicts of strings; None when the file is missing.

    The logs are appended a whole row at a time, each ending with CR LF (the csv module's line end),
    so a last row that ends with neither was cut short by a crash while it was written (its step or
    a value may be cut mid-number): it is left out. A row cut between its CR and LF is whole and
    kept. Raises ValueError naming the file when it is not a CSV log with a ``step`` column.
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        text = path.read_bytes().decode()
        reader = csv.DictReader(io.StringIO(text, newline=""))
        rows = list(reader)
        fields = reader.fieldnames or []
    except (UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"{path}: not a CSV log ({type(e).__name__}: {e})") from None
    if "step" not in fields:
        raise ValueError(f"{path}: not a run log (no 'step' column in its header {fields})")
    if rows and not text.endswith(("\n", "\r")):
        rows.pop()
    return rows


def last_step(path: str | Path) -> int | None:
    """The last logged step of a run's ``log.csv`` (0 for a header alone); None when the file is missing."""
    rows = read_log(path)
    if rows is None:
        return None
    try:
        return int(rows[-1]["step"]) if rows else 0
    except (TypeError, ValueError):
        raise ValueError(f"{path}: damaged last row {rows[-1]!r}") from None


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
        logged = read_log(self.path)  # names the file when it is not a CSV log with a step column
        if logged is None:
            return self.start()
        try:
            rows = [r for r in logged if int(r["step"]) <= step]
        except (ValueError, TypeError) as e:  # a step that is not an integer, or a row cut before it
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


_NOT_OURS = "the file is damaged or not an SC-Depth checkpoint"


def _damaged(path: Path, what: str, e: Exception) -> ValueError:
    return ValueError(f"{path}: its {what} cannot be restored ({first_line(e)}): {_NOT_OURS}")


def checkpoint_options(ckpt: dict, path: Path | str) -> dict:
    """A checkpoint's ``options`` entry ({} when it has none); ValueError naming ``path`` when it is not a dict."""
    opts = ckpt.get("options", {})
    if not isinstance(opts, dict):
        raise ValueError(f"{path}: its 'options' entry is a {type(opts).__name__}, not a run's options: {_NOT_OURS}")
    return opts


def checkpoint_layers(ckpt: dict, path: Path | str) -> int:
    """The depth encoder's ResNet depth in a checkpoint's options (18 when they do not say)."""
    value = checkpoint_options(ckpt, path).get("num_layers", 18)
    if value not in (18, 50) or isinstance(value, bool):
        raise ValueError(f"{path}: its options say num_layers {value!r}, not 18 or 50: {_NOT_OURS}")
    return int(value)


class Checkpoints:
    """``last.pt`` / ``best.pt`` of one run: weights, optimiser, step, best abs_rel, every rank's RNG states.

    Saving is collective under torchrun (the RNG states of every rank are gathered; rank 0 writes),
    so that a resumed run, on the same number of processes, equals an uninterrupted one.

    Args:
        out: the run folder.
        dp: the run's :class:`~.distributed.DataParallel`.
        nets: ``{"depth_net": ..., "pose_net": ...}``.
        optimizer: the run's optimiser.
        generator: the augmentation generator of this rank.
        options: the run's options (``asdict(TrainOptions)``), stored and compared on resume.
        extras: more state saved beside the weights (objects with ``state_dict`` / ``load_state_dict``,
            e.g. the pruning masks, Z, U, rho); a checkpoint without one of them is refused.
        optional: the same, but a checkpoint written before they were saved loads without them (they
            keep their fresh state), e.g. the count of non-finite losses in a row.
    """

    def __init__(self, out: Path, dp: Any, nets: dict[str, torch.nn.Module], optimizer: torch.optim.Optimizer,
                 generator: torch.Generator, options: dict, extras: dict[str, Any] | None = None,
                 optional: dict[str, Any] | None = None) -> None:
        self.out, self.dp, self.nets, self.optimizer, self.generator = Path(out), dp, nets, optimizer, generator
        self.options = options
        self.extras = extras or {}
        self.optional = optional or {}

    def _on_cuda(self) -> bool:
        """Whether the run trains on a GPU (then CUDA's RNG states are saved; a CPU run on a machine
        with a GPU does not create CUDA contexts to read them)."""
        return any(p.is_cuda for net in self.nets.values() for p in net.parameters())

    def save(self, name: str, step: int, best: float, weights_only: bool = False) -> None:
        """Write RUN/name atomically; ``weights_only`` keeps the weights, step, best and options."""
        state = {**{k: n.state_dict() for k, n in self.nets.items()}, "step": step, "best_abs_rel": best,
                 "options": self.options}
        if not weights_only:
            everyone = self.dp.gather_object(rng_states(self.generator))
            rngs = everyone[0] if self.dp.world_size == 1 else {k: [r[k] for r in everyone] for k in everyone[0]}
            state.update(optimizer=self.optimizer.state_dict(), world_size=self.dp.world_size, **rngs,
                         cuda_rng=cuda_rng_states(self._on_cuda()))
        state.update({k: e.state_dict() for k, e in {**self.extras, **self.optional}.items()})
        if self.dp.rank == 0:
            atomic_write(self.out / name, lambda f: torch.save(state, f))

    def load(self, path: Path, defaults: dict, resumable: frozenset[str]) -> tuple[int, float]:
        """Restore a last.pt (this rank's RNG states); returns (step, best abs_rel).

        Raises:
            ValueError: the file is damaged, or its options differ from this run's (other than
                ``resumable`` ones; an option missing from an older file counts as its default), or it
                was written by another number of processes.
        """
        keys = (*self.nets, "optimizer", "step", "best_abs_rel", "options", "aug_rng", "torch_rng", *self.extras)
        ckpt = read_checkpoint(path, keys)
        options = checkpoint_options(ckpt, path)
        changed = sorted(k for k, v in self.options.items()  # (ImageNet files: last.pt holds the weights)
                         if k not in resumable and k not in IMAGENET_FILES
                         and not same_option(k, options.get(k, defaults.get(k)), v))
        if changed:
            raise ValueError(f"--resume with options that differ from the run's ({path}): {', '.join(changed)}")
        try:
            world_size = int(ckpt.get("world_size", 1))
        except (TypeError, ValueError) as e:
            raise _damaged(path, "'world_size' entry", e) from None
        if world_size != self.dp.world_size:
            raise ValueError(f"--resume: {path} was written by {world_size} process(es), this run has "
                             f"{self.dp.world_size}")
        for k, net in self.nets.items():
            load_weights(net, ckpt[k], path, k)
        load_optimizer_state(self.optimizer, ckpt["optimizer"], path)
        for k, extra in {**self.extras, **{k: e for k, e in self.optional.items() if k in ckpt}}.items():
            try:
                extra.load_state_dict(ckpt[k])
            except ValueError as e:  # the extra's own check (e.g. the pruning schedule) says what is wrong
                raise ValueError(f"{path}: its {k!r} entry: {e}") from None
            except (KeyError, TypeError, AttributeError, IndexError, RuntimeError) as e:
                raise _damaged(path, f"{k!r} entry", e) from None
        damage = (KeyError, TypeError, AttributeError, ValueError, RuntimeError, IndexError)
        try:  # plain objects: a damaged one must name the file, not raise from inside torch
            pick = (lambda v: v[self.dp.rank]) if world_size > 1 else (lambda v: v)
            set_rng_states(self.generator, {k: pick(ckpt[k]) for k in ("aug_rng", "torch_rng")})
            set_cuda_rng_states(ckpt.get("cuda_rng"), self._on_cuda())
        except damage as e:
            raise _damaged(path, "RNG states", e) from None
        try:
            step, best = int(ckpt["step"]), float(ckpt["best_abs_rel"])
        except damage as e:
            raise _damaged(path, "step and best abs_rel", e) from None
        return step, best_on_this_validation(best, options, self.options, defaults, path)


VALIDATION_OPTIONS = ("val_frames",)  # resumable, but they change the frames a validation scores


def best_on_this_validation(best: float, saved: dict, options: dict, defaults: dict, path: Path | str) -> float:
    """The best validation score a resumed run compares with: the saved one, or inf when an option of
    :data:`VALIDATION_OPTIONS` changed on ``--resume`` (a score on other frames is no yardstick, so
    the next validation starts best.pt afresh; said on stderr)."""
    changed = [k for k in VALIDATION_OPTIONS
               if k in options and jsonish(saved.get(k, defaults.get(k))) != jsonish(options[k])]
    if not changed or best == float("inf"):
        return best
    flags = ", ".join(map(flag_name, changed))
    print(f"{path}: {flags} changed on --resume, so the best validation so far ({best:.5g}) was measured on "
          "other frames: the next validation starts best.pt afresh", file=sys.stderr)
    return float("inf")


def check_optimizer_state(saved: object, optimizer: torch.optim.Optimizer) -> None:
    """ValueError unless every tensor of a saved optimiser state has its parameter's shape.

    ``Optimizer.load_state_dict`` checks only the parameter counts; a moment of the wrong shape then
    reaches the fused Adam kernel, which writes out of bounds (a glibc abort, not an exception).
    """
    if not isinstance(saved, dict) or not isinstance(saved.get("state"), dict) or not isinstance(
            saved.get("param_groups"), list):
        raise ValueError("not an optimizer state_dict (needs 'state' and 'param_groups')")
    ids = [i for g in saved["param_groups"] for i in g["params"]]
    params = [p for g in optimizer.param_groups for p in g["params"]]
    if len(ids) != len(params):
        raise ValueError(f"it holds {len(ids)} parameters, this run's optimiser {len(params)}")
    by_id = dict(zip(ids, params))
    for i, entry in saved["state"].items():
        if i not in by_id or not isinstance(entry, dict):
            raise ValueError(f"a state entry for parameter {i!r}, which its param_groups do not list")
        p = by_id[i]
        for name, v in entry.items():
            if isinstance(v, torch.Tensor) and v.dim() > 0 and (v.shape != p.shape or not v.is_floating_point()):
                raise ValueError(f"parameter {i}'s {name!r} is {v.dtype} {tuple(v.shape)}, the parameter "
                                 f"{p.dtype} {tuple(p.shape)}")


def load_optimizer_state(optimizer: torch.optim.Optimizer, saved: object, path: Path | str) -> None:
    """``optimizer.load_state_dict(saved)`` after :func:`check_optimizer_state`; ValueError naming the
    file when the state does not fit (the trainers' ``--resume``)."""
    try:
        check_optimizer_state(saved, optimizer)
        optimizer.load_state_dict(saved)
    except (ValueError, KeyError, TypeError, RuntimeError, AttributeError, IndexError) as e:
        raise ValueError(f"{path}: its optimizer state does not fit this run ({first_line(e)})") from None


def write_json(path: Path, data: object) -> None:
    """``data`` as indented JSON with sorted keys, written atomically (:func:`atomic_write`): a run or an
    eval stopped while writing it leaves the old file or none, never half of one (``metrics.json``,
    ``result.json``)."""
    text = json.dumps(data, indent=2, sort_keys=True) + "\n"
    atomic_write(Path(path), lambda f: f.write(text.encode()))


def read_json(path: Path) -> dict:
    """A JSON object from a run folder (``result.json``, ``eval/metrics.json``, ...); ValueError naming
    the file when it is damaged (a run cut short while writing it)."""
    try:
        data = json.loads(Path(path).read_bytes().decode())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: damaged, not JSON ({e}); delete it to rerun that step") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: holds a JSON {type(data).__name__}, not an object; delete it to rerun that step")
    return data


def load_init_weights(path: str | Path, nets: dict[str, torch.nn.Module], num_layers: int) -> None:
    """``--init RUN``: the networks' weights (and BatchNorm statistics) from RUN/last.pt or a .pt file.

    Only the weights: the optimiser, step and RNG states start afresh. ValueError naming the file if
    it was trained with another depth encoder.
    """
    p = Path(path)
    p = p / "last.pt" if p.is_dir() else p
    ckpt = read_checkpoint(p, tuple(nets))
    if ckpt.get("channels"):
        raise ValueError(f"--init {p}: an `export --shrink` file (filters deleted, other layer shapes); "
                         "--init needs a run folder or its last.pt, or an export without --shrink")
    theirs = checkpoint_layers(ckpt, p)
    if theirs != num_layers:
        raise ValueError(f"--init {p}: a ResNet{theirs} depth encoder, this run has --num-layers {num_layers}")
    for k, net in nets.items():
        load_weights(net, ckpt[k], p, k)
