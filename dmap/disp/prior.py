"""The DISP garment prior as a stage (protocol ``dmap.interfaces.GarmentPrior``) over a loaded bundle."""

from __future__ import annotations

from typing import Any

from dataclasses import replace

from dmap._torch import torch_device
from dmap.disp.bundle import DISPWeights, load_disp_weights
from dmap.disp.settings import DISPSettings, PriorBackend

__all__ = ["DISPPrior", "onnx_prior"]


class DISPPrior:
    """The DISP garment prior: ISP latent fit, rest mesh, guided UV completion, posed mesh.

    Args:
        weights: the loaded bundle (:func:`dmap.disp.bundle.load_disp_weights`).
        settings: the method's settings (``DISPSettings``, or the ``disp`` plugin's config, which
            extends it); :meth:`fit` reads them at every call.
        device: the device the networks are on.

    Attributes:
        weights, settings, device: as given.

    It keeps nothing of an input: what a fit reports besides its result is in the result's
    ``diagnostics`` (``timings`` of each step, keys ``dmap.disp.fit.STEP_NAMES``; ``guidance``, the
    ``DISPGuidance``, its ``history`` ``L`` per step; ``carved`` and ``cut``, ``(2, R, R)`` bool cells
    that carving marked outside the panels and that the cut removed, ``None`` when off).
    """

    stage = "garment_prior"

    def __init__(self, weights: DISPWeights, settings: DISPSettings, device: str = "cpu") -> None:
        self.weights = weights
        self.settings = settings
        self.device = device

    @classmethod
    def load(cls, location: str, settings: DISPSettings, device: str = "auto", onnx_model: str = "",
             threads: int = 0) -> "DISPPrior":
        """Open, verify and load the bundle at ``location`` (a folder or an asset URI) onto ``device``.

        With ``settings.denoiser=onnx`` the UV prior of the returned weights is an
        :class:`~dmap.diffusion.denoiser.OnnxDenoiser` (onnxruntime, CPU) over ``onnx_model``, or,
        when that is empty, over the bundle's prior exported on first use into the ONNX cache
        (:func:`dmap.export.disp.cached_uv_prior`, checked for parity with torch); either file is
        checked against the UV prior's contract at the bundle's resolution (``docs/onnx.md``).

        Args:
            location: the bundle.
            settings: the method's settings.
            device: where the torch networks run.
            onnx_model: the UV prior's ``.onnx`` file (a path or an asset URI), for ``denoiser=onnx``.
            threads: onnxruntime intra-op threads (0 = its default).

        Raises:
            ModelFileError: no bundle there, or a damaged one; an ONNX file that is missing or does
                not meet the contract (one line).
            NumericalError: the export of the bundle's prior differs from torch.
            ConfigError: an unavailable device.
        """
        dev = torch_device(device)
        weights = load_disp_weights(location, dev)
        if settings.denoiser == PriorBackend.onnx:
            weights = replace(weights, prior=onnx_prior(weights, onnx_model, threads))
        return cls(weights, settings, dev)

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

    def fit(self, observations: Any, ctx: Any) -> Any:
        """Recover z*, M, G_rest from M~ and complete U~ into U^ and G (:func:`dmap.disp.fit.fit`).

        Args:
            observations: ``dmap.types.Observations``: U~ and M~, the category, the body, the camera
                and the garment masks of the back-projected views.
            ctx: the run context (not read: DISP needs no ground truth).

        Returns:
            ``GarmentEstimate``: ``rest = RestGarment(z* (D,), M (2, R, R), G_rest)``,
            ``posed = PosedGarment(G, U^ (2, 3, R, R), mask (2, R, R))`` and the fit's ``diagnostics``.
        """
        from dmap.disp.fit import fit

        return fit(self.weights, self.settings, observations.partial_uv, observations.category, observations.body,
                   observations.camera, observations.silhouettes).result


def onnx_prior(weights: DISPWeights, onnx_model: str = "", threads: int = 0) -> Any:
    """The UV prior of ``weights`` run by onnxruntime (see :meth:`DISPPrior.load`)."""
    from dmap.export.disp import cached_uv_prior, load_uv_prior
    from dmap.registry import resolve_asset

    path = (resolve_asset(onnx_model) if "://" in onnx_model else onnx_model) or cached_uv_prior(weights)
    return load_uv_prior(path, weights.resolution, weights.prior.config.num_class_embeds is not None, threads)
