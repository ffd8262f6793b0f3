"""SC-Depth v1 training with none | standard | naive | augundo augmentation.

``python -m integrations.sc_depth train --data DIR --out RUN [...]`` (see :mod:`.options`).

One step reads like the paper: build the views of the snippet (:mod:`.modes`), predict depth of
every frame, undo the augmentation on it (augundo), predict the poses in both directions, and
minimise Eq. 3.8 ``L = a L_P^M + b L_S + c L_GC`` (photo 1, smooth 0.1, geometry 0.5). Adam 1e-4.

Run folder: ``config.json`` (every option), ``log.csv`` (one row per step, ``step`` 1..N, kept
exact across ``--resume``), ``last.pt`` (written atomically at ``--checkpoint-every`` and at
the end, with the optimiser and every RNG state, so a resumed CPU run equals an uninterrupted
one), ``best.pt`` (lowest validation abs_rel on ``val``, weights only). Under ``torchrun`` it
trains data-parallel (gloo on CPU, nccl on GPU): each rank on its DistributedSampler share,
gradients averaged with one all-reduce per step, rank 0 alone writes.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import sys
import warnings
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler

import augundo

from .data import FrameDataset, TripletDataset, read_split
from .losses import LossWeights, total_loss
from .metrics import depth_metrics
from .modes import Snippet, Views, make_views
from .networks import DispResNet, PoseResNet
from .options import TrainOptions, parse_train

# Step statistics, named once: the loss terms, the mask fractions and the diagnostics of the
# degenerate phase (docs/training.md): mean translation norm of the predicted poses, their forward
# component (> 0: the camera moves forward), and the target depth's range.
STEP_STATS = ("loss", "photo", "smooth", "geometry", "valid_frac", "photo_frac", "auto_frac",
              "t_norm", "t_fwd", "depth_min", "depth_med", "depth_max")
LOG_FIELDS = ["step", *STEP_STATS, "skipped", "lr"]
VAL_FIELDS = ["step", "abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "scale"]  # val.csv, one row per validation


class Trainer:
    """Holds the networks, optimiser, data and RNG state of one run; ``fit()`` trains to ``opts.steps``."""

    def __init__(self, opts: TrainOptions, train_set: torch.utils.data.Dataset | None = None) -> None:
        """``train_set`` replaces the data read from ``opts.data`` (benchmarks, tests)."""
        self.opts = opts
        self.rank, self.world = _init_distributed(opts.device)
        self.device = _device(opts.device, self.rank)
        self.out = Path(opts.out)
        torch.manual_seed(opts.seed)  # network initialisation (identical on every rank)
        self.depth_net = DispResNet(opts.num_layers, opts.pretrained).to(self.device)
        self.pose_net = PoseResNet(18, opts.pretrained if opts.num_layers == 18 else None).to(self.device)
        params = list(self.depth_net.parameters()) + list(self.pose_net.parameters())
        self.optimizer = torch.optim.Adam(params, lr=opts.lr, betas=(0.9, 0.999))
        if self.world > 1:
            self._broadcast(with_parameters=True)  # every replica starts from rank 0's weights
        self.weights = LossWeights(opts.photo_weight, opts.smooth_weight, opts.geometry_weight)
        self.pipe = augundo.preset(opts.preset, disable=opts.disable) if opts.aug in ("naive", "augundo") else None
        self.aug_generator = torch.Generator().manual_seed(opts.seed * 1_000_003 + self.rank)
        self.train_set = train_set if train_set is not None else TripletDataset(
            opts.data, "train", size=opts.size, sequences=opts.train_sequences, max_frames=opts.max_frames)
        self.sampler = DistributedSampler(self.train_set, num_replicas=self.world, rank=self.rank,
                                          shuffle=True, seed=opts.seed, drop_last=True)
        self.steps_per_epoch = len(self.sampler) // opts.batch_size
        if self.steps_per_epoch == 0:
            raise ValueError(f"--data {opts.data}: {len(self.train_set)} training triplets are fewer than "
                             f"--batch-size {opts.batch_size} x {self.world} process(es)")
        self.val_set = _val_set(opts) if train_set is None and opts.val_every else None
        self.step, self.best = 0, math.inf
        self.bad_in_a_row = 0

    # ------------------------------------------------------------------ one step (Eq. 3.8)

    def predict_depths(self, views: Views) -> tuple[list[list[torch.Tensor]], list[torch.Tensor | None]]:
        """Depth (1/disp, every scale the loss uses) of tgt and refs, back in the loss frame."""
        frames = [views.depth_in.tgt, *views.depth_in.refs]
        n = self.opts.num_scales
        depths = [[1.0 / d for d in self.depth_net(f)[:n]] for f in frames]  # one call per frame, as released
        return views.undo(depths)

    def predict_poses(self, views: Views) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """6-DoF poses tgt->ref and ref->tgt, two forward passes each (not a matrix inverse)."""
        tgt = views.pose_in.tgt
        poses = [self.pose_net(tgt, r) for r in views.pose_in.refs]
        poses_inv = [self.pose_net(r, tgt) for r in views.pose_in.refs]
        return poses, poses_inv

    def compute_losses(self, views: Views, depths, valids, poses, poses_inv):
        """Eq. 3.8 on the loss frames, masked by undo's validity in augundo mode."""
        loss = views.loss
        return total_loss(loss.tgt, loss.refs, depths[0], depths[1:], poses, poses_inv, loss.K,
                          valids[0], ref_valids=valids[1:], weights=self.weights,
                          max_scales=self.opts.num_scales, align_corners=self.opts.align_corners,
                          min_valid=self.opts.min_valid)

    def train_step(self, batch: dict) -> dict[str, float]:
        self.depth_net.train()
        self.pose_net.train()
        # BatchNorm running statistics move in the forward pass; keep them to undo a skipped step
        buffers = [b.detach().clone() for net in self._nets() for b in net.buffers()]
        views = make_views(self.opts.aug, Snippet.from_batch(batch, self.device), self.pipe, self.aug_generator,
                           augment_refs=self.opts.augment_refs)
        depths, valids = self.predict_depths(views)
        poses, poses_inv = self.predict_poses(views)
        loss, terms = self.compute_losses(views, depths, valids, poses, poses_inv)
        finite = torch.isfinite(loss.detach()).float()
        if self.world > 1:  # every rank must agree to skip, or the gradient all-reduce would hang
            dist.all_reduce(finite, op=dist.ReduceOp.MIN)
        self.optimizer.zero_grad(set_to_none=True)
        if finite.item() < 1:
            for b, saved in zip((b for net in self._nets() for b in net.buffers()), buffers):
                b.copy_(saved)
            self.bad_in_a_row += 1
            warnings.warn(f"step {self.step + 1}: non-finite loss ({loss.item()}), step skipped", RuntimeWarning)
            if self.bad_in_a_row >= self.opts.max_bad_steps:
                raise FloatingPointError(f"{self.bad_in_a_row} non-finite losses in a row (last at step "
                                         f"{self.step + 1}); lower --lr or check the data")
            return {**dict.fromkeys(STEP_STATS, float("nan")), "skipped": 1}
        self.bad_in_a_row = 0
        loss.backward()
        if self.world > 1:
            self._average_gradients()
        self.optimizer.step()
        if self.world > 1:
            self._broadcast(with_parameters=False)  # BatchNorm statistics follow rank 0, as DDP's
        stats = torch.stack([loss.detach(), *(terms[k] for k in STEP_STATS[1:4]),
                             valids[0].float().mean() if valids[0] is not None else loss.new_tensor(1.0),
                             terms["photo_frac"], terms["auto_frac"], *_diagnostics(depths[0][0], poses)])
        if self.world > 1:
            dist.all_reduce(stats)
            stats /= self.world
        return dict(zip(STEP_STATS, stats.tolist()), skipped=0)

    # ------------------------------------------------------------------ validation

    @torch.no_grad()
    def validate(self) -> dict[str, float] | None:
        if self.val_set is None:
            return None
        self.depth_net.eval()
        gts, preds = [], []
        loader = DataLoader(self.val_set, batch_size=8, num_workers=0)
        for item in loader:
            depth = 1.0 / self.depth_net(item["image"].to(self.device))[0]
            preds.append(depth[:, 0].cpu().numpy())
            gts.append(item["depth"][:, 0].numpy())
        self.depth_net.train()
        return depth_metrics(np.concatenate(gts), np.concatenate(preds), max_depth=80.0)

    # ------------------------------------------------------------------ checkpoints

    # options that may change on --resume; every other option must match the checkpoint's
    RESUMABLE = frozenset({"steps", "resume", "progress", "workers", "device", "checkpoint_every", "val_every",
                           "val_frames", "max_bad_steps"})

    def _rng_states(self) -> dict:
        """This rank's RNG states; under torchrun, every rank's (a collective: all ranks call it)."""
        mine = {"aug_rng": self.aug_generator.get_state(), "torch_rng": torch.get_rng_state()}
        if self.world == 1:
            return mine
        everyone = [None] * self.world
        dist.all_gather_object(everyone, mine)
        return {k: [r[k] for r in everyone] for k in mine}

    def state(self) -> dict:
        return {
            "depth_net": self.depth_net.state_dict(), "pose_net": self.pose_net.state_dict(),
            "optimizer": self.optimizer.state_dict(), "step": self.step, "best_abs_rel": self.best,
            **self._rng_states(), "world_size": self.world,
            "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
            "options": asdict(self.opts),
        }

    def save(self, name: str, weights_only: bool = False) -> None:
        """Write RUN/name atomically (temp file, fsync, rename); ``weights_only`` keeps just the weights.

        Called on every rank (gathering the RNG states is collective); rank 0 alone writes.
        """
        state = self.state() if not weights_only else {
            "depth_net": self.depth_net.state_dict(), "pose_net": self.pose_net.state_dict(),
            "step": self.step, "best_abs_rel": self.best, "options": asdict(self.opts)}
        if self.rank == 0:
            _atomic_write(self.out / name, lambda f: torch.save(state, f))

    def load(self, path: Path) -> None:
        """Continue from a last.pt: weights, optimiser, step, every RNG state (this rank's)."""
        ckpt = torch.load(path, map_location="cpu", weights_only=False)  # RNG states must stay on the CPU
        defaults = asdict(TrainOptions())  # an option added after the run was written had its default
        changed = sorted(k for k, v in asdict(self.opts).items()
                         if k not in self.RESUMABLE and _jsonish(ckpt["options"].get(k, defaults[k])) != _jsonish(v))
        if changed:
            raise ValueError(f"--resume with options that differ from the run's ({path}): {', '.join(changed)}")
        if int(ckpt.get("world_size", 1)) != self.world:
            raise ValueError(f"--resume: {path} was written by {ckpt.get('world_size', 1)} process(es), "
                             f"this run has {self.world}")
        self.depth_net.load_state_dict(ckpt["depth_net"])
        self.pose_net.load_state_dict(ckpt["pose_net"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.step, self.best = int(ckpt["step"]), float(ckpt["best_abs_rel"])
        pick = (lambda v: v[self.rank]) if self.world > 1 else (lambda v: v)
        self.aug_generator.set_state(pick(ckpt["aug_rng"]))
        torch.set_rng_state(pick(ckpt["torch_rng"]))
        if ckpt.get("cuda_rng") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(ckpt["cuda_rng"])

    # ------------------------------------------------------------------ the loop

    def batches(self):
        """The remaining batches, epoch by epoch, from the current step (exact on resume)."""
        b = self.opts.batch_size
        while True:
            epoch, skip = divmod(self.step, self.steps_per_epoch)
            self.sampler.set_epoch(epoch)
            order = list(self.sampler)
            chunks = [order[i * b:(i + 1) * b] for i in range(self.steps_per_epoch)][skip:]
            yield from DataLoader(self.train_set, batch_sampler=chunks, num_workers=self.opts.workers)

    def fit(self) -> Path:
        opts = self.opts
        log = _Log(self.out / "log.csv", self.rank == 0, LOG_FIELDS)
        self.val_log = _Log(self.out / "val.csv", self.rank == 0, VAL_FIELDS)
        if opts.resume and (self.out / "last.pt").exists():
            self.load(self.out / "last.pt")
            log.truncate_after(self.step)
            self.val_log.truncate_after(self.step)
        elif self.rank == 0:
            log.start()
            self.val_log.start()
        bar = _progress(opts, self.rank, self.step)
        batches = self.batches()
        while self.step < opts.steps:
            terms = self.train_step(next(batches))
            self.step += 1
            log.write({"step": self.step, **terms, "lr": self.optimizer.param_groups[0]["lr"]})
            if bar is not None:
                bar.update(1)
                bar.set_postfix({k: f"{terms[k]:.4f}" for k in ("loss", "photo", "smooth", "geometry")})
            if opts.val_every and self.step % opts.val_every == 0:
                self._validate_and_keep_best(bar)
            if self.step % opts.checkpoint_every == 0 or self.step == opts.steps:
                self.save("last.pt")
        if bar is not None:
            bar.close()
        if self.world > 1:
            self._check_replicas_in_sync()
        return self.out

    # ------------------------------------------------------------------ data parallel

    def _nets(self):
        return (self.depth_net, self.pose_net)

    def _average_gradients(self) -> None:
        """Data-parallel step: one all-reduce of every gradient, flattened, divided by the world.

        DistributedDataParallel's autograd hooks assume one forward per backward; an SC-Depth
        step runs 3 depth and 4 pose forwards (as released), and the depth heads of unused
        scales get no gradient, so the averaging is done here, explicitly, after backward.
        """
        params = [p for net in self._nets() for p in net.parameters()]
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world
        offset = 0
        for p in params:
            n = p.numel()
            p.grad = flat[offset:offset + n].view_as(p).clone()
            offset += n

    def _broadcast(self, with_parameters: bool) -> None:
        for net in self._nets():
            tensors = list(net.buffers()) + (list(net.parameters()) if with_parameters else [])
            for t in tensors:
                dist.broadcast(t.data, src=0)

    def _check_replicas_in_sync(self) -> None:
        """Every rank must end with the same weights (gradients were averaged); fail loudly if not."""
        params = [p for net in self._nets() for p in net.parameters()]
        checksum = torch.stack([p.detach().double().sum() for p in params]).to(self.device)
        gathered = [torch.empty_like(checksum) for _ in range(self.world)]
        dist.all_gather(gathered, checksum)
        if any(not torch.equal(gathered[0], g) for g in gathered[1:]):
            raise RuntimeError("DDP replicas diverged: the ranks hold different weights after training")

    def _validate_and_keep_best(self, bar) -> None:
        metrics = self.validate() if self.rank == 0 else None
        if metrics is None:
            return
        if bar is not None:
            bar.write(f"step {self.step}: val abs_rel {metrics['abs_rel']:.4f} a1 {metrics['a1']:.4f}")
        self.val_log.write({"step": self.step, **metrics})
        if metrics["abs_rel"] < self.best:
            self.best = metrics["abs_rel"]
            self.save("best.pt", weights_only=True)


# ---------------------------------------------------------------------- helpers


@torch.no_grad()
def _diagnostics(depth: torch.Tensor, poses: list[torch.Tensor]) -> list[torch.Tensor]:
    """t_norm, t_fwd, depth min / median / max of one step (see STEP_STATS).

    ``t_fwd`` is half of tz(t -> t-1) - tz(t -> t+1): a camera moving forward sees points come closer
    in the next frame (tz < 0 towards t+1, > 0 towards t-1), so it is > 0 for forward motion and
    near 0 when the translation collapses; NaN without two references.
    """
    t = torch.stack([p[:, :3] for p in poses])  # (refs, B, 3)
    t_norm = t.norm(dim=-1).mean()
    t_fwd = (t[0, :, 2] - t[-1, :, 2]).mean() / 2 if len(poses) >= 2 else t_norm.new_tensor(float("nan"))
    d = depth.detach().float()
    return [t_norm, t_fwd, d.min(), d.median(), d.max()]


class _Log:
    """A CSV log (log.csv, val.csv) with a ``step`` column; on resume, rows past the checkpoint are dropped."""

    def __init__(self, path: Path, active: bool, fields: list[str]) -> None:
        self.path, self.active, self.fields = path, active, fields

    def start(self) -> None:
        with self.path.open("w", newline="") as f:
            csv.writer(f).writerow(self.fields)

    def truncate_after(self, step: int) -> None:
        if not self.active:
            return
        if not self.path.exists():
            return self.start()
        with self.path.open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]

        def write(f):
            text = io.StringIO()
            w = csv.DictWriter(text, self.fields, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
            f.write(text.getvalue().encode())

        _atomic_write(self.path, write)  # a crash here never loses the log

    def write(self, row: dict) -> None:
        if self.active:
            with self.path.open("a", newline="") as f:
                csv.DictWriter(f, self.fields).writerow({k: row.get(k, "") for k in self.fields})


def _atomic_write(path: Path, write) -> None:
    """``write(binary file)`` into a temp file beside ``path``, fsync, rename over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)  # atomic: a crash never leaves a half-written file
    finally:
        tmp.unlink(missing_ok=True)


def _jsonish(v):
    """Options compared as they are stored (tuples become lists)."""
    return json.loads(json.dumps(v))


def _init_distributed(device: str) -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    return dist.get_rank(), dist.get_world_size()


def _device(name: str, rank: int) -> torch.device:
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device is available")
        local = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local)
        return torch.device("cuda", local)
    return torch.device("cpu")


def _val_set(opts: TrainOptions) -> FrameDataset | None:
    try:
        names = read_split(opts.data, "val")
    except (FileNotFoundError, ValueError):
        return None
    sets = [FrameDataset(Path(opts.data) / n, size=opts.size) for n in names]
    sets = [s for s in sets if s.sequence.depth is not None]
    if not sets:
        return None
    frames = torch.utils.data.ConcatDataset(sets)
    keep = np.linspace(0, len(frames) - 1, min(opts.val_frames, len(frames))).round().astype(int)
    return torch.utils.data.Subset(frames, sorted(set(keep.tolist())))


def _progress(opts: TrainOptions, rank: int, start: int):
    if rank != 0 or not opts.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=opts.steps, initial=start, desc=f"train {opts.aug}", unit="step", dynamic_ncols=True)


def prepare_run(opts: TrainOptions) -> None:
    """Check the data, create RUN/ and write config.json (rank 0)."""
    data = Path(opts.data)
    if not data.is_dir():
        raise FileNotFoundError(f"--data {data}: no such folder")
    out = Path(opts.out)
    if opts.resume and not (out / "last.pt").exists():
        raise FileNotFoundError(f"--resume: {out / 'last.pt'} does not exist")
    if not opts.resume and out.exists() and any(out.glob("*.pt")):
        raise FileExistsError(f"--out {out} already holds a run; pass --resume to continue it or choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    if int(os.environ.get("RANK", "0")) == 0 and not opts.resume:  # a resumed run keeps its config
        opts.save(out / "config.json")


def train(opts: TrainOptions) -> Path:
    """Train one run (the Python entry point of the ``train`` command)."""
    prepare_run(opts)
    return Trainer(opts).fit()


def main(argv: list[str]) -> int:
    opts = parse_train(argv)
    try:
        train(opts)
    except (FileNotFoundError, FileExistsError, ValueError, FloatingPointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    return 0
