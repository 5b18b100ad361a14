"""Small torch helpers of the stages and tasks (torch is imported when they are called)."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator

from dmap.errors import ConfigError

__all__ = ["set_threads", "torch_device"]


def set_threads(threads: int) -> None:
    """``torch.set_num_threads(threads)`` unless 0 (leave torch's setting)."""
    if int(threads) > 0:
        import torch

        torch.set_num_threads(int(threads))


def torch_device(name: str, key: str = "garment_prior.device") -> str:
    """``"auto"`` (CUDA if torch sees one), ``"cpu"`` or ``"cuda"`` as the device to load onto.

    Raises:
        ConfigError: ``cuda`` without a CUDA device, or another name (the message names ``key``).
    """
    import torch

    name = str(name)
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name not in ("cpu", "cuda"):
        raise ConfigError(f"{key}={name!r} is not one of auto, cpu, cuda")
    if name == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{key}=cuda but torch sees no CUDA device; use device=cpu or auto")
    return name


@contextmanager
def deterministic_algorithms() -> Iterator[None]:
    """Run the block with ``torch.use_deterministic_algorithms(True)``, then restore the setting.

    With more than one thread some CPU scatter/index-add kernels sum in a varying order; over a
    hundred optimiser steps that grows to millimetres, so two runs of a refiner would differ.
    """
    import torch

    before = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=warn_only)
