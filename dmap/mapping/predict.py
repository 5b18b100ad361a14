"""Run an image model on the pipeline's types: back normals N_B (Sec. 4.1) and the mapping (Sec. 4.2).

The network is any :class:`~dmap.diffusion.denoiser.Denoiser` (torch, ``TorchDenoiser``, or
onnxruntime, :class:`dmap.mapping.onnx_network.OnnxImageNetwork`) on ``(B, C, H, W)`` float32 tensors.
A regression network (``in_channels == 0``) is run once; a diffusion network is sampled with DDIM by
:func:`dmap.diffusion.sampling.sample`.

Body order (the mapping model): a visible garment pixel lies in front of the body along the view
axis, so ``D^g <= D^b - gap`` wherever the body renders (both views, each depth measured from its
own camera plane). :class:`MappingSettings.body_order` enforces it on the prediction (for the
diffusion variant on ``x_0`` at every step, so the remaining steps stay consistent with it).

Mirror averaging (``mirror_average``, on by default, off in ``experiment=paper``): the network also
sees the scene mirrored left to right (:func:`dmap.mapping.conditions.mirror_channels`), and its
prediction, mirrored back, is averaged with the first. The mirrored scene is as likely as the
scene itself (bodies, poses and patterns are symmetric), so the two are two estimates of the same
maps; on the validation views the average lowers the garment-depth error by 3-6 % in every
category (docs/mapping.md). It costs one more network pass per model.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import torch

from dmap.diffusion.denoiser import Denoiser
from dmap.errors import InputError
from dmap.mapping import conditions as C
from dmap.mapping.settings import MappingSettings, SamplingSettings
from dmap.types import BodyEstimate, MappingOutput, NormalMaps, category_index

__all__ = ["check_image_size", "run_network", "run_mirror_averaged", "predict_back_normals", "body_order_projection",
           "predict_mapping"]


X0_RANGE = 3.0
"""The range a diffusion image model's ``x_0`` estimate is clipped to at every sampler step. The
targets lie in [-1, 1] except the encoded garment depth, which passes 1 wherever the garment lies
more than 20 cm (``DEPTH_SCALE``) from its reference; the schedule's default clip at 1, made for the
UV prior's normalised maps, would cut those."""


def check_image_size(net: Denoiser, shape: tuple[int, int], what: str) -> None:
    """One-line error when the observations are not of the network's size."""
    if None in tuple(net.sample_size):  # a graph with free image dimensions takes any size
        return
    if tuple(shape) != tuple(net.sample_size):
        raise InputError(f"the {what} network takes {net.sample_size[0]}x{net.sample_size[1]} images but the "
                         f"observations are {shape[0]}x{shape[1]}; render or crop them to the network's size "
                         "(or use a network trained at this size)")


def run_network(net: Denoiser, cond: np.ndarray, category: str,
                sampling: SamplingSettings | None = None, project: Any = None) -> np.ndarray:
    """The network's ``x_0`` for one image: one pass (regression) or DDIM sampling (diffusion).

    Args:
        net: the network.
        cond: ``(Cc, H, W)`` conditions.
        category: garment category.
        sampling: diffusion settings.
        project: optional ``x0 (1, C, H, W) -> x0`` applied to the predicted ``x_0`` (constraints).

    Returns:
        ``(C, H, W)`` float32.
    """
    if cond.shape[0] != net.cond_channels:
        raise InputError(f"the network takes {net.cond_channels} condition channels, got {cond.shape[0]}")
    c = torch.from_numpy(np.ascontiguousarray(cond, np.float32))[None]
    cat = torch.tensor([category_index(category)], dtype=torch.long)
    if net.in_channels == 0:
        with torch.no_grad():
            x0 = net(None, torch.zeros(1, dtype=torch.long), c, cat)
            if project is not None:
                x0 = project(x0)
        return x0[0].detach().cpu().numpy().astype(np.float32)
    from dmap.diffusion.sampling import sample
    from dmap.diffusion.schedule import NoiseSchedule, ScheduleConfig
    from dmap.diffusion.settings import SamplerConfig

    s = sampling or SamplingSettings()
    gen = torch.Generator().manual_seed(s.seed)
    x_T = torch.randn((1, net.in_channels, *cond.shape[1:]), generator=gen)
    constraint = None if project is None else (lambda x0: project(x0.clamp(-X0_RANGE, X0_RANGE)))
    schedule = NoiseSchedule(ScheduleConfig(clip_sample_range=X0_RANGE))
    x = sample(net, schedule=schedule, cond=c, category=cat, generator=gen, x_T=x_T, x0_constraint=constraint,
               sampler=SamplerConfig(kind="ddim", num_steps=s.num_steps, eta=s.eta, timestep_spacing="trailing"))
    return x[0].detach().cpu().numpy().astype(np.float32)


