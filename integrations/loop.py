"""The loop of a training run, shared by SC-Depth's and DeepVO's trainers: one ``fit()``, a few hooks.

:meth:`TrainLoop.fit` does what every run does around its step: open ``log.csv`` and ``val.csv``
(:class:`~integrations.sc_depth.runfiles.CsvLog`), continue from ``last.pt`` on ``--resume`` (the logs
cut after its step, so each step is logged once) or start afresh, show the progress bar, step until
``--steps`` (or an early stop), write a log row per step, validate every ``--val-every`` steps (best.pt
when the validation is better), and write ``last.pt`` every ``--checkpoint-every`` steps, at the end, and at
the first validation before any last.pt exists (a killed run with a best.pt can always resume).

A trainer subclasses it, sets ``opts`` and ``out``, and writes :meth:`~TrainLoop.train_steps`,
``validate``, ``save`` and ``load``; the other hooks do nothing unless overridden. Under torchrun only rank 0
(:attr:`~TrainLoop.rank`) writes the logs, validates and shows the bar; every rank calls ``save``.
"""
from __future__ import annotations

import math
import sys
from collections.abc import Iterator
from pathlib import Path

from .sc_depth.runfiles import CsvLog, read_checkpoint

__all__ = ["TrainLoop", "generator_seed", "check_out", "make_run_folder"]


def check_out(out: str | Path, file: bool = False) -> None:
    """``out`` is a folder or can be one (with ``file``: its folder is, or can be): FileExistsError
    naming the file in the way otherwise (the folder itself or one above it), before any work."""
    out = Path(out)
    blocking = next((p for p in (out.parents if file else (out, *out.parents)) if p.exists()), None)
    if blocking is not None and not blocking.is_dir():
        raise FileExistsError(f"--out {out}: {blocking} is a file, not a folder")


