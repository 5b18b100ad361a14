"""Data-parallel training (torch DDP) of the denoising networks: ``torchrun`` rank, sharding, teardown.

``dmap.train.diffusion.train_diffusion`` is one process by default. Started under ``torchrun``
(``WORLD_SIZE > 1``, ``RANK``, ``LOCAL_RANK`` in the environment) it trains one replica per process:

* the process group is initialised with ``gloo`` on the CPU and ``nccl`` on CUDA (:func:`init`;
  ``ddp_backend`` of ``dmap-train`` forces one), each CUDA rank on ``cuda:<LOCAL_RANK>``;
* ``batch_size`` stays the **global** batch: every rank draws the same batch of sample indices
  (seeded by the seed and the epoch, as one process does) and keeps its own contiguous slice of it
  (:func:`shard`, :class:`ShardedBatchSampler`); the timesteps and noise of the whole batch are
  drawn the same way on every rank and sliced alike. So ``N`` processes see the samples one
  process sees at each step, resuming replays the same order, and the gradient DDP averages is
  the one of the global batch (a loss mask weights each rank's slice by its own masked area);
* only rank 0 (:attr:`World.main`) writes the loss log, the checkpoints and the EMA weights and
  shows a progress bar; every rank resumes from the same checkpoint, and the others wait at a
  barrier while it writes one;
* the logged loss is the mean over the ranks (:func:`mean_over_ranks`).

Under ``dmap-train`` (``dmap.train.tasks.run_task``) the group lives for the whole task and rank 0
prepares the run folder (data caches, ``run.json``) before the others read it
(:func:`others_wait_for_main`, :func:`release_others`). One process (no ``torchrun``, or
``--nproc_per_node=1``) takes none of these paths: it trains exactly as before.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

from dmap._settings import Choice
from dmap.errors import ConfigError

__all__ = ["Backend", "World", "world", "launched", "resolve_backend", "rank_device", "init", "teardown",
           "session", "backend_name", "barrier", "shard", "ShardedBatchSampler", "mean_over_ranks", "wrap", "unwrap",
           "others_wait_for_main", "release_others"]


class Backend(Choice):
    """The collective backend of a DDP run: ``auto`` (``nccl`` on CUDA, else ``gloo``) or forced."""

    auto = "auto"
    gloo = "gloo"
    nccl = "nccl"


@dataclass(frozen=True)
class World:
    """Where this process stands among the processes of a run.

    Attributes:
        rank: global rank (0 for one process).
        size: number of processes.
        local_rank: rank on this machine (its CUDA device).
    """

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """Whether this process writes the run's files (rank 0)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """Whether there is more than one process."""
        return self.size > 1


def _env_int(name: str, default: int) -> int:
    value = os.environ.get(name, "")
    try:
        return int(value) if value.strip() else default
    except ValueError:
        raise ConfigError(f"environment variable {name}={value!r} is not an integer (set by torchrun)") from None


def launched() -> bool:
    """Whether this process was started as one of several by ``torchrun`` (``WORLD_SIZE > 1``)."""
    return _env_int("WORLD_SIZE", 1) > 1