def run_mirror_averaged(net: Denoiser, cond: np.ndarray, category: str, cond_names: tuple[str, ...],
                        out_names: tuple[str, ...], sampling: SamplingSettings | None = None,
                        project_for: Any = None, mirror_average: bool = True) -> np.ndarray:
    """:func:`run_network`, averaged with the mirrored scene's prediction mirrored back.

    Args:
        cond_names, out_names: channel layouts of ``cond`` and of the output (``dmap.mapping.conditions``).
        project_for: optional ``cond -> project`` (the constraint of that view of the scene, e.g.
            :func:`body_order_projection`), built for each of the two conditions.
        mirror_average: ``False``: one pass, as :func:`run_network`.
    """
    def one(c: np.ndarray) -> np.ndarray:
        return run_network(net, c, category, sampling, None if project_for is None else project_for(c))

    x = one(cond)
    if not mirror_average:
        return x
    mirrored = one(C.mirror_channels(cond, cond_names))
    return (0.5 * (x + C.mirror_channels(mirrored, out_names))).astype(np.float32)


def predict_back_normals(net: Denoiser, normals: NormalMaps, body: BodyEstimate, category: str,
                         sampling: SamplingSettings | None = None, mirror_average: bool = True) -> NormalMaps:
    """N_B and the back garment mask from N_F, S and D^b (paper Sec. 4.1); ``mirror_average``: see
    the module docstring."""
    check_image_size(net, tuple(np.asarray(normals.front_mask).shape), "back-normal")
    cond, _ = C.back_normal_conditions(np.asarray(normals.front), np.asarray(normals.front_mask),
                                       np.asarray(body.part_seg_front), np.asarray(body.depth_front),
                                       np.asarray(body.part_seg_back), np.asarray(body.depth_back))
    pred = run_mirror_averaged(net, cond, category, *C.LAYOUTS["back_normals"],
                               sampling, mirror_average=mirror_average)
    back, back_mask = C.decode_back_normals(pred)
    return replace(normals, back=back, back_mask=back_mask)


def body_order_projection(cond: np.ndarray, gap: float):
    """``x0 -> x0`` with the encoded garment depth clamped in front of the encoded body depth."""
    layout = C.MAPPING_COND_NAMES
    out = []
    for k, view in enumerate(("f", "b")):
        bd = torch.from_numpy(cond[layout.index(f"body_depth_{view}")])
        has_body = torch.from_numpy(cond[layout.index(f"parts_{view}")] > 0)
        out.append((4 * k + 3, bd - gap / C.DEPTH_SCALE, has_body))

    def project(x0: torch.Tensor) -> torch.Tensor:
        x0 = x0.clone()
        for ch, limit, has_body in out:
            d = x0[:, ch]
            x0[:, ch] = torch.where(has_body, torch.minimum(d, limit), d)
        return x0

    return project


def predict_mapping(net: Denoiser, normals: NormalMaps, body: BodyEstimate, category: str,
                    settings: MappingSettings | None = None) -> MappingOutput:
    """C = (u, v, side) and D^g, front and back, from N = (N_F, N_B), S and D^b (paper Sec. 4.2)."""
    s = settings or MappingSettings()
    if normals.back is None:
        raise InputError("the mapping model needs back normals: run a back-normal model first")
    mf, mb = np.asarray(normals.front_mask, bool), np.asarray(normals.back_mask, bool)
    check_image_size(net, mf.shape, "mapping")
    cond, ref = C.mapping_conditions(np.asarray(normals.front), mf, np.asarray(normals.back), mb,
                                     np.asarray(body.part_seg_front), np.asarray(body.depth_front),
                                     np.asarray(body.part_seg_back), np.asarray(body.depth_back))
    project_for = (lambda c: body_order_projection(c, s.body_gap)) if s.body_order else None
    pred = run_mirror_averaged(net, cond, category, *C.LAYOUTS["mapping"], s.sampling,
                               project_for, s.mirror_average)
    out = C.decode_mapping(pred, mf, mb, ref)
    if s.normal_fusion.enabled:
        out = _fuse_with_normals(out, normals, body, s)
    return MappingOutput(out["coords_front"], out["coords_back"], out["depth_front"], out["depth_back"],
                         mf.copy(), mb.copy())


def _fuse_with_normals(out: dict, normals: NormalMaps, body: BodyEstimate, s: MappingSettings) -> dict:
    """``out``'s garment depths refined by the normals (``dmap.mapping.depth_fusion``), kept in front
    of the body as the network's are when ``s.body_order``."""
    from dmap.mapping.depth_fusion import fuse_depth_with_normals

    if body.camera is None:
        raise InputError("mapping_model.inference.normal_fusion needs the body estimate's camera (metres per "
                         "pixel); use a body estimator that gives one, or set normal_fusion.enabled=false")
    out = dict(out)
    f = s.normal_fusion
    views = [("front", normals.front, normals.front_mask, f)]
    if f.back:
        views.append(("back", normals.back, normals.back_mask, replace(f, screen=f.back_screen)))
    for view, n, m, settings in views:
        d = out[f"depth_{view}"]
        m = np.asarray(m, bool)
        size = np.asarray(body.camera.metres_per_pixel(np.where(m, d, 0.0)), np.float64)
        fused = fuse_depth_with_normals(d, np.asarray(n), m, size, settings)
        if s.body_order:
            bd = np.asarray(getattr(body, f"depth_{view}"), np.float32)
            has_body = np.asarray(getattr(body, f"part_seg_{view}")) > 0
            fused = np.where(m & has_body, np.minimum(fused, bd - np.float32(s.body_gap)), fused)
        out[f"depth_{view}"] = fused.astype(np.float32)
    return out
