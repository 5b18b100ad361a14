"""The learned back-normal and mapping models (paper Sec. 4.1, 4.2), run by torch or onnxruntime.

Thin adapters: the configs, factories that load a checkpoint folder (``config.json`` +
``model.safetensors``, nothing unpickled) or an ONNX file checked against its contract
(``docs/onnx.md``), and the registration. The prediction itself is
:mod:`dmap.mapping.predict`; the channel layouts are :mod:`dmap.mapping.conditions`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dmap._settings import nested
from dmap.hookspecs import hookimpl
from dmap.export.bundle import SHIPPED
from dmap.mapping.settings import MappingSettings, SamplingSettings

DEFAULT_BUNDLE = SHIPPED["image_models"]


@dataclass
class BackNormalTorchConfig:
    """Back normals N_B from N_F, S and D^b with a trained network.

    Attributes:
        weights: checkpoint folder of the network (``<bundle>/back_normals``), an asset URI or a path.
        sampling: DDIM settings when the network is a diffusion model.
        mirror_average: average N_B with that of the scene mirrored left to right
            (``dmap.mapping.predict``; off in ``experiment=paper``).
        threads: ``torch.set_num_threads`` (0 keeps torch's default).
    """

    name: str = "torch"
    weights: str = DEFAULT_BUNDLE + "/back_normals"
    sampling: SamplingSettings = field(default_factory=SamplingSettings)
    mirror_average: bool = True
    threads: int = 0

    def __post_init__(self) -> None:
        self.sampling = nested(SamplingSettings, self.sampling)


@dataclass
class MappingTorchConfig:
    """Pattern coordinates C and garment depth D^g from N, S and D^b with a trained network.

    Attributes:
        weights: checkpoint folder of the network (``<bundle>/mapping``).
        inference: body order and DDIM settings.
        threads: ``torch.set_num_threads`` (0 keeps torch's default).
    """

    name: str = "torch"
    weights: str = DEFAULT_BUNDLE + "/mapping"
    inference: MappingSettings = field(default_factory=MappingSettings)
    threads: int = 0

    def __post_init__(self) -> None:
        self.inference = nested(MappingSettings, self.inference)


@dataclass
class BackNormalOnnxConfig(BackNormalTorchConfig):
    """Back normals from an ONNX model that meets the back-normal contract (docs/onnx.md).

    Attributes (besides the torch option's ``weights``, ``sampling``, ``mirror_average``, ``threads``):
        model_path: the ``.onnx`` file (an asset URI or a path); empty: the torch network ``weights``
            exported to ONNX on first use (into ``~/.cache/dmap/onnx``, checked for parity). A
            diffusion model (inputs ``x_t`` and ``t``) is sampled with ``sampling``; ``threads`` are
            onnxruntime's intra-op threads.
    """

    name: str = "onnx"
    model_path: str = ""


@dataclass
class MappingOnnxConfig(MappingTorchConfig):
    """Pattern coordinates and garment depth from an ONNX model that meets the mapping contract.

    Attributes (besides the torch option's ``weights``, ``inference``, ``threads``):
        model_path: the ``.onnx`` file (an asset URI or a path); empty: the torch network ``weights``
            exported to ONNX on first use (into ``~/.cache/dmap/onnx``, checked for parity).
    """

    name: str = "onnx"
    model_path: str = ""


def _onnx(cfg, stage: str, cond_channels: int, out_channels: int, threads: int):
    from dmap.mapping.checkpoint import onnx_from_checkpoint, resolve_weights
    from dmap.mapping.onnx_network import OnnxImageNetwork

    path = (resolve_weights(cfg.model_path) if cfg.model_path
            else onnx_from_checkpoint(cfg.weights, stage, cond_channels, out_channels))
    return OnnxImageNetwork(path, stage, cond_channels, out_channels, threads)


def _load(weights: str, stage: str, cond_channels: int, out_channels: int, threads: int):
    import torch

    from dmap.mapping.checkpoint import load_image_network

    if threads:
        torch.set_num_threads(int(threads))
    return load_image_network(weights, stage, cond_channels, out_channels)


class BackNormalModel:
    """N_B from a :class:`~dmap.diffusion.denoiser.Denoiser` (torch or ONNX)."""

    def __init__(self, cfg: BackNormalTorchConfig | BackNormalOnnxConfig) -> None:
        from dmap.mapping import conditions as C

        args = ("back_normal_model", C.BACK_NORMAL_COND_CHANNELS, C.BACK_NORMAL_TARGET_CHANNELS, cfg.threads)
        self.net = _onnx(cfg, *args) if cfg.name == "onnx" else _load(cfg.weights, *args)
        self.sampling = cfg.sampling
        self.mirror_average = cfg.mirror_average

    def predict(self, normals, body, category, ctx):
        from dmap.mapping.predict import predict_back_normals

        return predict_back_normals(self.net, normals, body, category, self.sampling, self.mirror_average)


class MappingModel:
    """C and D^g from a :class:`~dmap.diffusion.denoiser.Denoiser` (torch or ONNX)."""

    def __init__(self, cfg: MappingTorchConfig | MappingOnnxConfig) -> None:
        from dmap.mapping import conditions as C

        args = ("mapping_model", C.MAPPING_COND_CHANNELS, C.MAPPING_TARGET_CHANNELS, cfg.threads)
        self.net = _onnx(cfg, *args) if cfg.name == "onnx" else _load(cfg.weights, *args)
        self.settings = cfg.inference

    def predict(self, normals, body, category, ctx):
        from dmap.mapping.predict import predict_mapping

        return predict_mapping(self.net, normals, body, category, self.settings)


@hookimpl
def dmap_register_components(registry):
    registry.add("back_normal_model", "torch", BackNormalModel, BackNormalTorchConfig,
                 "trained network (regression or diffusion), torch")
    registry.add("back_normal_model", "onnx", BackNormalModel, BackNormalOnnxConfig,
                 "ONNX network meeting the back-normal contract (docs/onnx.md), onnxruntime")
    registry.add("mapping_model", "torch", MappingModel, MappingTorchConfig,
                 "trained network (regression or diffusion), torch")
    registry.add("mapping_model", "onnx", MappingModel, MappingOnnxConfig,
                 "ONNX network meeting the mapping contract (docs/onnx.md), onnxruntime")
