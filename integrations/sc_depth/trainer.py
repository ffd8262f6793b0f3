"""SC-Depth v1 training (the paper's step and the loop) with none | standard | naive | augundo views.

One step reads like the paper: build the views of the snippet (:mod:`.modes`), predict the depth of
every frame, undo the augmentation on it (augundo), predict the poses in both directions, and
minimise Eq. 3.8 ``L = a L_P^M + b L_S + c L_GC`` (photo 1, smooth 0.1, geometry 0.5) with Adam 1e-4.
The loop around the step (logs, resume, validation, checkpoints) is :class:`integrations.loop.TrainLoop`;
data: :mod:`.rundata`; run files: :mod:`.runfiles`; processes: :mod:`.distributed`; command line: :mod:`.cli`.
"""
from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader

from .. import memory
from ..loop import TrainLoop, generator_seed
from .cli import prepare_run
from .degrees import build_pipeline
from .distributed import DataParallel, SkipNonFinite, device_for
from .metrics import depth_metrics
from .model.losses import LossWeights, total_loss
from .model.networks import DispResNet, PoseResNet
from .modes import Predictions, Snippet, Views, make_views
from .options import LEGACY_DEFAULTS, TrainOptions, check_options, problems_of, resumable_options
from .pruning import build_pruner
from .rundata import RunData
from .runfiles import Checkpoints, load_init_weights
from .stats import LOG_FIELDS, STEP_STATS, VAL_FIELDS, step_stats


