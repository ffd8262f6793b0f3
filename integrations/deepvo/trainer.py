"""DeepVO training: random-length sub-sequences, Eq. 5, Adagrad, validation and early stop, exact resume.

One step: draw B clips of one length (:class:`.data.Clips`), augment their colours (``--aug photometric``),
predict a relative pose at every step with the LSTM starting from zero, and minimise Eq. 5,
``MSE(positions) + kappa MSE(angles)`` (:func:`deepvo_loss`), with Adagrad at 0.001 (``--optimizer adam``
allowed). Every ``--val-every`` steps the same loss on the val sequences (consecutive clips of
``--max-length`` frames); ``best.pt`` keeps the best, and ``--patience`` validations without a better one
stop the run (the paper's early stop). The loop is the one SC-Depth's trainer runs
(:class:`integrations.loop.TrainLoop`), and so are the run files (:mod:`integrations.sc_depth.runfiles`):
config.json, log.csv, val.csv, an atomic last.pt with every RNG state, so ``--resume`` equals an
uninterrupted run.
"""
from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

import torch
from torch import Tensor

from ..loop import TrainLoop, generator_seed, make_run_folder
from ..sc_depth.distributed import device_for
from ..sc_depth.options import problems_of
from ..sc_depth.runfiles import (
    atomic_write,
    best_on_this_validation,
    checkpoint_options,
    cuda_rng_states,
    first_line,
    jsonish,
    load_optimizer_state,
    read_checkpoint,
    rng_states,
    set_cuda_rng_states,
    set_rng_states,
)
from ..sc_depth.runfiles import load_weights as sc_load_weights
from .data import Clips, PhotometricAug, training_clips, validation_clips
from .model import DeepVO, load_weights
from .options import DeepVOOptions, check_options, resumable_options

__all__ = ["deepvo_loss", "DeepVOTrainer", "train", "prepare_run", "LOG_FIELDS", "VAL_FIELDS", "CKPT_KEYS"]

LOG_FIELDS = ["step", "loss", "t_mse", "r_mse", "length", "lr"]
VAL_FIELDS = ["step", "loss", "t_mse", "r_mse", "best"]
CKPT_KEYS = ("model", "optimizer", "step", "options", "aug_rng", "clip_rng", "best_val", "since_best", "stopped")


def deepvo_loss(pred: Tensor, target: Tensor, kappa: float = 100.0) -> tuple[Tensor, Tensor, Tensor]:
    """Eq. 5: ``MSE(p_hat, p) + kappa MSE(phi_hat, phi)`` over every step of every clip.

    Eq. 5 sums the squared errors over the k steps and averages over the N clips; here both MSEs are
    means over every element (as DeepVO-pytorch), i.e. Eq. 5 divided by 3 x steps: the same minimiser.

    Args:
        pred, target: (B, T, 6) ``[tx, ty, tz, rx, ry, rz]`` (metres, radians).
        kappa: the angles' weight (the paper: 100).

    Returns:
        (loss, MSE of positions, MSE of angles), scalars.
    """
    if pred.shape != target.shape or pred.shape[-1] != 6:
        raise ValueError(f"deepvo_loss: pred and target must be the same (..., 6), got {tuple(pred.shape)} "
                         f"and {tuple(target.shape)}")
    t_mse = torch.mean((pred[..., :3] - target[..., :3]) ** 2)
    r_mse = torch.mean((pred[..., 3:] - target[..., 3:]) ** 2)
    return t_mse + kappa * r_mse, t_mse, r_mse


def prepare_run(opts: DeepVOOptions) -> None:
    """Check the data and --out, create RUN/ and write config.json (a resumed run keeps its config)."""
    if make_run_folder(opts.data, opts.out, opts.resume):
        opts.save(Path(opts.out) / "config.json")


