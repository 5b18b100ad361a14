"""Small torch helpers of the stages and tasks (torch is imported when they are called)."""

from __future__ import annotations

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
