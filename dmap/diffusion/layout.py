"""The network layout of a UV map: front and back panels side by side (``docs/conventions.md``).

A UV map ``(2, C, R, R)`` (panel 0 front, 1 back) is fed to the UNets as one image ``(C, R, 2R)``:
front in columns ``[0, R)``, back in ``[R, 2R)``. Empty cells hold :data:`SENTINEL`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["SENTINEL", "uv_to_network_layout", "network_to_uv_layout", "as_tensor"]

SENTINEL = -1.0
"""Value of empty UV cells, in metres (the UV map) and in the normalised network space alike."""


def uv_to_network_layout(panels: torch.Tensor) -> torch.Tensor:
    """Place front and back panels side by side.

    Args:
        panels: ``(..., 2, C, R, R)`` (panel 0 = front, 1 = back).

    Returns:
        ``(..., C, R, 2R)``: front in columns ``[0, R)``, back in ``[R, 2R)``.
    """
    return torch.cat([panels[..., 0, :, :, :], panels[..., 1, :, :, :]], dim=-1)


def network_to_uv_layout(x: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`uv_to_network_layout`.

    Args:
        x: ``(..., C, R, 2R)``.

    Returns:
        ``(..., 2, C, R, R)``.
    """
    r = x.shape[-2]
    if x.shape[-1] != 2 * r:
        raise ValueError(f"network layout must be (..., C, R, 2R), got {tuple(x.shape)}")
    return torch.stack([x[..., :r], x[..., r:]], dim=-4)


def as_tensor(a: Any, dtype: torch.dtype | None = torch.float32) -> torch.Tensor:
    """``a`` (array or tensor) as a tensor of ``dtype`` (``None``: keep its dtype)."""
    t = torch.as_tensor(np.asarray(a) if not isinstance(a, torch.Tensor) else a)
    return t if dtype is None else t.to(dtype)
