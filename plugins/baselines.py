"""Baselines for the ablations: completion of the partial UV map without the diffusion prior.

``nearest_fill`` completes U~ by copying, into every cell of the panel mask that no pixel
observed, the position of the nearest observed cell (in UV space, same panel first; a panel with
no observation borrows from the other panel at the same (u, v), since front and back share their
side seams there). It isolates what the DISP prior adds over naive filling. Its pattern (panel mask
M and rest mesh) comes from the sample's ground truth (``rest_from: oracle``), so the comparison
measures completion alone; it is therefore a synthetic-data baseline, like the oracles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmap.errors import InputError
from dmap.hookspecs import hookimpl


@dataclass
class NearestFillConfig:
    """Nearest-neighbour completion of U~ inside the ground-truth panel mask.

    Attributes:
        rest_from: where the pattern and rest mesh come from; only ``oracle`` for now.
    """

    name: str = "nearest_fill"
    rest_from: str = "oracle"


def nearest_fill(partial_uv: np.ndarray, partial_mask: np.ndarray, panel_mask: np.ndarray) -> np.ndarray:
    """Fill every cell of ``panel_mask`` from the nearest observed cell.

    Args:
        partial_uv: ``(2, 3, R, R)`` observed positions U~ (sentinel elsewhere).
        partial_mask: ``(2, R, R)`` bool, observed cells M~.
        panel_mask: ``(2, R, R)`` bool, cells to fill (M).

    Returns:
        ``(2, 3, R, R)`` float32 with the sentinel -1 outside ``panel_mask``
        (``dmap.geometry.uvmap.fill_nearest``).
    """
    from dmap.geometry.uvmap import fill_nearest

    if not np.asarray(partial_mask, bool).any():
        raise InputError("partial UV map is empty: nothing to fill from")
    return fill_nearest(partial_uv, partial_mask, panel_mask)


class NearestFillPrior:
    stage = "garment_prior"
    _input = None

    def __init__(self, config: NearestFillConfig) -> None:
        if config.rest_from != "oracle":
            raise InputError(f"garment_prior.rest_from={config.rest_from!r}; only 'oracle' is available")

    def begin(self, inp) -> None:
        self._input = inp

    def fit(self, partial, category, body):
        from dmap.geometry.garment import posed_mesh_from_uv_map
        from dmap.types import GarmentMeshData, PosedGarment, PriorResult, RestGarment

        truth = getattr(self._input, "ground_truth", None)
        if truth is None:
            raise InputError("garment_prior=nearest_fill uses the ground-truth pattern; it needs a synthetic sample")
        R = partial.resolution
        _, panel_mask = truth.uv_map(R)
        filled = nearest_fill(np.asarray(partial.positions), np.asarray(partial.mask), panel_mask)
        g = truth.garment
        rest = GarmentMeshData(g.category, truth.rest_vertices.copy(), g.panel_uv, g.panel_side.astype(np.int64),
                               g.faces, g.vertex_of_panel)
        posed = posed_mesh_from_uv_map(rest, filled, panel_mask)
        return PriorResult(RestGarment(np.zeros(1, np.float32), panel_mask, rest),
                           PosedGarment(posed, filled, panel_mask))


@hookimpl
def dmap_register_components(registry):
    registry.add("garment_prior", "nearest_fill", NearestFillPrior, NearestFillConfig,
                 "baseline: nearest-neighbour completion of U~ in the true panel mask")