def make_optimizer(opts: DeepVOOptions, params) -> torch.optim.Optimizer:
    if opts.optimizer == "adagrad":
        return torch.optim.Adagrad(params, lr=opts.lr)
    return torch.optim.Adam(params, lr=opts.lr)


class DeepVOTrainer(TrainLoop):
    """Network, optimiser, clips and RNG states of one run; ``fit()`` trains to ``opts.steps`` or the early stop.

    Args:
        opts: the run's options.
        clips: training clips to use instead of reading ``opts.data`` (tests); ``val`` likewise.
    """

    RESUMABLE = resumable_options()
    LOG_FIELDS, VAL_FIELDS, NAME = LOG_FIELDS, VAL_FIELDS, "deepvo"  # the loop's files and bar (integrations/loop.py)
    BAR_TERMS, BAR_FORMAT = ("loss", "t_mse", "r_mse"), ".4g"

    def __init__(self, opts: DeepVOOptions, clips: Clips | None = None, val: Clips | None = None) -> None:
        self.opts, self.out = opts, Path(opts.out)
        self.device = device_for(opts.device, 0)
        self.clips = clips if clips is not None else training_clips(opts.data, opts.size, opts.train_sequences,
                                                                    opts.max_frames)
        self.val = val if clips is not None else (validation_clips(opts.data, opts.size, opts.val_frames)
                                                  if opts.val_every else None)
        longest = max(f.shape[0] for f in self.clips.frames)
        if opts.max_length > longest:  # the draw caps L there (data.Clips.draw)
            print(f"note: --max-length {opts.max_length} is more than the longest training sequence's {longest} "
                  f"frames; clips are at most {longest} frames long", file=sys.stderr)
        torch.manual_seed(opts.seed)  # initialisation and dropout
        self.net = DeepVO(opts.size, opts.width, opts.hidden_size, opts.dropout, self.clips.mean_rgb(),
                         self.clips.mean_pose()).to(self.device)
        if opts.pretrained:
            loaded = load_weights(self.net, opts.pretrained)
            print(f"--pretrained {opts.pretrained}: {len(loaded)} of {len(self.net.state_dict())} entries loaded",
                  file=sys.stderr)
        self.optimizer = make_optimizer(opts, self.net.parameters())
        self.aug = PhotometricAug() if opts.aug == "photometric" else None
        self.aug_generator = torch.Generator().manual_seed(generator_seed(opts.seed, 1))
        self.clip_generator = torch.Generator().manual_seed(generator_seed(opts.seed, 2))
        self.step, self.best, self.since_best, self.stopped = 0, math.inf, 0, False

    # ------------------------------------------------------------------ one step (Eq. 5)

    def train_step(self) -> dict[str, float]:
        o = self.opts
        self.net.train()
        frames, labels = self.clips.sample(o.batch_size, o.min_length, o.max_length, self.clip_generator)
        if self.aug is not None:
            frames = self.aug(frames, self.aug_generator)
        pred, _ = self.net(frames.to(self.device))
        loss, t_mse, r_mse = deepvo_loss(pred, labels.to(self.device), o.kappa)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"step {self.step + 1}: non-finite loss ({loss.item()}); lower --lr")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"loss": loss.item(), "t_mse": t_mse.item(), "r_mse": r_mse.item(), "length": frames.shape[1],
                "lr": self.optimizer.param_groups[0]["lr"]}

    @torch.inference_mode()
    def validate(self) -> dict[str, float] | None:
        """Eq. 5 over consecutive clips of ``--max-length`` frames of the val sequences (weighted by steps)."""
        if self.val is None:
            return None
        self.net.eval()
        total, n = torch.zeros(3, dtype=torch.float64), 0
        for frames, labels in self.val.windows(self.opts.max_length):
            pred, _ = self.net(frames.to(self.device))
            terms = deepvo_loss(pred, labels.to(self.device), self.opts.kappa)
            total += torch.tensor([t.item() for t in terms], dtype=torch.float64) * labels.shape[1]
            n += labels.shape[1]
        self.net.train()
        loss, t_mse, r_mse = (total / max(n, 1)).tolist()
        return {"loss": loss, "t_mse": t_mse, "r_mse": r_mse}

    # ------------------------------------------------------------------ checkpoints

    def save(self, name: str, weights_only: bool = False) -> None:
        state = {"model": self.net.state_dict(), "step": self.step, "best_val": self.best, "options": asdict(self.opts),
                 "since_best": self.since_best, "stopped": self.stopped}
        if not weights_only:
            state.update(optimizer=self.optimizer.state_dict(), clip_rng=self.clip_generator.get_state(),
                         cuda_rng=cuda_rng_states(self.device.type == "cuda"), **rng_states(self.aug_generator))
        atomic_write(self.out / name, lambda f: torch.save(state, f))

    def load(self, path: Path) -> None:
        """Continue from a last.pt: weights, optimiser, step, early-stop state and every RNG state."""
        ckpt = read_checkpoint(path, ())
        missing = [k for k in CKPT_KEYS if k not in ckpt]
        if missing:
            raise ValueError(f"--resume: {path} is not a DeepVO last.pt (missing {', '.join(missing)})")
        defaults = asdict(DeepVOOptions())
        mine = asdict(self.opts)
        options = checkpoint_options(ckpt, path)
        changed = sorted(k for k, v in mine.items()
                         if k not in self.RESUMABLE and jsonish(options.get(k, defaults.get(k))) != jsonish(v))
        if changed:
            raise ValueError(f"--resume with options that differ from the run's ({path}): {', '.join(changed)}")
        sc_load_weights(self.net, ckpt["model"], path, "model")
        load_optimizer_state(self.optimizer, ckpt["optimizer"], path)
        try:  # plain objects: a damaged one must name the file, not raise from inside torch
            set_rng_states(self.aug_generator, ckpt)
            self.clip_generator.set_state(ckpt["clip_rng"])
            set_cuda_rng_states(ckpt.get("cuda_rng"), self.device.type == "cuda")
            self.step, self.best = int(ckpt["step"]), float(ckpt["best_val"])
            self.since_best = int(ckpt["since_best"])
            # the early stop under this run's --patience (resumable): a larger one, or 0, trains on; a
            # smaller one that the validations without a better loss already reach stops at once
            self.stopped = 0 < self.opts.patience <= self.since_best
        except (KeyError, TypeError, AttributeError, ValueError, RuntimeError, IndexError) as e:
            raise ValueError(f"{path}: its RNG states or step counters cannot be restored ({first_line(e)}): "
                             "the file is damaged or not a DeepVO last.pt") from None
        best = best_on_this_validation(self.best, options, mine, defaults, path)
        if best != self.best:  # other validation frames: the count towards the early stop starts again too
            self.best, self.since_best, self.stopped = best, 0, False

    # ------------------------------------------------------------------ the loop (integrations/loop.py)

    def train_steps(self) -> Iterator[dict[str, float]]:
        return (self.train_step() for _ in itertools.count())

    def on_validation(self, better: bool) -> None:
        """The early stop: ``--patience`` validations in a row without a better loss stop the run."""
        self.since_best = 0 if better else self.since_best + 1
        if self.opts.patience and self.since_best >= self.opts.patience:
            self.stopped = True
            print(f"early stop at step {self.step}: {self.since_best} validations without a better val loss "
                  f"(best {self.best:.5f})", file=sys.stderr)


def train(opts: DeepVOOptions) -> Path:
    """Train one run (the Python entry point of ``train``): check the options (ValueError naming every
    problem, as the command line finds them), the data, write config, fit."""
    problems = problems_of(opts, check_options)
    if problems:
        raise ValueError("train options: " + "; ".join(problems))
    prepare_run(opts)
    return DeepVOTrainer(opts).fit()