class Trainer(TrainLoop):
    """Networks, optimiser, data and RNG state of one run; ``fit()`` trains to ``opts.steps``."""

    RESUMABLE = resumable_options()  # options that may change on --resume
    LOG_FIELDS, VAL_FIELDS, BEST = LOG_FIELDS, VAL_FIELDS, "abs_rel"  # the loop's files (integrations/loop.py)
    BAR_TERMS, VAL_TERMS = ("loss", "photo", "smooth", "geometry"), ("abs_rel", "a1")

    def __init__(self, opts: TrainOptions, train_set: torch.utils.data.Dataset | None = None) -> None:
        """``train_set`` replaces the data read from ``opts.data`` (benchmarks, tests)."""
        self.opts, self.out = opts, Path(opts.out)
        self.dp = DataParallel(opts.device)
        self.rank, self.world_size = self.dp.rank, self.dp.world_size
        self.device = device_for(opts.device, self.rank)
        torch.manual_seed(opts.seed)  # network initialisation (identical on every rank)
        self.memory_format = torch.channels_last if opts.channels_last else torch.contiguous_format
        imagenet = not opts.resume  # a resume takes every weight from last.pt (the ImageNet file may have moved)
        self.depth_net = DispResNet(opts.num_layers, opts.pretrained if imagenet else None).to(
            self.device, memory_format=self.memory_format)
        self.pose_net = PoseResNet(18, opts.pose_weights if imagenet else None).to(
            self.device, memory_format=self.memory_format)  # ResNet18, as released
        self.nets = (self.depth_net, self.pose_net)
        if opts.init is not None and not opts.resume:  # one dense run serves every method (a resume has last.pt)
            load_init_weights(opts.init, {"depth_net": self.depth_net, "pose_net": self.pose_net}, opts.num_layers)
        self.optimizer = torch.optim.Adam([p for n in self.nets for p in n.parameters()], lr=opts.lr, betas=(0.9, 0.999),
                                          fused=True)  # Adam's update in one kernel: the same numbers, 3x faster on a CPU
        self.pruner = build_pruner(opts, {"depth": self.depth_net, "pose": self.pose_net}, self.optimizer,
                                   self.out, self.rank == 0)  # inert for --prune none (pruning/admm.py)
        self.dp.broadcast(self.nets, with_parameters=True)  # every replica starts from rank 0's weights
        self.weights = LossWeights(opts.photo_weight, opts.smooth_weight, opts.geometry_weight)
        self.pipe = build_pipeline(opts.preset, opts.disable, opts.degree) if opts.aug in ("naive", "augundo") else None
        self.aug_generator = torch.Generator().manual_seed(generator_seed(opts.seed, self.rank))
        self.data = RunData(opts, self.rank, self.world_size, train_set)  # triplets, sampler, val frames
        self.skips = SkipNonFinite(self.dp, opts.max_bad_steps)  # a non-finite loss skips the step on every rank
        self.checkpoints = Checkpoints(self.out, self.dp, {"depth_net": self.depth_net, "pose_net": self.pose_net},
                                       self.optimizer, self.aug_generator, opts.stored(),
                                       extras={"pruning": self.pruner} if self.pruner.active else None,
                                       optional={"skips": self.skips})  # non-finite losses in a row go on counting

    # ------------------------------------------------------------------ one step (Eq. 3.8)

    def predict_depths(self, views: Views) -> tuple[list[list[Tensor]], list[Tensor | None]]:
        """Depth (1/disp, every scale the loss uses) of target and refs, back in the loss frame."""
        frames, n = [views.depth_in.tgt, *views.depth_in.refs], self.opts.num_scales
        if self.opts.stacked_depth:  # one call over 3B frames: BatchNorm sees them together
            scales = [d.chunk(len(frames)) for d in self.depth_net(torch.cat(frames))[:n]]
            disps = [[s[f] for s in scales] for f in range(len(frames))]
        else:  # one call per frame, as released
            disps = [self.depth_net(f)[:n] for f in frames]
        return views.undo([[1.0 / d for d in frame] for frame in disps])

    def predict(self, views: Views) -> Predictions:
        """Depths (undone) and 6-DoF poses both ways: pose_net(tgt, ref) and pose_net(ref, tgt), not an inverse."""
        depths, valids = self.predict_depths(views)
        tgt, refs = views.pose_in.tgt, views.pose_in.refs
        return Predictions(depths, valids, [self.pose_net(tgt, r) for r in refs], [self.pose_net(r, tgt) for r in refs])

    def compute_losses(self, views: Views, pred: Predictions) -> tuple[Tensor, dict[str, Tensor]]:
        """Eq. 3.8 on the loss frames, masked by the undo's validity in augundo mode."""
        loss = views.loss
        return total_loss(loss.tgt, loss.refs, pred.depths[0], pred.depths[1:], pred.poses, pred.poses_inv, loss.K,
                          pred.valids[0], ref_valids=pred.valids[1:], weights=self.weights,
                          max_scales=self.opts.num_scales, align_corners=self.opts.align_corners,
                          min_valid=self.opts.min_valid)

    def train_step(self, batch: dict) -> dict[str, float]:
        """One optimiser step on ``batch``: its STEP_STATS averaged over the ranks, and ``skipped``."""
        for net in self.nets:
            net.train()
        self.skips.keep(self.nets)  # a skipped step leaves the BatchNorm statistics as they were
        views = make_views(self.opts.aug, Snippet.from_batch(batch, self.device, self.memory_format), self.pipe,
                           self.aug_generator, augment_refs=self.opts.augment_refs)
        pred = self.predict(views)
        loss, terms = self.compute_losses(views, pred)
        self.optimizer.zero_grad(set_to_none=True)
        if not self.skips.finite(loss, self.step + 1):
            return {**dict.fromkeys(STEP_STATS, float("nan")), "skipped": 1}
        (loss + self.pruner.penalty()).backward()  # + Eq. 3.11's ADMM term during ADMM (0 otherwise)
        self.dp.average_gradients(self.nets)
        self.optimizer.step()
        self.dp.broadcast(self.nets, with_parameters=False)  # BatchNorm statistics follow rank 0, as DDP's
        stats = step_stats(loss, terms, pred.valids[0], pred.depths[0][0], pred.poses)
        return dict(zip(STEP_STATS, self.dp.mean(stats).tolist()), skipped=0)

    # ------------------------------------------------------------------ the loop: validation, checkpoints, hooks (integrations/loop.py)

    @torch.inference_mode()
    def validate(self) -> dict[str, float] | None:
        """Median-scaled depth metrics on the validation frames (at most ``--val-frames``)."""
        if self.data.val_set is None:
            return None
        self.depth_net.eval()
        gts, preds = [], []
        for item in DataLoader(self.data.val_set, batch_size=8, num_workers=0):
            preds.append((1.0 / self.depth_net(item["image"].to(self.device))[0])[:, 0].cpu().numpy())
            gts.append(item["depth"][:, 0].numpy())
        self.depth_net.train()
        return depth_metrics(np.concatenate(gts), np.concatenate(preds), max_depth=80.0)

    def save(self, name: str, weights_only: bool = False) -> None:
        """Write RUN/name atomically (:class:`.runfiles.Checkpoints`); every rank calls it."""
        self.checkpoints.save(name, self.step, self.best, weights_only)

    def load(self, path: Path) -> None:
        """Continue from a last.pt: weights, optimiser, step, every RNG state (this rank's)."""
        defaults = {**asdict(TrainOptions()), **LEGACY_DEFAULTS}  # for options newer than the run
        self.step, self.best = self.checkpoints.load(path, defaults, self.RESUMABLE)

    def batches(self):
        """The remaining batches, epoch by epoch, from the current step (exact on resume)."""
        while True:
            yield from self.data.epoch_from(self.step)

    def train_steps(self):
        return map(self.train_step, self.batches())

    def on_fresh_start(self) -> None:
        self.pruner.advance(self.step)  # a run whose dense phase is empty starts in ADMM

    def after_step(self) -> dict:
        self.pruner.after_step(self.step)  # masks re-applied; Z/U updates; hard pruning at the phase boundary
        return {"lr": self.optimizer.param_groups[0]["lr"], **self.pruner.log_row()}

    def improves(self, metrics: dict[str, float]) -> bool:
        return self.pruner.final_phase and super().improves(metrics)  # a pruning run's best.pt is pruned

    def fit(self) -> Path:
        """Train to ``opts.steps`` (:meth:`integrations.loop.TrainLoop.fit`); every replica must end equal."""
        out = super().fit()
        self.dp.check_replicas(self.nets, self.device)
        return out


def train(opts: TrainOptions) -> Path:
    """Train one run (the Python entry point of the ``train`` command): check the data, write config, fit.

    ``opts`` get the command line's checks first (ValueError naming every problem). ``opts.malloc ==
    "keep"`` (the default) makes the whole process keep the memory it frees (integrations/memory.py),
    so that the run's config.json says what the run had, whichever way it was started; pass
    ``malloc="default"`` to leave the C library's allocator alone."""
    problems = problems_of(opts, check_options)
    if problems:
        raise ValueError("train options: " + "; ".join(problems))
    if not memory.use_malloc(opts.malloc) and opts.malloc == "keep":
        print("train: --malloc keep has no effect here (the C library is not glibc)", file=sys.stderr)
    prepare_run(opts)
    return Trainer(opts).fit()