def make_run_folder(data: str | Path, out: str | Path, resume: bool) -> bool:
    """A trainer's start: check ``--data`` and ``--out``, create RUN/.

    Returns:
        True when the run is new (the caller writes its config.json), False on ``--resume``.

    Raises:
        FileNotFoundError: no ``data`` folder, or ``--resume`` without ``out/last.pt``.
        FileExistsError: ``out`` (or a folder above it) is a file, or a new run's ``out`` already holds one.
    """
    data, out = Path(data), Path(out)
    if not data.is_dir():
        raise FileNotFoundError(f"--data {data}: no such folder")
    check_out(out)
    if resume and not (out / "last.pt").exists():
        raise FileNotFoundError(f"--resume: {out / 'last.pt'} does not exist")
    if not resume and out.exists() and any(out.glob("*.pt")):
        raise FileExistsError(f"--out {out} already holds a run; pass --resume to continue it or choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    return not resume


def generator_seed(seed: int, stream: int) -> int:
    """The seed of one of a run's generators (an augmentation stream per rank, DeepVO's clips):
    ``seed * 1_000_003 + stream`` modulo 2^64, the range ``torch.Generator.manual_seed`` takes (the
    modulo changes nothing for a ``--seed`` below 1.8e13)."""
    return (seed * 1_000_003 + stream) % 2**64


class TrainLoop:
    """``fit()``: train from ``self.step`` (0, or last.pt's on ``--resume``) to ``opts.steps``.

    ``opts`` needs ``resume``, ``progress``, ``steps``, ``val_every``, ``checkpoint_every`` and ``aug``.
    """

    LOG_FIELDS: list[str]  # log.csv's columns, "step" first
    VAL_FIELDS: list[str]  # val.csv's columns, "step" first; the row's other keys are dropped
    BEST = "loss"  # the val metric best.pt minimises
    NAME = "train"  # the progress bar's description, before --aug
    BAR_TERMS: tuple[str, ...] = ("loss",)  # the step's terms the bar shows, and their format
    BAR_FORMAT = ".4f"
    VAL_TERMS: tuple[str, ...] = ()  # the val metrics of the bar's line after a validation; () writes none
    step = 0  # optimiser steps done (last.pt's on --resume)
    best = math.inf  # the best val BEST so far
    rank = 0  # this process under torchrun
    stopped = False  # set by on_validation to stop before --steps (and write last.pt)

    # ------------------------------------------------------------------ what a trainer writes

    def train_steps(self) -> Iterator[dict[str, float]]:
        """One optimiser step per ``next()``, from ``self.step`` on: that step's terms (log.csv's columns)."""
        raise NotImplementedError

    def validate(self) -> dict[str, float] | None:
        """The validation metrics (val.csv's columns, ``BEST`` among them), or None without validation data."""
        raise NotImplementedError

    def save(self, name: str, weights_only: bool = False) -> None:
        """Write RUN/name: last.pt with everything a resume needs, or (``weights_only``) best.pt."""
        raise NotImplementedError

    def load(self, path: Path) -> None:
        """Continue from a last.pt: restore the state ``save`` wrote, ``self.step`` and ``self.best`` too."""
        raise NotImplementedError

    def on_fresh_start(self) -> None:
        """A run that does not resume begins (SC-Depth: the pruning schedule's first phase)."""

    def after_step(self) -> dict:
        """``self.step`` has just been counted; more columns for its log.csv row (SC-Depth: lr, pruning)."""
        return {}

    def improves(self, metrics: dict[str, float]) -> bool:
        """Whether a validation beats ``self.best`` (then ``best`` takes its ``BEST`` and best.pt is written)."""
        return metrics[self.BEST] < self.best

    def on_validation(self, better: bool) -> None:
        """After each validation, before best.pt is written (DeepVO: the early stop's count)."""

    # ------------------------------------------------------------------ the loop

    def fit(self) -> Path:
        """Train to ``opts.steps`` (or until ``stopped``); returns the run folder."""
        opts, writer = self.opts, self.rank == 0
        if writer:  # train() made it; a trainer built and fitted from Python may not have
            self.out.mkdir(parents=True, exist_ok=True)
        log, val_log = (CsvLog(self.out / name, writer, fields)
                        for name, fields in (("log.csv", self.LOG_FIELDS), ("val.csv", self.VAL_FIELDS)))
        has_last = opts.resume and (self.out / "last.pt").exists()
        if has_last:
            self.load(self.out / "last.pt")
            log.truncate_after(self.step)
            val_log.truncate_after(self.step)
            if writer:
                self._drop_later_best()
        else:
            log.start()
            val_log.start()
            self.on_fresh_start()
        if has_last and self.step >= opts.steps and writer:
            print(f"{self.out}: already at step {self.step} of --steps {opts.steps}: nothing to train "
                  "(pass a larger --steps to train on)", file=sys.stderr)
        elif has_last and self.stopped and writer:
            print(f"{self.out}: stopped early at step {self.step}: nothing to train (a larger --patience, "
                  "or 0, trains on)", file=sys.stderr)
        bar = self._progress_bar() if writer else None
        steps = self.train_steps()
        while self.step < opts.steps and not self.stopped:
            terms = next(steps)
            self.step += 1
            more = self.after_step()
            log.write({"step": self.step, **terms, **more})
            if bar is not None:
                bar.update(1)
                bar.set_postfix({k: format(terms[k], self.BAR_FORMAT) for k in self.BAR_TERMS})
            validating = bool(opts.val_every) and self.step % opts.val_every == 0
            if validating and writer:
                self._validation(val_log, bar)
            if (self.step % opts.checkpoint_every == 0 or self.step == opts.steps or self.stopped
                    or (validating and not has_last)):
                self.save("last.pt")  # also at a validation before the first checkpoint: best.pt never comes alone
                has_last = True
        if bar is not None:
            bar.close()
        return self.out

    def _drop_later_best(self) -> None:
        """Remove a best.pt of a step after last.pt's. A run stopped between a better validation and its
        next checkpoint leaves one; the resumed run redoes that step (and writes best.pt again if it is
        still better), but with another ``--val-every`` or a shorter ``--steps`` it may never reach it,
        and best.pt would hold weights of a step that the logs, cut at last.pt's step, no longer show."""
        path = self.out / "best.pt"
        if not path.exists():
            return
        try:
            step = read_checkpoint(path, ()).get("step")
        except (ValueError, FileNotFoundError):
            return  # a damaged best.pt: eval names it
        if isinstance(step, int) and step > self.step:
            path.unlink()
            print(f"{path}: from step {step}, after last.pt's step {self.step}, which this run resumes from: "
                  f"removed (a validation that beats the best before that step, {self.best:.5g}, writes it again; "
                  "until then eval takes last.pt)", file=sys.stderr)

    def _validation(self, val_log: CsvLog, bar) -> None:
        """Validate; a better result is the new ``best`` and best.pt; one val.csv row (its ``best``
        column, 1 if better, is kept only where ``VAL_FIELDS`` lists it: DeepVO's does, SC-Depth's
        follows the release's metrics and does not)."""
        metrics = self.validate()
        if metrics is None:  # no validation data
            return
        better = self.improves(metrics)
        self.on_validation(better)
        if better:
            self.best = metrics[self.BEST]
            self.save("best.pt", weights_only=True)
        val_log.write({"step": self.step, **metrics, "best": int(better)})
        if bar is not None and self.VAL_TERMS:
            bar.write(f"step {self.step}: val " + " ".join(f"{k} {format(metrics[k], self.BAR_FORMAT)}"
                                                           for k in self.VAL_TERMS))

    def _progress_bar(self):
        """A tqdm bar over ``opts.steps`` starting at ``self.step``, or None without ``opts.progress``."""
        if not self.opts.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=self.opts.steps, initial=self.step, desc=f"{self.NAME} {self.opts.aug}", unit="step",
                    dynamic_ncols=True)


def clear_unresumable(folder: Path) -> bool:
    """For study runners that own a run folder: remove the checkpoints a run killed before its first
    last.pt left (best.pt), so that it starts afresh instead of being refused as an existing run (a
    fresh start rewrites log.csv and val.csv). True if anything was removed. A folder with last.pt is
    left alone (it resumes)."""
    folder = Path(folder)
    if (folder / "last.pt").exists():
        return False
    stale = list(folder.glob("*.pt"))
    for p in stale:
        p.unlink()
    return bool(stale)