def world() -> World:
    """This process's rank and the run's size: from the initialised process group, else one process."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return World(dist.get_rank(), dist.get_world_size(), _env_int("LOCAL_RANK", 0))
    return World()


def resolve_backend(backend: str | Backend, device: Any, key: str = "ddp_backend") -> str:
    """The backend for a run on ``device`` (a ``torch.device``).

    Raises:
        ConfigError: an unknown backend, or ``nccl`` for a CPU run or without CUDA.
    """
    import torch

    try:
        backend = Backend(str(backend))
    except ValueError:
        raise ConfigError(f"{key}={backend!r} is not one of {', '.join(b.value for b in Backend)}") from None
    if backend == Backend.auto:
        return "nccl" if device.type == "cuda" else "gloo"
    if backend == Backend.nccl and (device.type != "cuda" or not torch.cuda.is_available()):
        raise ConfigError(f"{key}=nccl needs the model on a CUDA device (device=cuda with a GPU); "
                          f"use {key}=gloo or auto for device={device}")
    return backend.value


def rank_device(device: Any) -> Any:
    """``device`` for this rank: a CUDA device without an index becomes ``cuda:<LOCAL_RANK>``.

    Raises:
        ConfigError: more processes on this machine than GPUs.
    """
    import torch

    if device.type != "cuda" or device.index is not None or not launched():
        return device
    local = _env_int("LOCAL_RANK", 0)
    count = torch.cuda.device_count()
    if local >= count:
        raise ConfigError(f"rank {local} of this machine has no GPU ({count} visible); "
                          f"start torchrun with --nproc_per_node={count} or fewer")
    return torch.device("cuda", local)


def init(backend: str | Backend = Backend.auto, device: Any = None) -> bool:
    """Initialises the process group when started by ``torchrun`` and none exists yet.

    Args:
        backend: ``auto``, ``gloo`` or ``nccl`` (:func:`resolve_backend`).
        device: the ``torch.device`` the model trains on (default CPU).

    Returns:
        Whether this call created the group (the caller then owns it: :func:`teardown`).
    """
    import torch
    import torch.distributed as dist

    if not launched() or dist.is_initialized():
        return False
    device = rank_device(torch.device("cpu") if device is None else device)
    name = resolve_backend(backend, device)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    dist.init_process_group(backend=name)
    return True


def teardown(owned: bool) -> None:
    """Destroys the process group if ``owned`` (the return value of :func:`init`)."""
    import torch.distributed as dist

    if owned and dist.is_initialized():
        dist.destroy_process_group()


@contextlib.contextmanager
def session(backend: str | Backend = Backend.auto, device: Any = None) -> Iterator[World]:
    """:func:`init` on entry, :func:`teardown` on exit (of a group this call created)."""
    owned = init(backend, device)
    try:
        yield world()
    finally:
        teardown(owned)


def backend_name() -> str:
    """The backend of the initialised process group (``"none"`` without one)."""
    import torch.distributed as dist

    return str(dist.get_backend()) if dist.is_initialized() else "none"


def barrier() -> None:
    """Waits for every rank (nothing for one process)."""
    import torch.distributed as dist

    if dist.is_initialized() and dist.get_world_size() > 1:
        dist.barrier()


def shard(total: int, rank: int, size: int) -> tuple[int, int]:
    """``[lo, hi)``: the contiguous slice of a batch of ``total`` items that ``rank`` of ``size`` takes.

    The slices are disjoint, cover the batch and differ in length by at most one.

    Raises:
        ConfigError: fewer items than ranks (a rank would get none).
    """
    if total < size:
        raise ConfigError(f"a batch of {total} samples cannot be split over {size} processes; "
                          f"raise batch_size (global) to at least {size} or use fewer processes")
    base, extra = divmod(total, size)
    lo = rank * base + min(rank, extra)
    return lo, lo + base + (1 if rank < extra else 0)


class ShardedBatchSampler:
    """A batch sampler yielding this rank's slice (:func:`shard`) of every batch of ``batches``.

    Args:
        batches: a batch sampler over the whole dataset (each rank builds the same one).
        rank: this rank.
        size: the number of ranks.
    """

    def __init__(self, batches: Any, rank: int, size: int) -> None:
        self.batches, self.rank, self.size = batches, int(rank), int(size)

    def __iter__(self) -> Iterator[list[int]]:
        for batch in self.batches:
            lo, hi = shard(len(batch), self.rank, self.size)
            yield list(batch[lo:hi])

    def __len__(self) -> int:
        return len(self.batches)


def mean_over_ranks(value: float) -> float:
    """The mean of ``value`` over the ranks (``value`` itself for one process)."""
    import torch
    import torch.distributed as dist

    if not (dist.is_initialized() and dist.get_world_size() > 1):
        return value
    on = torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else None
    t = torch.tensor([value], dtype=torch.float64, device=on)
    dist.all_reduce(t)
    return float(t.item()) / dist.get_world_size()


def wrap(model: Any, device: Any) -> Any:
    """``model`` in ``DistributedDataParallel`` under an initialised group of several ranks, else itself."""
    import torch.distributed as dist
    from torch.nn.parallel import DistributedDataParallel

    if not (dist.is_initialized() and dist.get_world_size() > 1):
        return model
    ids: Sequence[int] | None = [device.index] if device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=ids)


def unwrap(model: Any) -> Any:
    """The network inside a ``DistributedDataParallel`` (or ``model`` itself)."""
    from torch.nn.parallel import DistributedDataParallel

    return model.module if isinstance(model, DistributedDataParallel) else model


_main_preparing = False


def others_wait_for_main() -> None:
    """Before a task prepares its run folder: ranks other than 0 wait until rank 0 has prepared it
    and calls :func:`release_others` (``train_diffusion`` does, before training)."""
    global _main_preparing
    w = world()
    if not w.distributed:
        return
    if w.main:
        _main_preparing = True
    else:
        barrier()


def release_others() -> None:
    """On rank 0 after :func:`others_wait_for_main`: lets the other ranks go on (else nothing)."""
    global _main_preparing
    if _main_preparing:
        _main_preparing = False
        barrier()
