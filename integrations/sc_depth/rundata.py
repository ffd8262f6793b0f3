"""The data of one SC-Depth run: this rank's training triplets in batches, exact from any step, and val frames.

The training triplets are sharded over the processes by a ``DistributedSampler`` (shuffled with
``--seed``, ``drop_last``) and each epoch's order is cut into ``--batch-size`` batches, so the batch
of step ``s`` depends only on ``s``: a resumed run reads the batches an uninterrupted one would.
"""
from __future__ import annotations

import warnings

from torch.utils.data import DataLoader, Dataset, DistributedSampler

from ..world.layout import TripletDataset, validation_frames
from .options import TrainOptions

__all__ = ["RunData"]


class RunData:
    """Training triplets, their sampler and the validation frames of one run (on one rank).

    Args:
        opts: the run's options (``data``, ``size``, ``train_sequences``, ``max_frames``, ``batch_size``,
            ``seed``, ``workers``, ``val_every``, ``val_frames``).
        rank, world_size: this process and the number of processes.
        train_set: replaces the triplets read from ``opts.data`` (benchmarks, tests); there is no
            validation then.

    Raises:
        ValueError: fewer training triplets than one batch on every process.
    """

    def __init__(self, opts: TrainOptions, rank: int, world_size: int, train_set: Dataset | None = None) -> None:
        self.batch_size, self.workers = opts.batch_size, opts.workers
        self.train_set = train_set if train_set is not None else TripletDataset(
            opts.data, "train", size=opts.size, sequences=opts.train_sequences, max_frames=opts.max_frames)
        self.sampler = DistributedSampler(self.train_set, num_replicas=world_size, rank=rank,
                                          shuffle=True, seed=opts.seed, drop_last=True)
        self.steps_per_epoch = len(self.sampler) // opts.batch_size
        if self.steps_per_epoch == 0:
            raise ValueError(f"--data {opts.data}: {len(self.train_set)} training triplets are fewer than "
                             f"--batch-size {opts.batch_size} x {world_size} process(es)")
        self.val_set = validation_frames(opts.data, opts.size, opts.val_frames) \
            if train_set is None and opts.val_every else None
        if train_set is None and opts.val_every and self.val_set is None and rank == 0:
            warnings.warn(f"--val-every {opts.val_every}: {opts.data} has no validation frames with depth (no "
                          "val.txt, or its sequences have no depth maps): no val.csv rows and no best.pt; "
                          "--val-every 0 silences this", UserWarning, stacklevel=2)

    def epoch_from(self, step: int) -> DataLoader:
        """The batches of ``step``'s epoch, from ``step``'s on (this rank's share of that epoch's order)."""
        b = self.batch_size
        epoch, skip = divmod(step, self.steps_per_epoch)
        self.sampler.set_epoch(epoch)
        order = list(self.sampler)
        chunks = [order[i * b:(i + 1) * b] for i in range(self.steps_per_epoch)][skip:]
        return DataLoader(self.train_set, batch_sampler=chunks, num_workers=self.workers)
