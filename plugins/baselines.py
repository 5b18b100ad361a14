"""Baselines for the ablations: completion of the partial UV map without the diffusion prior.

``nearest_fill`` completes U~ by copying, into every cell of the panel mask that no pixel
observed, the position of the nearest observed cell (in UV space, same panel first; a panel with
no observation borrows from the other panel at the same (u, v), since front and back share their
side seams there). It isolates what the DISP prior adds over naive filling. Its pattern (panel mask
M and rest mesh) comes either from the sample's ground truth (``rest_from: oracle``, the default: the
comparison then measures completion alone, and it is a synthetic-data baseline like the oracles) or
from the ISP of a DISP bundle fitted to M~ exactly as ``disp`` fits it (``rest_from: isp``: the same
z*, M and G_rest as DISP, so DISP and this baseline differ only in how U~ is completed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmap._settings import as_choice
from dmap.disp.settings import RestSource
from dmap.errors import InputError
from dmap.hookspecs import hookimpl
from dmap_plugins.assets import DEFAULT_WEIGHTS


@dataclass
class NearestFillConfig:
    """Nearest-neighbour completion of U~ inside a panel mask.

    Attributes:
        rest_from: where the pattern (M and the rest mesh) comes from: ``oracle`` (the sample's
            ground truth) or ``isp`` (the latent fit of the ``disp`` prior with its default settings
            and the bundle ``weights``).
        weights: the DISP bundle of ``rest_from=isp`` (folder or asset URI).
        threads: torch CPU threads of the latent fit (0 = leave torch's setting).
    """

    name: str = "nearest_fill"
    rest_from: RestSource = RestSource.oracle
    weights: str = DEFAULT_WEIGHTS
    threads: int = 0

    def __post_init__(self) -> None:
        self.rest_from = as_choice(RestSource, self.rest_from, "garment_prior.rest_from")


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

    def __init__(self, config: NearestFillConfig) -> None:
        self.isp = None
        if config.rest_from == RestSource.isp:
            from dmap._torch import set_threads
            from dmap.disp.bundle import load_isp_weights

            set_threads(config.threads)
            self.isp = load_isp_weights(config.weights, "cpu")

    def fit(self, observations, ctx):
        from dmap.geometry.garment import posed_mesh_from_uv_map
        from dmap.types import GarmentEstimate, PosedGarment

        partial = observations.partial_uv
        if self.isp is not None:
            from dmap.disp.fit import rest_garment as fit_rest_garment

            rest_garment = fit_rest_garment(self.isp, partial, observations.category, observations.body)
        else:
            from dmap.testing import true_rest_garment

            if ctx.ground_truth is None:
                raise InputError("garment_prior=nearest_fill uses the ground-truth pattern; it needs a synthetic "
                                 "sample (or set garment_prior.rest_from=isp)")
            rest_garment = true_rest_garment(ctx.ground_truth, partial.resolution)
        panel_mask, rest = rest_garment.panel_mask, rest_garment.mesh
        filled = nearest_fill(np.asarray(partial.positions), np.asarray(partial.mask), panel_mask)
        posed = posed_mesh_from_uv_map(rest, filled, panel_mask)
        return GarmentEstimate(rest_garment, PosedGarment(posed, filled, panel_mask))


def _make_nearest_fill(config) -> NearestFillPrior:
    from dmap._settings import nested

    return NearestFillPrior(nested(NearestFillConfig, config))


@hookimpl
def dmap_register_components(registry):
    registry.add("garment_prior", "nearest_fill", _make_nearest_fill, NearestFillConfig,
                 "baseline: nearest-neighbour completion of U~ in the true (or ISP-fitted) panel mask")
