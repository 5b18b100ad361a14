"""Export of the image models (back normals, mapping) to ONNX, with a parity check against torch.

The graph meets :func:`dmap.mapping.onnx_network.image_model_contract`: a fixed image size (the
network's ``sample_size``), a free batch, and dmap's metadata (``dmap.stage``, ``dmap.variant``,
``dmap.prediction`` for a diffusion model, channel names) in the model's ``metadata_props``.
:func:`write_onnx` (the TorchScript exporter, opset 17, atomic write) and :func:`keep_within` (a
parity above the tolerance removes the file) serve the DISP networks' export too
(:mod:`dmap.export.disp`).
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn


class _Regression(nn.Module):
    def __init__(self, model: Any) -> None:
        super().__init__()
        self.unet = model.unet

    def forward(self, cond: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
        return self.unet(cond, torch.zeros_like(category), class_labels=category).sample


class _Diffusion(nn.Module):
    def __init__(self, model: Any) -> None:
        super().__init__()
        self.unet = model.unet

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, cond: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
        return self.unet(torch.cat([x_t, cond], 1), t, class_labels=category).sample


def _example_inputs(cfg: Any, batch: int, seed: int) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    h, w = cfg.sample_size
    feeds = {}
    if cfg.in_channels:
        feeds["x_t"] = torch.randn(batch, cfg.in_channels, h, w, generator=gen)
        feeds["t"] = torch.randint(0, 1000, (batch,), generator=gen)
    feeds["cond"] = torch.randn(batch, cfg.cond_channels, h, w, generator=gen)
    feeds["category"] = torch.randint(0, cfg.num_class_embeds or 1, (batch,), generator=gen)
    return feeds


def write_onnx(module: nn.Module, feeds: dict[str, torch.Tensor], path: str | Path, outputs: tuple[str, ...],
               props: dict[str, str], dynamic: dict[str, dict[int, str]] | None = None) -> Path:
    """Trace ``module`` on ``feeds`` with the TorchScript exporter (opset 17) and write it atomically.

    Every input and output gets a free first dimension ``B`` unless ``dynamic`` names the free
    dimensions itself.

    Args:
        module: the wrapper whose ``forward`` takes ``feeds`` in order (eval mode, float32).
        feeds: example inputs, input name -> tensor (their order is the graph's).
        path: target ``.onnx`` file.
        outputs: names of the outputs, in ``forward``'s order.
        props: ``metadata_props`` (string key -> string value).
        dynamic: the free dimensions of each input and output (``{name: {axis: label}}``).

    Returns:
        The file.
    """
    import onnx

    names = list(feeds)
    if dynamic is None:
        dynamic = {n: {0: "B"} for n in (*names, *outputs)}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.onnx.partial")  # concurrent exports never share it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice, tracer warnings
        torch.onnx.export(module, tuple(feeds.values()), str(tmp), input_names=names, output_names=list(outputs),
                          dynamo=False, opset_version=17, dynamic_axes=dynamic)
    proto = onnx.load(str(tmp))
    for k, v in props.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.save(proto, str(tmp))
    tmp.replace(path)
    return path


def export_image_network(model: Any, path: str | Path, stage: str, metadata: dict | None = None) -> Path:
    """Write ``model`` (a :class:`dmap.diffusion.unet.DenoiserModel`) as an ONNX file.

    Args:
        model: the torch network (regression if ``in_channels == 0``, else diffusion; its
            ``prediction`` is written as ``dmap.prediction``).
        path: target ``.onnx`` file (written atomically).
        stage: ``back_normal_model`` or ``mapping_model``.
        metadata: extra ``metadata_props`` (stringified as JSON).

    Returns:
        The file.
    """
    cfg = model.config
    model = model.eval().float()
    wrapper = _Diffusion(model) if cfg.in_channels else _Regression(model)
    props = {"dmap.stage": stage, "dmap.variant": "diffusion" if cfg.in_channels else "regression",
             "dmap.unet": json.dumps(cfg.to_dict()), **{k: json.dumps(v) for k, v in (metadata or {}).items()}}
    if cfg.in_channels:  # what the output is (the noise or x_0): the sampler needs it
        props["dmap.prediction"] = str(getattr(model, "prediction", "epsilon"))
    return write_onnx(wrapper, _example_inputs(cfg, 1, 0), path, ("out",), props)


def parity(model: Any, path: str | Path, batch: int = 2, seed: int = 1) -> float:
    """Max absolute difference between torch and onnxruntime on the same random inputs."""
    from dmap.mapping.onnx_network import OnnxImageNetwork

    cfg = model.config
    net = OnnxImageNetwork(path, "parity", cfg.cond_channels, cfg.out_channels)
    feeds = _example_inputs(cfg, batch, seed)
    with torch.no_grad():
        ref = model.eval()(feeds.get("x_t"), feeds.get("t", 0), feeds["cond"], feeds["category"])
    got = net(feeds.get("x_t"), feeds.get("t", 0), feeds["cond"], feeds["category"])
    return float(np.abs(got.numpy() - ref.numpy()).max())


def export_checked(model: Any, path: str | Path, stage: str, metadata: dict | None = None,
                   tolerance: float = 1e-4) -> float:
    """:func:`export_image_network` then :func:`parity`; a file above ``tolerance`` is removed.

    Returns:
        The parity (max absolute difference torch vs onnxruntime).

    Raises:
        NumericalError: the parity is above ``tolerance`` (the file is gone).
    """
    path = export_image_network(model, path, stage, metadata)
    return keep_within(path, parity(model, path), stage, tolerance)


def keep_within(path: Path, err: float, stage: str, tolerance: float) -> float:
    """``err`` (a parity) if it is at most ``tolerance``; else ``path`` is removed.

    Raises:
        NumericalError: ``err > tolerance`` (the file is gone).
    """
    from dmap.errors import NumericalError

    if not err <= tolerance:  # NaN too
        path.unlink()
        raise NumericalError(f"{stage}: the ONNX export {path.name} differs from torch by {err:.2e} "
                             f"(> {tolerance}); the file was removed, use the torch option")
    return err
