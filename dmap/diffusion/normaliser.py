"""Normalisation of UV maps into the prior's network space (per-category centre and scale)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from dmap.diffusion.layout import SENTINEL, as_tensor, network_to_uv_layout, uv_to_network_layout

__all__ = ["UVNormaliser"]


@dataclass
class UVNormaliser:
    """Maps UV maps in metres to the prior's normalised network space and back.

    Positions are mapped per category by ``(p - centre) / scale`` (one isotropic scale so that the
    geometry is not distorted), the mask ``{0, 1}`` to ``{-1, 1}``, and empty cells get the sentinel
    -1 in every position channel, like the paper's training data.

    Attributes:
        centre: Per-category centre in metres, ``K`` rows of ``(x, y, z)``.
        scale: Per-category scale in metres, ``K`` values (positions of the fitted data fall in
            ``[-1/margin, 1/margin]``).
    """

    centre: tuple[tuple[float, float, float], ...] = ((0.0, 1.0, 0.0),) * 4
    scale: tuple[float, ...] = (1.0,) * 4

    def __post_init__(self) -> None:
        self.centre = tuple(tuple(float(v) for v in c) for c in self.centre)
        self.scale = tuple(float(s) for s in self.scale)
        if len(self.centre) != len(self.scale) or any(len(c) != 3 for c in self.centre):
            raise ValueError("UVNormaliser: centre must be K x 3 and scale K values")
        if any(not s > 0 for s in self.scale):
            raise ValueError(f"UVNormaliser: scales must be > 0, got {self.scale}")

    @classmethod
    def fit(cls, uv_maps: Sequence[Any], masks: Sequence[Any], categories: Sequence[int],
            num_categories: int = 4, margin: float = 1.05) -> "UVNormaliser":
        """Fit centres (bounding-box middles) and scales (largest half-extent x margin).

        Args:
            uv_maps: Training UV maps, each ``(2, 3, R, R)`` metres.
            masks: Their masks, each ``(2, R, R)``.
            categories: Their category indices.
            num_categories: ``K``.
            margin: Safety factor (> 1 keeps unseen samples inside ``[-1, 1]``).

        Returns:
            The fitted normaliser; categories without data get the pooled statistics.
        """
        lo = np.full((num_categories, 3), np.inf)
        hi = np.full((num_categories, 3), -np.inf)
        for uv, m, c in zip(uv_maps, masks, categories):
            uv = np.asarray(uv, dtype=np.float64)
            m = np.asarray(m).astype(bool)
            pts = np.moveaxis(uv, 1, -1)[m]  # (N, 3)
            pts = pts[np.isfinite(pts).all(-1)]
            if len(pts):
                lo[c] = np.minimum(lo[c], pts.min(0))
                hi[c] = np.maximum(hi[c], pts.max(0))
        seen = np.isfinite(lo).all(1)
        if not seen.any():
            raise ValueError("UVNormaliser.fit: no valid cell in the data")
        lo[~seen], hi[~seen] = lo[seen].min(0), hi[seen].max(0)
        centre = (lo + hi) / 2
        scale = np.maximum((hi - lo).max(1) / 2 * margin, 1e-3)
        return cls(tuple(map(tuple, centre.tolist())), tuple(scale.tolist()))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {"centre": [list(c) for c in self.centre], "scale": list(self.scale)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "UVNormaliser":
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(tuple(c) for c in data["centre"]), tuple(data["scale"]))

    def stats(self, category: torch.Tensor | int, like: torch.Tensor, ndim_after: int = 2
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Centre and scale of a category, shaped to broadcast against positions.

        Args:
            category: category index (int, or a tensor of indices ``(...)``).
            like: a tensor whose dtype and device the result takes.
            ndim_after: trailing axes after the xyz axis (2 for ``(3, R, R)`` or ``(3, R, 2R)``).

        Returns:
            ``centre (..., 3, 1...)`` and ``scale (..., 1, 1...)`` in metres, with ``ndim_after``
            trailing singleton axes; ``positions = normalised * scale + centre``.
        """
        cat = torch.as_tensor(category, dtype=torch.long)
        centre = torch.tensor(self.centre, dtype=like.dtype, device=like.device)[cat]  # (..., 3)
        scale = torch.tensor(self.scale, dtype=like.dtype, device=like.device)[cat]  # (...)
        # centre (..., 3) -> (..., 3, 1...), scale (...) -> (..., 1, 1...)
        centre = centre.reshape(centre.shape + (1,) * ndim_after)
        scale = scale.reshape(scale.shape + (1,) * (ndim_after + 1))
        return centre, scale

    def encode(self, uv_map: Any, mask: Any, category: torch.Tensor | int) -> torch.Tensor:
        """UV map (metres) to the network's ``x_0``.

        Args:
            uv_map: ``(..., 2, 3, R, R)`` metres (empty cells may hold anything, e.g. -1 or NaN).
            mask: ``(..., 2, R, R)`` bool or {0, 1}.
            category: Category index (int, or a tensor broadcasting to the batch dims ``...``).

        Returns:
            ``(..., 4, R, 2R)`` float32: normalised positions (sentinel -1 outside the mask) and the
            mask in {-1, 1}.
        """
        uv = as_tensor(uv_map)
        m = as_tensor(mask, None).bool()
        centre, scale = self.stats(category, uv, 2)
        if centre.ndim > 3:  # batch dims: insert the panel axis
            centre, scale = centre.unsqueeze(-4), scale.unsqueeze(-4)
        pos = (uv - centre) / scale
        pos = torch.where(m.unsqueeze(-3), pos, torch.full_like(pos, SENTINEL))
        mch = m.to(uv.dtype).unsqueeze(-3) * 2 - 1
        return uv_to_network_layout(torch.cat([pos, mch], dim=-3))

    def decode(self, x: torch.Tensor, category: torch.Tensor | int,
               mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Network ``x_0`` back to a UV map in metres.

        Args:
            x: ``(..., 4, R, 2R)`` normalised sample.
            category: Category index (int or tensor broadcasting to ``...``).
            mask: ``(..., 2, R, R)`` bool mask to use; default: mask channel ``> 0``.

        Returns:
            ``(uv_map (..., 2, 3, R, R) metres with the sentinel outside the mask, mask (..., 2, R, R)
            bool)``.
        """
        panels = network_to_uv_layout(x)  # (..., 2, 4, R, R)
        pos, mch = panels[..., :3, :, :], panels[..., 3, :, :]
        m = mch > 0 if mask is None else as_tensor(mask, None).bool().to(x.device)
        centre, scale = self.stats(category, x, 2)
        if centre.ndim > 3:
            centre, scale = centre.unsqueeze(-4), scale.unsqueeze(-4)
        uv = pos * scale + centre
        uv = torch.where(m.unsqueeze(-3), uv, torch.full_like(uv, SENTINEL))
        return uv, m

    def normalise_positions(self, uv_map: torch.Tensor, category: int) -> torch.Tensor:
        """``(uv_map - centre) / scale`` for ``(2, 3, R, R)`` maps (no sentinel handling)."""
        centre, scale = self.stats(category, uv_map, 2)
        return (uv_map - centre) / scale
