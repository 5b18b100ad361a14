"""Diffusion models of dmap: noise schedules, denoising UNets, samplers and manifold (DPS) guidance.

Names are imported lazily so that ``import dmap.diffusion`` stays cheap (diffusers is only imported
when a network or a scheduler is built).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "UNetConfig": "unet", "build_unet": "unet", "DenoiserModel": "unet",
    "save_denoiser": "unet", "load_denoiser": "unet",
    "ScheduleConfig": "schedule", "NoiseSchedule": "schedule",
    "SamplerConfig": "sampling", "Guidance": "sampling", "sample": "sampling",
    "predict_regression": "sampling",
    "UVNormaliser": "guidance", "DISPGuidance": "guidance", "complete_uv_map": "guidance",
    "default_rho": "guidance", "uv_to_network_layout": "guidance",
    "network_to_uv_layout": "guidance", "SENTINEL": "guidance",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dmap.diffusion' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"dmap.diffusion.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
