"""wrap(): augment any iterable of batches where the model runs."""
from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence

import torch

from .pipeline import Pipeline, make_generator
from .record import Record


def _to_dict(batch: object, keys: Sequence[str] | None) -> dict:
    if isinstance(batch, Mapping):
        return dict(batch)
    if isinstance(batch, (tuple, list)):
        if keys is None:
            raise ValueError("batch is a tuple/list: pass keys=(...) naming its entries, e.g. keys=('image', 'sparse_depth', 'intrinsics')")
        if len(keys) != len(batch):
            raise ValueError(f"batch has {len(batch)} entries but keys names {len(keys)}: {tuple(keys)}")
        return dict(zip(keys, batch))
    raise TypeError(f"batch must be a dict or a tuple/list of tensors, got {type(batch).__name__}")


def _move(batch: dict, device: torch.device | None) -> dict:
    if device is None:
        return batch
    # non_blocking only towards an accelerator: a copy to the host must be complete before the
    # pipeline checks the values on the CPU
    fast = device.type != "cpu"

    def move(v: object) -> object:  # nested lists, tuples and dicts too (default_collate makes them)
        if isinstance(v, torch.Tensor):
            return v.to(device, non_blocking=fast)
        if isinstance(v, Mapping):
            return {k: move(x) for k, x in v.items()}
        if isinstance(v, tuple) and hasattr(v, "_fields"):  # a namedtuple takes its fields as arguments
            return type(v)(*map(move, v))
        if isinstance(v, (list, tuple)):
            return type(v)(map(move, v))
        return v

    return {k: move(v) for k, v in batch.items()}


class wrap:  # noqa: N801 - a function-like iterable, named as the issue's API
    """Wrap ANY iterable of batches: yields ``(out, record, original_batch)``.

    Each batch is turned into a dict (tuples via ``keys``), moved to ``device`` first so the
    augmentation runs where the model runs, then augmented by ``pipe``. ``len()`` works when
    the loader has one, so progress bars can show it.

    Args:
        loader: an iterable of dict batches, or of tuples/lists with ``keys``.
        pipe: the :class:`Pipeline`.
        device: where to move tensors first (None: leave them).
        keys: names of the entries of tuple batches.
        generator: CPU generator or seed for the whole iteration (None: fresh entropy).

    Example:
        >>> import torch, augundo
        >>> data = [(torch.rand(2, 3, 32, 64), torch.zeros(2, 1, 32, 64))]
        >>> for out, record, batch in augundo.wrap(data, augundo.preset("standard"), keys=("image", "sparse_depth")):
        ...     print(out["image"].shape, record.batch_size)
        torch.Size([2, 3, 32, 64]) 2
    """

    def __init__(
        self,
        loader: Iterable,
        pipe: Pipeline,
        device: str | torch.device | None = None,
        keys: Sequence[str] | None = None,
        generator: torch.Generator | int | None = None,
    ) -> None:
        if not isinstance(pipe, Pipeline):
            raise TypeError(f"pipe must be an augundo.Pipeline, got {type(pipe).__name__}")
        if not isinstance(loader, Iterable) or isinstance(loader, (str, bytes, Mapping)):
            raise TypeError(f"loader must be an iterable of batches (a DataLoader, a list), got {type(loader).__name__}")
        if keys is not None:
            if isinstance(keys, (str, bytes)) or not isinstance(keys, Sequence):
                raise TypeError(f"keys must be a sequence of names like ('image', 'sparse_depth'), got {keys!r}")
            if not all(isinstance(k, str) for k in keys) or len(set(keys)) != len(keys):
                raise ValueError(f"keys must be distinct strings, got {tuple(keys)!r}")
        self.loader, self.pipe, self.keys = loader, pipe, tuple(keys) if keys is not None else None
        try:
            self.device = torch.device(device) if device is not None else None
            if self.device is not None:
                torch.empty(0, device=self.device)  # a device this build or machine lacks fails here, not at batch 1
                if self.device.type == "meta":
                    raise RuntimeError("the meta device holds no values to augment")
        except (RuntimeError, TypeError, AssertionError) as e:
            raise ValueError(f"device must be a torch device like 'cpu' or 'cuda:0' that this machine has, "
                             f"got {device!r} ({e})") from None
        self.generator = make_generator(generator)  # one stream for the whole iteration

    def __len__(self) -> int:
        return len(self.loader)  # type: ignore[arg-type]

    def __bool__(self) -> bool:  # truth without len(): a generator of batches has none
        return True

    def __iter__(self) -> Iterator[tuple[dict, Record, dict]]:
        for raw in self.loader:
            batch = _move(_to_dict(raw, self.keys), self.device)
            out, record = self.pipe(batch, generator=self.generator)
            yield out, record, batch
