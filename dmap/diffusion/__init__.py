"""Diffusion models of dmap: noise schedules, denoising UNets, samplers and manifold (DPS) guidance.

* :mod:`dmap.diffusion.settings` -- sampler and guidance settings (no torch);
* :mod:`dmap.diffusion.layout` -- the network layout ``(C, R, 2R)`` of a UV map;
* :mod:`dmap.diffusion.normaliser` -- UV maps in metres to the prior's normalised space and back;
* :mod:`dmap.diffusion.guidance` -- the manifold guidance of DISP (Eqs. guided_loss, guidance);
* :mod:`dmap.diffusion.denoiser` -- the network a sampler drives (:class:`Denoiser`), by torch or onnxruntime;
* :mod:`dmap.diffusion.schedule`, :mod:`~dmap.diffusion.unet`, :mod:`~dmap.diffusion.sampling`.

The guided completion of a partial UV map (DISP's step 3) is :func:`dmap.disp.completion.complete_uv_map`.

Names are imported lazily so that ``import dmap.diffusion`` stays cheap (diffusers is only imported
when a network or a scheduler is built).
"""

from __future__ import annotations

from dmap._lazy import lazy_exports

_EXPORTS = {
    "UNetConfig": "unet", "build_unet": "unet", "DenoiserModel": "unet",
    "save_denoiser": "unet", "load_denoiser": "unet",
    "ScheduleConfig": "schedule", "NoiseSchedule": "schedule",
    "SamplerConfig": "settings", "SamplerKind": "settings", "TimestepSpacing": "settings",
    "GuidanceConfig": "settings", "GuidanceMode": "settings", "RhoSchedule": "settings", "Reduction": "settings",
    "Denoiser": "denoiser", "TorchDenoiser": "denoiser", "OnnxDenoiser": "denoiser", "as_denoiser": "denoiser",
    "Guidance": "sampling", "sample": "sampling", "predict_regression": "sampling",
    "UVNormaliser": "normaliser", "DISPGuidance": "guidance", "default_rho": "guidance",
    "uv_to_network_layout": "layout", "network_to_uv_layout": "layout", "SENTINEL": "layout",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
