"""Latent fit of ISP to a partial panel mask (DMap Sec. 4.3.1, Eq. (z)).

Given the incomplete panel mask ``M~`` (front and back, from the pixels projected to UV space) we look
for the latent ``z*`` whose panels cover the observed cells as tightly as possible::

    L(z) = 1/|Omega| [ sum_{u in M+} ReLU(s_u(z) + m) - lambda_area sum_{u in Omega} s_u(z) ]
           + lambda_z ||z||_2

over both panels' cell centres ``Omega`` (``s < 0`` inside). The hinge keeps observed cells inside;
the area term rewards large ``s`` everywhere, i.e. a small panel, so the panel shrinks onto ``M~``.
Dividing both sums by ``|Omega| = 2 R^2`` (the paper writes plain sums) makes the defaults independent
of the grid resolution; this equals Eq. (z) with ``lambda_z`` multiplied by ``|Omega|``.

Negative evidence (not in the paper): ``outside_mask`` names cells known to lie outside the panels,
and each adds ``ReLU(m - s_u)`` to the hinge sum. DISP's silhouette carving
(``dmap.disp.fit.carve``, ``garment_prior.carving.distance``) finds them where the completed garment has fabric in free space
and refits from the first ``z*`` (``init_latent``).

Initialisation (``LatentFitConfig.init``, :mod:`dmap.isp.settings`): ``"mean"`` (default) starts
from the mean training latent (of the category); ``"iou"`` from the candidate (mean or any training latent) whose predicted mask has
the highest IoU with ``M~``; ``"objective"`` from the candidate with the lowest ``L(z)``. On the
4-garment model of ``tests/isp`` with half of each panel removed (top or left half, 150-300
iterations) the mean and IoU starts ended within 0.01 IoU of each other (mean 0.90 vs IoU 0.89 at
``lambda_area = 0.02``), so the default is the mean: it is as good there and costs no extra decoding
of every training latent. ``"iou"`` remains available for large, multi-modal latent tables.
``lambda_area`` trades completion against over-growth: 0.005 and 0.02 gave 0.88-0.90, 0.08 shrank the
panels off the observed cells (0.60-0.64).

On the synthetic garments (the ISP of ``dmap-train task=isp``, 8,000 steps, shipped in
``disp-v1``; 8 validation samples, 2 per category, M~ back-projected from both views with the true
mapping) the fit converges within 50 Adam iterations at ``lr = 3e-2``: median IoU with the true
panel mask 0.922, against 0.924 for 100 iterations at ``lr = 3e-2`` and for 300 at ``lr = 5e-3``
(2.8 s, 5.8 s and 16.6 s at one thread). ``lambda_area`` was best at 0.005 (0: 0.819, 0.002: 0.894,
0.005: 0.922, 0.01: 0.912, 0.02: 0.892, 0.05: 0.712); from the front view alone (M~ then covers
47% of the true panels, IoU 0.466) it still recovers 0.920. These are the defaults of
:class:`~dmap.isp.settings.LatentFitConfig`. Rerun: ``python benchmarks/disp_prior.py --split val --per-category 2
--ddim-steps 10 --threads 1 --set latent_fit.lambda_area=<value>`` (its latent-fit rows; ``--front-only``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dmap.errors import InputError
from dmap.isp.networks import ISPModel
from dmap.isp.settings import LatentFitConfig, LatentInit

__all__ = ["LatentFitConfig", "LatentFitResult", "fit_latent_to_mask", "panel_iou"]


@dataclass(frozen=True)
class LatentFitResult:
    """Output of :func:`fit_latent_to_mask`.

    Attributes:
        latent: ``z*`` ``(D,)``.
        panel_mask: complete panel mask ``M`` ``(2, R, R) bool`` (``s <= 0``), panel 0 front.
        sdf: fitted SDF on the cell centres ``(2, R, R)``.
        init_latent: the starting latent ``(D,)``.
        losses: ``(iterations,)`` objective per iteration.
    """

    latent: torch.Tensor
    panel_mask: torch.Tensor
    sdf: torch.Tensor
    init_latent: torch.Tensor
    losses: np.ndarray


def panel_iou(a: torch.Tensor | np.ndarray, b: torch.Tensor | np.ndarray) -> float:
    """Intersection over union of two boolean masks of the same shape (1.0 if both empty)."""
    a = torch.as_tensor(np.asarray(a) if not isinstance(a, torch.Tensor) else a).bool()
    b = torch.as_tensor(np.asarray(b) if not isinstance(b, torch.Tensor) else b).bool()
    union = (a | b).sum().item()
    return 1.0 if union == 0 else (a & b).sum().item() / union


def _objective(sdf: torch.Tensor, observed: torch.Tensor, z: torch.Tensor,
               cfg: LatentFitConfig, outside: torch.Tensor | None = None, outside_weight: float = 1.0
               ) -> torch.Tensor:
    """Eq. (z) (plus the outside hinge, weighted by ``outside_weight``, when ``outside`` is given).
    sdf, observed, outside ``(..., 2, R, R)``; z ``(..., D)``. Returns ``(...)``."""
    n = sdf.shape[-3] * sdf.shape[-2] * sdf.shape[-1]
    hinge = (torch.relu(sdf + cfg.hinge_margin) * observed).flatten(-3).sum(-1)
    if outside is not None:
        hinge = hinge + outside_weight * (torch.relu(cfg.hinge_margin - sdf) * outside).flatten(-3).sum(-1)
    area = sdf.flatten(-3).sum(-1)
    znorm = torch.sqrt((z ** 2).sum(-1) + 1e-12)
    return (hinge - cfg.lambda_area * area) / n + cfg.lambda_z * znorm


def _initial_latent(model: ISPModel, observed: torch.Tensor, category, cfg: LatentFitConfig
                    ) -> torch.Tensor:
    mean = model.mean_latent(category).detach()
    if cfg.init == LatentInit.mean:
        return mean.clone()
    cands = model.latents.weight.detach()
    if len(model.config.categories) > 1 and category is not None:
        c = int(model.category_index(category, 1)[0])
        cands = cands[model.garment_category == c]
    cands = torch.cat([mean[None], cands])
    r = observed.shape[-1]
    scores = []
    with torch.no_grad():
        for z in cands:
            sdf, _ = model.pattern_grid(z, r, category)
            if cfg.init == LatentInit.iou:
                scores.append(-panel_iou(sdf <= 0, observed))
            else:
                scores.append(float(_objective(sdf, observed.float(), z, cfg)))
    return cands[int(np.argmin(scores))].clone()


def fit_latent_to_mask(model: ISPModel, partial_mask: torch.Tensor | np.ndarray,
                       category: str | int | None = None,
                       config: LatentFitConfig | None = None,
                       outside_mask: torch.Tensor | np.ndarray | None = None,
                       init_latent: torch.Tensor | None = None,
                       outside_weight: float = 1.0) -> LatentFitResult:
    """Recovers the complete panels from a partial panel mask by Eq. (z).

    Args:
        model: trained ISP (its weights are not changed).
        partial_mask: ``M~`` ``(2, R, R)`` bool, panel 0 front, on UV-map cell centres.
        category: garment category (required for multi-category models).
        config: fit settings (default: :class:`~dmap.isp.settings.LatentFitConfig`'s).
        outside_mask: optional ``(2, R, R)`` bool cells known to lie *outside* the panels (not in
            the paper; the DISP plugin's silhouette carving finds them). Each adds the mirror of
            the inside hinge, ``ReLU(m - s_u)`` times ``outside_weight``, to the first sum. Cells that are also in
            ``partial_mask`` are ignored (the observation wins).
        init_latent: ``(D,)`` start of the fit instead of ``config.init`` (for a refit from a
            previous ``z*``).
        outside_weight: weight of the outside hinge relative to the inside one.

    Returns:
        The fitted latent, complete mask ``M`` and SDF grid.

    Raises:
        InputError: (a ``ValueError``) ``partial_mask`` or ``outside_mask`` has the wrong shape,
            or ``partial_mask`` has no observed cell.
    """
    config = LatentFitConfig() if config is None else config
    observed = torch.as_tensor(np.asarray(partial_mask) if not isinstance(partial_mask, torch.Tensor)
                               else partial_mask)
    if observed.ndim != 3 or observed.shape[0] != 2 or observed.shape[1] != observed.shape[2]:
        raise InputError(f"fit_latent_to_mask: partial_mask must be (2, R, R), "
                         f"got {tuple(observed.shape)}")
    observed = observed.bool()
    if not bool(observed.any()):
        raise InputError("fit_latent_to_mask: partial_mask is empty (no observed UV cell); "
                         "cannot fit a garment to nothing")
    r = observed.shape[-1]
    device = model.position_mean.device
    observed = observed.to(device)
    obs_f = observed.float()
    out_f = None
    if outside_mask is not None:
        outside = torch.as_tensor(np.asarray(outside_mask) if not isinstance(outside_mask, torch.Tensor)
                                  else outside_mask)
        if tuple(outside.shape) != tuple(observed.shape):
            raise InputError(f"fit_latent_to_mask: outside_mask must be {tuple(observed.shape)} like "
                             f"partial_mask, got {tuple(outside.shape)}")
        out_f = (outside.bool().to(device) & ~observed).float()
    was_training = model.training
    model.eval()
    flags = [p.requires_grad for p in model.parameters()]
    for p in model.parameters():
        p.requires_grad_(False)
    try:
        if init_latent is not None:
            z0 = torch.as_tensor(init_latent, dtype=torch.float32).detach().reshape(-1).clone().to(device)
        else:
            z0 = _initial_latent(model, observed, category, config).to(device)
        z = z0.clone().requires_grad_(True)
        opt = torch.optim.Adam([z], lr=config.lr)
        losses = np.zeros(config.iterations)
        for it in range(config.iterations):
            sdf, _ = model.pattern_grid(z, r, category)
            loss = _objective(sdf, obs_f, z, config, out_f, outside_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            losses[it] = loss.item()
        with torch.no_grad():
            sdf, _ = model.pattern_grid(z, r, category)
    finally:
        for p, f in zip(model.parameters(), flags):
            p.requires_grad_(f)
        model.train(was_training)
    z_star = z.detach()
    return LatentFitResult(latent=z_star, panel_mask=(sdf <= 0).cpu(), sdf=sdf.detach().cpu(),
                           init_latent=z0.detach(), losses=losses)
