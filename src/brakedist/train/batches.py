"""The data side of fit(): in-memory windows and the samplers that batch them.

Deterministic (an epoch's order is a function of ``(seed, epoch)``), and DDP-aware without
``DistributedSampler``: each process takes its share of every global batch, so N processes
train as one.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler


def _rank_world() -> tuple[int, int]:
    """This process's rank and the number of processes (0, 1 outside DDP)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


class EpochSeededSampler(Sampler[list[int]]):
    """Batches of a random permutation drawn from a generator seeded with ``seed + epoch``.

    The order of epoch ``e`` depends only on ``(seed, e)``, never on the global RNG, so a
    resumed run sees the same batches as an uninterrupted one. Lightning calls
    ``set_epoch`` before each training epoch. It yields whole batches of indices (one
    fancy-index gather per batch, no per-window fetch and collate).

    Under DDP (read when iterated, so it works for spawned processes) process ``r`` of
    ``w`` takes the windows of each global batch at positions ``r, r + w, ...``: the
    processes' batches together are exactly the one-process batch, so with the gradients
    averaged the optimisation is that of one process (up to float summation order, and
    BatchNorm statistics, which are per process on CPU). Every process runs the same
    number of steps (DDP needs it); a permutation tail that cannot be split evenly
    (fewer than ``w`` windows) is dropped, and so is a last batch of one window per
    process (BatchNorm cannot train on it).

    Args:
        n: dataset size.
        seed: base seed.
        batch_size: global batch size (a multiple of the number of processes).
    """

    def __init__(self, n: int, seed: int, batch_size: int = 1):
        self.n, self.seed, self.epoch = int(n), int(seed), 0
        self.batch_size = int(batch_size)

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose permutation ``__iter__`` yields.

        Args:
            epoch: 0-based epoch.
        """
        self.epoch = int(epoch)

    def _bounds(self) -> list[tuple[int, int]]:
        _, w = _rank_world()
        stop = self.n - self.n % w
        out = [(a, min(a + self.batch_size, stop)) for a in range(0, stop, self.batch_size)]
        if len(out) > 1 and out[-1][1] - out[-1][0] == w < self.batch_size:
            out.pop()
        return out

    def __iter__(self) -> Iterator[list[int]]:
        r, w = _rank_world()
        g = torch.Generator().manual_seed(self.seed + self.epoch)
        perm = torch.randperm(self.n, generator=g)
        for a, b in self._bounds():
            yield perm[a + r : b : w].tolist()

    def __len__(self) -> int:
        return len(self._bounds())


class EvalBatches(Sampler[list[int]]):
    """Consecutive batches for evaluation; process ``r`` of ``w`` takes the ``r``-th slice.

    No window is repeated or dropped (unlike ``DistributedSampler``, which pads), so the
    metrics summed across processes are exactly those of one process. Every process gets
    at least one batch when there are at least ``w`` windows (Lightning requires it).
    """

    def __init__(self, n: int, batch_size: int):
        self.n, self.batch_size = int(n), int(batch_size)

    def _mine(self) -> tuple[range, int]:
        r, w = _rank_world()
        lo, hi = r * self.n // w, (r + 1) * self.n // w
        return range(lo, hi, self.batch_size), hi

    def __iter__(self) -> Iterator[list[int]]:
        starts, hi = self._mine()
        for a in starts:
            yield list(range(a, min(a + self.batch_size, hi)))

    def __len__(self) -> int:
        return len(self._mine()[0])


class WindowArrays(Dataset):
    """Windows and labels held once in memory; indexed by a whole batch of indices.

    Held as numpy arrays (no copy when they already are contiguous float32, as ``gather``
    returns them): ``ddp_spawn`` pickles them by value, where torch tensors would go
    through shared memory that small ``/dev/shm`` mounts (containers) refuse.
    """

    def __init__(self, xy: tuple[np.ndarray, np.ndarray]):
        self.x = np.ascontiguousarray(xy[0], dtype=np.float32)
        self.y = np.ascontiguousarray(xy[1], dtype=np.float32)

    def __len__(self) -> int:
        return len(self.y)

    def __getitem__(self, idx: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.from_numpy(self.x[idx]), torch.from_numpy(self.y[idx])
