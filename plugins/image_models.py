"""The learned back-normal and mapping models (paper Sec. 4.1, 4.2) run by torch.

A thin adapter: the config, a factory that loads a checkpoint folder (``config.json`` +
``model.safetensors``, nothing unpickled), and the registration. The prediction itself is
:mod:`dmap.mapping.predict`; the channel layouts are :mod:`dmap.mapping.conditions`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dmap.hookspecs import hookimpl
from dmap.mapping.predict import MappingSettings, SamplingSettings

DEFAULT_BUNDLE = "builtin://weights/mapping-v1"


@dataclass
class BackNormalTorchConfig:
    """Back normals N_B from N_F, S and D^b with a trained network.

    Attributes:
        weights: checkpoint folder of the network (``<bundle>/back_normals``), an asset URI or a path.
        sampling: DDIM settings when the network is a diffusion model.
        threads: ``torch.set_num_threads`` (0 keeps torch's default).
    """

    name: str = "torch"
    weights: str = DEFAULT_BUNDLE + "/back_normals"
    sampling: SamplingSettings = field(default_factory=SamplingSettings)
    threads: int = 0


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


def _load(weights: str, stage: str, cond_channels: int, out_channels: int, threads: int):
    import torch

    from dmap.mapping.checkpoint import load_image_network

    if threads:
        torch.set_num_threads(int(threads))
    return load_image_network(weights, stage, cond_channels, out_channels)


class TorchBackNormalModel:
    def __init__(self, cfg: BackNormalTorchConfig) -> None:
        from dmap.mapping import conditions as C

        self.net = _load(cfg.weights, "back_normal_model", C.BACK_NORMAL_COND_CHANNELS,
                         C.BACK_NORMAL_TARGET_CHANNELS, cfg.threads)
        self.sampling = cfg.sampling

    def predict(self, normals, body, category):
        from dmap.mapping.predict import predict_back_normals

        return predict_back_normals(self.net, normals, body, category, self.sampling)


class TorchMappingModel:
    def __init__(self, cfg: MappingTorchConfig) -> None:
        from dmap.mapping import conditions as C

        self.net = _load(cfg.weights, "mapping_model", C.MAPPING_COND_CHANNELS, C.MAPPING_TARGET_CHANNELS,
                         cfg.threads)
        self.settings = cfg.inference

    def predict(self, normals, body, category):
        from dmap.mapping.predict import predict_mapping

        return predict_mapping(self.net, normals, body, category, self.settings)


@hookimpl
def dmap_register_components(registry):
    registry.add("back_normal_model", "torch", TorchBackNormalModel, BackNormalTorchConfig,
                 "trained network (regression or diffusion), torch")
    registry.add("mapping_model", "torch", TorchMappingModel, MappingTorchConfig,
                 "trained network (regression or diffusion), torch")
