"""Step 3 of DISP: complete a partial UV map by guided reverse diffusion (paper Sec. 4.3.2).

The prior ``epsilon_theta`` is sampled (:func:`dmap.diffusion.sampling.sample`) under the manifold
guidance of :class:`dmap.diffusion.guidance.DISPGuidance`, from noise or, not in the paper, from a
starting guess noised part of the way (SDEdit), and the sample is decoded into ``U^`` in metres.
The prior is any :class:`~dmap.diffusion.denoiser.Denoiser`: the torch network, or its ONNX form
run by onnxruntime (``DISPSettings.denoiser``), which takes the Jacobian-free guidance only.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from dmap.diffusion.denoiser import Denoiser, as_denoiser
from dmap.diffusion.guidance import DISPGuidance
from dmap.diffusion.layout import as_tensor, network_to_uv_layout
from dmap.diffusion.normaliser import UVNormaliser
from dmap.diffusion.sampling import sample
from dmap.diffusion.schedule import NoiseSchedule
from dmap.disp.settings import DISPSettings, OutputMask, Start
from dmap.geometry.uvmap import blend_observations, fill_nearest
from dmap.types import category_index

__all__ = ["complete_uv_map"]


@torch.no_grad()
def complete_uv_map(
    model: Denoiser | nn.Module,
    partial_uv: Any,
    partial_mask: Any,
    panel_mask: Any | None,
    category: int | str,
    normaliser: UVNormaliser,
    settings: DISPSettings,
    *,
    schedule: NoiseSchedule | None = None,
    initial_uv: Any | None = None,
    silhouette: Any | None = None,
    base: Any | None = None,
    to_world: tuple[Any, Any] | None = None,
    progress: bool = False,
) -> tuple[torch.Tensor, torch.Tensor, DISPGuidance]:
    """Complete a partial UV map with the guided DISP prior.

    Reads ``settings.sampler``, ``settings.guidance``, ``settings.start`` (``kind`` and
    ``strength``), ``settings.output_mask``, ``settings.keep_observed`` and ``settings.seed``.

    Args:
        model: The trained prior ``epsilon_theta``: a :class:`~dmap.diffusion.denoiser.Denoiser`
            (torch or onnxruntime) or a :class:`~dmap.diffusion.unet.DenoiserModel`, with
            ``in_channels = out_channels = 4`` and no conditions. One that is not differentiable
            (ONNX) needs ``guidance.mode=jacobian_free``.
        partial_uv: ``U~`` ``(2, 3, R, R)`` metres.
        partial_mask: ``M~`` ``(2, R, R)`` bool.
        panel_mask: ``M`` ``(2, R, R)`` bool from ISP, or ``None``.
        category: Garment category (name or index).
        normaliser: The prior's normalisation.
        settings: the DISP settings. ``start.kind``: ``noise`` (the paper: reverse diffusion from
            pure noise); ``nearest_fill``: partial reverse diffusion (SDEdit) from U~ completed by
            nearest-neighbour filling inside ``M`` (or ``M~`` without a panel mask), noised to
            ``strength * T``; ``skinned_rest``: the same from ``initial_uv`` moved onto U~
            (:func:`dmap.geometry.uvmap.blend_observations`: U~ on the observed cells, the guess
            plus a smooth correction elsewhere). ``output_mask``: ``predicted`` (the sample's own
            mask channel ``> 0``), ``intersect`` (predicted and ``M``) or ``panel`` (``M`` itself,
            positions read from the sample everywhere inside ``M``; cells of ``M`` that the sample
            marks empty take the position of the nearest cell that both masks keep).
            ``keep_observed``: replace the result by ``U~`` on the observed cells.
        schedule: The prior's training schedule (default: 1000 linear steps).
        initial_uv: ``(2, 3, R, R)`` metres, the complete guess of ``start.kind="skinned_rest"``
            (G_rest skinned to the body, or any other guess), valid on every cell of ``M`` and of
            M~; given exactly for that start.
        silhouette, base, to_world: the free-space term of the guidance and how the prior's
            positions reach the world (see :class:`~dmap.diffusion.guidance.DISPGuidance`).
        progress: Show a tqdm bar.

    Returns:
        ``(uv_map (2, 3, R, R) float32 metres with the sentinel -1 outside the mask, mask (2, R, R)
        bool, guidance)`` on the CPU; ``guidance.history`` holds ``L`` per step.

    Raises:
        ValueError: a prior that is not a 4-channel unconditional model, an ``initial_uv`` given
            without its start (or missing for it), of the wrong shape or not finite inside ``M``.
        ConfigError: exact guidance with a prior that is not differentiable.
    """
    sampler, start = settings.sampler, settings.start
    cat = category_index(category) if isinstance(category, str) else int(category)
    guidance = DISPGuidance(partial_uv, partial_mask, panel_mask, cat, normaliser, settings.guidance,
                            num_steps=sampler.num_steps, silhouette=silhouette, base=base, to_world=to_world)
    model = as_denoiser(model)
    if model.in_channels != 4 or model.cond_channels != 0:
        raise ValueError(f"complete_uv_map: the prior must take 4 channels and no conditions, got "
                         f"in_channels={model.in_channels}, cond_channels={model.cond_channels}")
    model_category = cat if model.num_categories is not None else None
    r = guidance.resolution
    device = model.device
    if (start.kind == Start.skinned_rest) != (initial_uv is not None):
        raise ValueError("complete_uv_map: initial_uv is given exactly when start.kind='skinned_rest'")
    observed_np = guidance.observed_cells.numpy()
    x_start = None
    if start.kind != Start.noise:
        region = observed_np if panel_mask is None else np.asarray(as_tensor(panel_mask, None).bool()) | observed_np
        observed_uv = np.nan_to_num(np.asarray(as_tensor(partial_uv)))
        if start.kind == Start.nearest_fill:
            filled = fill_nearest(observed_uv, observed_np, region)
        else:
            guess = np.asarray(as_tensor(initial_uv), np.float32)
            if guess.shape != observed_uv.shape:
                raise ValueError(f"complete_uv_map: initial_uv must have shape {observed_uv.shape}, got {guess.shape}")
            if not np.isfinite(np.where(region[:, None], guess, 0.0)).all():
                raise ValueError("complete_uv_map: initial_uv has NaN or infinite positions inside the panel mask")
            filled = blend_observations(guess, observed_uv, observed_np, region)
        x_start = normaliser.encode(filled, region, cat)[None].to(device)
    gen = torch.Generator().manual_seed(int(settings.seed))
    x_T = torch.randn((1, 4, r, 2 * r), generator=gen)
    x0 = sample(model, schedule=schedule, sampler=sampler, category=model_category, guidance=guidance,
                generator=gen, x_T=x_T.to(device), x_start=x_start, strength=start.strength,
                progress=progress)[0].float().cpu()
    predicted = network_to_uv_layout(x0)[:, 3] > 0  # (2, R, R)
    output_mask = settings.output_mask
    if output_mask == OutputMask.predicted:
        mask = predicted
    else:
        if panel_mask is None:
            raise ValueError(f"complete_uv_map: output_mask={output_mask.value!r} needs a panel_mask")
        panel = as_tensor(panel_mask, None).bool()
        mask = predicted & panel if output_mask == OutputMask.intersect else panel
    uv, mask = normaliser.decode(x0, cat, mask=mask)
    if output_mask == OutputMask.panel:
        valid = predicted & mask
        if bool(valid.any()) and bool((mask & ~predicted).any()):
            uv = torch.from_numpy(fill_nearest(uv.numpy(), valid.numpy(), mask.numpy()))
    if settings.keep_observed:
        paste = guidance.observed_cells & mask
        uv = torch.where(paste.unsqueeze(1), as_tensor(partial_uv), uv)
    return uv, mask, guidance
