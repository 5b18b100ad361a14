"""The ``disp`` garment prior: the DISP method of ``dmap.disp`` (paper Sec. 3, 4.3.1-2) as a stage.

The method, its settings and its weight bundle live in the core (``dmap.disp``); this module is the
adapter: the config (the method's :class:`~dmap.disp.settings.DISPSettings` plus where the weights
are and where to run), the factory and the registration. It stays cheap to import: torch and the
model code are imported when the stage is built.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dmap._settings import Choice, as_choice, nested
from dmap.disp.settings import DISPSettings
from dmap.errors import ConfigError
from dmap.hookspecs import hookimpl
from dmap_plugins.assets import DEFAULT_WEIGHTS

__all__ = ["DISPConfig", "Device"]


class Device(Choice):
    """Where the networks run: CUDA when torch sees one (``auto``), the CPU or CUDA."""

    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


@dataclass
class DISPConfig(DISPSettings):
    """Settings of the DISP prior: those of the method (``dmap.disp.settings.DISPSettings``, by step:
    ``latent_fit``, ``grid_resolution``, ``sampler``, ``guidance``, ``start``, ``output_mask``,
    ``keep_observed``, ``seed``, ``free_space_occlusion``, ``carving``) and these.

    Attributes:
        weights: the weight bundle: a folder or an asset URI (``builtin://weights/disp-v4`` is
            resolved to ``plugins/assets/weights/disp-v4`` by the assets plugin). Its UV resolution is
            the pipeline's.
        device: ``auto`` (CUDA if available), ``cpu`` or ``cuda``.
        threads: torch CPU threads (0 = leave torch's setting), and onnxruntime's intra-op threads
            with ``denoiser=onnx``.
        onnx_model: with ``denoiser=onnx``, the UV prior's ``.onnx`` file (a path or an asset URI)
            meeting its contract (``docs/onnx.md``); empty: the bundle's prior, exported to ONNX on
            first use into the ONNX cache of the image models (``$DMAP_CACHE_DIR/onnx``), checked for
            parity with torch.
    """

    name: str = "disp"
    weights: str = DEFAULT_WEIGHTS
    device: Device = Device.auto
    threads: int = 0
    onnx_model: str = ""

    def __post_init__(self) -> None:
        try:
            super().__post_init__()
            self.device = as_choice(Device, self.device, "device")
        except ConfigError as exc:
            raise ConfigError(f"garment_prior.{exc}") from None
        if int(self.threads) < 0:
            raise ConfigError(f"garment_prior.threads={self.threads} must be >= 0")


def _make_disp(config: Any) -> Any:
    from dmap._torch import set_threads
    from dmap.disp.prior import DISPPrior

    config = nested(DISPConfig, config)  # a DISPConfig, or a mapping (DictConfig) of its fields
    set_threads(config.threads)
    return DISPPrior.load(config.weights, config, config.device.value, config.onnx_model, config.threads)


@hookimpl
def dmap_register_components(registry):
    registry.add("garment_prior", "disp", _make_disp, DISPConfig,
                 "DISP: ISP latent fit (Eq. z) + guided UV diffusion prior (Sec. 4.3.1-2)")
