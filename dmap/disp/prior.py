"""The DISP garment prior as a stage (protocol ``dmap.interfaces.GarmentPrior``) over a loaded bundle."""

from __future__ import annotations

from typing import Any

from dmap._torch import torch_device
from dmap.disp.bundle import DISPWeights, load_disp_weights
from dmap.disp.settings import DISPSettings

__all__ = ["DISPPrior"]


class DISPPrior:
    """The DISP garment prior: ISP latent fit, rest mesh, guided UV completion, posed mesh.

    Args:
        weights: the loaded bundle (:func:`dmap.disp.bundle.load_disp_weights`).
        settings: the method's settings (``DISPSettings``, or the ``disp`` plugin's config, which
            extends it); :meth:`fit` reads them at every call.
        device: the device the networks are on.

    Attributes:
        weights, settings, device: as given.
        timings: seconds of each step of the last :meth:`fit` (keys ``dmap.disp.fit.STEP_NAMES``).
        last_guidance: the ``DISPGuidance`` of the last fit (its ``history`` is ``L`` per step).
        last_carved: ``(2, R, R)`` bool cells that silhouette carving marked as outside the panels
            in the last fit (``None`` when carving is off).
        last_cut: ``(2, R, R)`` bool cells of ``M`` whose centre the silhouette cut removed in the
            last fit (``None`` when the cut is off).
    """

    stage = "garment_prior"

    def __init__(self, weights: DISPWeights, settings: DISPSettings, device: str = "cpu") -> None:
        self.weights = weights
        self.settings = settings
        self.device = device
        self.timings: dict[str, float] = {}
        self.last_guidance = None
        self.last_carved = None
        self.last_cut = None

    @classmethod
    def load(cls, location: str, settings: DISPSettings, device: str = "auto") -> "DISPPrior":
        """Open, verify and load the bundle at ``location`` (a folder or an asset URI) onto ``device``.

        Raises:
            ModelFileError: no bundle there, or a damaged one (one line).
            ConfigError: an unavailable device.
        """
        dev = torch_device(device)
        return cls(load_disp_weights(location, dev), settings, dev)

    @property
    def uv_resolution(self) -> int:
        """``R`` of the UV maps the bundle's prior works on: the pipeline adopts it."""
        return int(self.weights.resolution)

    def fit_rest(self, partial: Any, category: str, timings: dict | None = None, body: Any = None) -> Any:
        """Steps 1-2 alone: z* by Eq. (z) from M~, the complete panel mask M and G_rest
        (:func:`dmap.disp.fit.rest_garment`).

        Args:
            partial: ``PartialUVMap`` (only its mask M~ is read).
            category: garment category.
            timings: if given, receives the seconds of ``latent_fit`` and ``rest_mesh``.
            body: the body estimate; an ISP trained with ``rest_anchor="joint"`` places G_rest on
                this body's rest pose (``dmap.isp.anchor``) and needs its anny ``shape``.

        Returns:
            ``RestGarment(z* (D,), M (2, R, R) bool, G_rest)``.
        """
        from dmap.disp.fit import check_inputs, rest_garment

        check_inputs(self.weights, partial, category)
        return rest_garment(self.weights.isp, partial, category, body, self.settings, timings)

    def fit(self, partial: Any, category: str, body: Any) -> Any:
        """Recover z*, M, G_rest from M~ and complete U~ into U^ and G (:func:`dmap.disp.fit.fit`).

        Returns:
            ``PriorResult``: ``rest = RestGarment(z* (D,), M (2, R, R), G_rest)`` and
            ``posed = PosedGarment(G, U^ (2, 3, R, R), mask (2, R, R))``.
        """
        from dmap.disp.fit import fit

        out = fit(self.weights, self.settings, partial, category, body)
        self.timings, self.last_guidance = out.timings, out.guidance
        self.last_carved, self.last_cut = out.carved, out.cut
        return out.result
