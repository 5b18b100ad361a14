"""Manifold (DPS) guidance towards a partial UV map with the DISP prior (paper Sec. 4.3.2).

Given the partial UV map ``U~`` and its mask ``M~`` back-projected from the image, and the panel mask
``M`` recovered by ISP, the reverse diffusion of ``epsilon_theta`` is steered by (Eq. guided_loss)

    x_{t-1} <- x_{t-1} - rho * grad_{x_t} L(x0_hat(x_t), U~, M~, M)

with ``x0_hat`` from Eq. loss_uv and (Eq. guidance) ``L = ||M~ * (U_hat - U~)||_2 + ||M_hat - M||_1``,
evaluated on the network layout ``(4, R, 2R)`` (:mod:`dmap.diffusion.layout`) in the normalised space
the prior was trained in (:mod:`dmap.diffusion.normaliser`). The settings are
:class:`~dmap.diffusion.settings.GuidanceConfig`; the whole completion is
:func:`dmap.disp.completion.complete_uv_map`.

Two gradients are offered:

* ``mode="exact"`` differentiates through the UNet (``x0_hat`` depends on ``x_t`` through
  ``eps_theta(x_t)``), as in the paper and the authors' code (one backward pass per step);
* ``mode="jacobian_free"`` treats ``eps`` as constant, so
  ``grad_{x_t} L = (1 / sqrt(alpha_bar_t)) dL/dx0_hat`` and no backward pass through the network.
  Its correction touches only the observed cells (and the mask channel); the unobserved cells follow
  only through later denoising steps. On the toy data of ``tests/diffusion`` it fitted the observed
  half as well as ``exact`` but its error on the unobserved half was 0.66 of the unguided one,
  against 0.36 for ``exact``, at about half the cost per step.

Loss scale (``reduction``): ``"mean"`` (default) averages the per-cell Euclidean residual over the
observed cells and the mask residual over all cells, as the authors' code does (their step size was
``rho = 40`` with 1000 DDPM steps); ``"sum"`` is the literal Eq. guidance (a Frobenius norm plus an
L1 norm), whose gradients are larger by the number of cells for the mask term.

Observed cells are *not* copied into the sample (no inpainting-style replacement): this is the
paper's method, in which the observations act only through the guidance gradient.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

from dmap.diffusion.layout import as_tensor, uv_to_network_layout
from dmap.diffusion.normaliser import UVNormaliser
from dmap.diffusion.settings import GuidanceConfig, GuidanceMode, Reduction, RhoSchedule
from dmap.types import category_index

__all__ = ["DISPGuidance", "default_rho", "SILHOUETTE_HUBER_M"]


#: Knee of the Huber penalty of the free-space term, metres (:class:`DISPGuidance`): a cell 5 cm
#: outside the silhouettes is pulled as hard as any cell further out.
SILHOUETTE_HUBER_M = 0.05


class DISPGuidance:
    """Manifold guidance towards a partial UV map and a panel mask (Eqs. guided_loss, guidance).

    Args:
        partial_uv: ``U~``, ``(2, 3, R, R)`` metres; unobserved cells may hold anything (sentinel, NaN).
        partial_mask: ``M~``, ``(2, R, R)`` bool: cells with a back-projected pixel. Observed cells
            that are not finite are dropped with a warning.
        panel_mask: ``M``, ``(2, R, R)`` bool panel mask from ISP, or ``None`` to drop the mask term.
        category: Garment category, a name of ``dmap.types.CATEGORIES`` or its index (selects the
            normalisation).
        normaliser: The normalisation the prior was trained with.
        settings: step size, mode, schedule, reduction and the weights of the mask and free-space
            terms (default: :class:`~dmap.diffusion.settings.GuidanceConfig`'s). ``mode="exact"``
            differentiates through the UNet, ``"jacobian_free"`` holds ``eps`` constant;
            ``rho_schedule="sqrt_alpha_bar"`` scales ``rho`` by ``sqrt(alpha_bar_t)``, so the
            correction of ``x_t`` is ``rho * dL/dx0_hat`` in Jacobian-free mode, the same size at
            every noise level, instead of growing as ``1 / sqrt(alpha_bar_t)`` (about 160x at
            ``t = T``; the paper's is ``"constant"``); ``normalise_step`` is the DPS rule
            ``rho / L``.
        num_steps: sampler steps, for the automatic step size (``settings.rho=None``:
            :func:`default_rho`); required then.
        observed_within_panel: Keep only observed cells inside ``M`` (the authors' code intersects
            with a dilated ISP mask); off by default, as in the paper's equation.
        silhouette: a :class:`~dmap.geometry.silhouette.SilhouetteDistance` of the views' garment
            masks, or ``None``. With ``settings.silhouette_weight > 0`` the loss gains a free-space term
            (not in the paper): ``silhouette_weight * sum_c h(d_sil(X_c)) / scale^2 / |M~|`` over
            the cells ``c`` of ``silhouette_cells``, ``X_c`` the cell's world position decoded from
            ``x0_hat``, ``d_sil`` its distance outside the silhouettes in metres, ``scale`` the
            category's normalisation and ``h`` the Huber function with knee
            :data:`SILHOUETTE_HUBER_M` (``d^2`` below it, linear above). Quadratic near the
            silhouette, so the pull is proportional to the distance: at the automatic rho
            (:func:`default_rho`) one step moves a cell ``d`` outside by about
            ``5 * silhouette_weight * d / steps`` (times ``sqrt(alpha_bar_t)`` with that schedule);
            linear far from it, so a wild ``x0_hat`` of an early, noisy step gets a bounded kick
            (as the data term's unsquared norm gives every observed cell). The term is used when
            ``settings.silhouette_weight > 0`` (0: the paper's loss).
        silhouette_cells: ``(2, R, R)`` bool cells it constrains (default ``M | M~``).
        base: ``(2, 3, R, R)`` metres added to the decoded positions before ``to_world`` (the
            skinned rest garment of a residual prior), or ``None``.
        to_world: ``(rotation (3, 3), translation (3,))`` from the prior's frame to the world
            (``x_world = R x + t``), or ``None`` for a world-frame prior.

    Attributes:
        history: Mean loss ``L`` of each call, in call order.
    """

    def __init__(
        self,
        partial_uv: Any,
        partial_mask: Any,
        panel_mask: Any | None,
        category: int | str,
        normaliser: UVNormaliser,
        settings: GuidanceConfig | None = None,
        *,
        num_steps: int | None = None,
        observed_within_panel: bool = False,
        silhouette: Any | None = None,
        silhouette_cells: Any | None = None,
        base: Any | None = None,
        to_world: tuple[Any, Any] | None = None,
    ) -> None:
        settings = GuidanceConfig() if settings is None else settings
        uv = as_tensor(partial_uv)
        pm = as_tensor(partial_mask, None).bool()
        if uv.ndim != 4 or uv.shape[:2] != (2, 3) or uv.shape[2] != uv.shape[3]:
            raise ValueError(f"DISPGuidance: partial_uv must be (2, 3, R, R), got {tuple(uv.shape)}")
        r = uv.shape[-1]
        if pm.shape != (2, r, r):
            raise ValueError(f"DISPGuidance: partial_mask must be (2, {r}, {r}), got {tuple(pm.shape)}")
        finite = torch.isfinite(uv).all(dim=1)
        if not finite.any():
            raise ValueError("DISPGuidance: partial_uv has no finite cell (all NaN/inf)")
        if (pm & ~finite).any():
            warnings.warn(f"DISPGuidance: dropping {int((pm & ~finite).sum())} observed cells that are "
                          "not finite", stacklevel=2)
        observed = pm & finite
        if panel_mask is not None:
            panel = as_tensor(panel_mask, None).bool()
            if panel.shape != (2, r, r):
                raise ValueError(f"DISPGuidance: panel_mask must be (2, {r}, {r}), got {tuple(panel.shape)}")
            if observed_within_panel:
                observed = observed & panel
        else:
            panel = None
        if not observed.any():
            raise ValueError("DISPGuidance: no observed cell (partial_mask empty, not finite, or outside "
                             "the panel mask)")

        self.category = category_index(category) if isinstance(category, str) else int(category)
        self.normaliser = normaliser
        self.mode = settings.mode
        self.rho_schedule = settings.rho_schedule
        self.normalise_step = settings.normalise_step
        self.reduction = settings.reduction
        self.mask_weight = float(settings.mask_weight)
        self.resolution = r
        self.num_observed = int(observed.sum())
        if settings.rho is not None:
            self.rho = float(settings.rho)
        elif num_steps is None:
            raise ValueError("DISPGuidance: the automatic step size (settings.rho=None) needs num_steps")
        else:  # per step as in a full run, also for a partial (SDEdit) run: a short run with rho
            # scaled up by 1 / strength overshoots (one step at 25x the kick diverges)
            self.rho = default_rho(num_steps, self.num_observed)
        self.observed_cells = observed  # (2, R, R) bool: the cells the data term uses
        uv_clean = torch.where(observed.unsqueeze(1), uv, torch.zeros_like(uv))
        x_obs = normaliser.encode(uv_clean, observed, self.category)  # (4, R, 2R)
        self.target_positions = x_obs[:3]  # (3, R, 2R)
        self.observed = x_obs[3] > 0  # (R, 2R)
        self.target_mask = None if panel is None else uv_to_network_layout(
            panel.float().unsqueeze(1) * 2 - 1)[0]  # (R, 2R) in {-1, 1}
        self.history: list[float] = []
        self.silhouette = silhouette
        self.silhouette_weight = float(settings.silhouette_weight)
        if not np.isfinite(self.silhouette_weight):
            raise ValueError(f"DISPGuidance: silhouette_weight must be finite, got {self.silhouette_weight}")
        if self.silhouette_weight > 0:
            if silhouette is None:
                raise ValueError("DISPGuidance: silhouette_weight > 0 needs the views' silhouettes")
            cells = (observed if panel is None else panel | observed) if silhouette_cells is None else \
                as_tensor(silhouette_cells, None).bool()
            if cells.shape != (2, r, r):
                raise ValueError(f"DISPGuidance: silhouette_cells must be (2, {r}, {r}), got {tuple(cells.shape)}")
            self.silhouette_cells = uv_to_network_layout(cells.unsqueeze(1))[0]  # (R, 2R)
            b = torch.zeros(2, 3, r, r) if base is None else as_tensor(base)
            if b.shape != (2, 3, r, r):
                raise ValueError(f"DISPGuidance: base must be (2, 3, {r}, {r}), got {tuple(b.shape)}")
            self.base = uv_to_network_layout(torch.nan_to_num(b))  # (3, R, 2R)
            rot, trans = (np.eye(3), np.zeros(3)) if to_world is None else to_world
            self.world_rotation = torch.as_tensor(np.asarray(rot, np.float64), dtype=torch.float32)
            self.world_translation = torch.as_tensor(np.asarray(trans, np.float64), dtype=torch.float32)
        self.silhouette_history: list[float] = []

    @property
    def requires_model_grad(self) -> bool:
        """True in ``exact`` mode (the sampler keeps the UNet's graph)."""
        return self.mode == GuidanceMode.exact

    def loss(self, x0_hat: torch.Tensor) -> torch.Tensor:
        """Eq. guidance per sample.

        Args:
            x0_hat: ``(B, 4, R, 2R)`` predicted clean sample ``[U_hat; M_hat]`` (normalised).

        Returns:
            ``L`` per sample, ``(B,)``.
        """
        r = self.resolution
        if x0_hat.ndim != 4 or x0_hat.shape[1:] != (4, r, 2 * r):
            raise ValueError(f"DISPGuidance.loss: x0_hat must be (B, 4, {r}, {2 * r}), got "
                             f"{tuple(x0_hat.shape)}")
        target = self.target_positions.to(x0_hat)
        obs = self.observed.to(x0_hat.device)
        res = x0_hat[:, :3] - target  # (B, 3, R, 2R)
        if self.reduction == Reduction.mean:
            cell = (res.square().sum(1) + 1e-12).sqrt()  # (B, R, 2R); eps keeps the gradient finite
            data = (cell * obs).sum((1, 2)) / self.num_observed
        else:
            data = ((res * obs).square().sum((1, 2, 3)) + 1e-12).sqrt()
        loss = data
        if self.target_mask is not None and self.mask_weight != 0:
            mres = (x0_hat[:, 3] - self.target_mask.to(x0_hat)).abs()
            mask_term = mres.mean((1, 2)) if self.reduction == Reduction.mean else mres.sum((1, 2))
            loss = loss + self.mask_weight * mask_term
        if self.silhouette_weight > 0:
            loss = loss + self.silhouette_weight * self.silhouette_term(x0_hat)
        return loss

    def silhouette_term(self, x0_hat: torch.Tensor) -> torch.Tensor:
        """The free-space term per sample (see the class docstring), in the data term's units.

        Args:
            x0_hat: ``(B, 4, R, 2R)`` normalised.

        Returns:
            ``(B,)``.
        """
        centre, scale = self.normaliser.stats(self.category, x0_hat, 2)  # (3, 1, 1), (1, 1, 1)
        pos = x0_hat[:, :3] * scale + centre + self.base.to(x0_hat)  # (B, 3, R, 2R) prior frame, metres
        cells = self.silhouette_cells.to(x0_hat.device)
        pts = pos.permute(0, 2, 3, 1)[:, cells]  # (B, n, 3)
        world = pts @ self.world_rotation.to(x0_hat).T + self.world_translation.to(x0_hat)
        dist = self.silhouette(world.reshape(-1, 3)).reshape(world.shape[:2])  # (B, n) metres
        knee = SILHOUETTE_HUBER_M
        huber = torch.where(dist <= knee, dist.square(), 2 * knee * dist - knee ** 2)
        term = huber.sum(1) / scale.reshape(()).square() / self.num_observed
        self.silhouette_history.append(float(term.detach().mean()))
        return term

    def __call__(self, x_t: torch.Tensor, t: int, eps: torch.Tensor,
                 alpha_bar_t: torch.Tensor) -> torch.Tensor:
        """``rho * grad_{x_t} L`` for the sampler (see :class:`~dmap.diffusion.sampling.Guidance`).

        Args:
            x_t: ``(B, 4, R, 2R)``; a leaf requiring grad in ``exact`` mode.
            t: Timestep (unused; the schedule enters through ``alpha_bar_t``).
            eps: ``eps_theta(x_t, t)`` ``(B, 4, R, 2R)``, attached to ``x_t`` in ``exact`` mode.
            alpha_bar_t: 0-d tensor.

        Returns:
            The correction ``(B, 4, R, 2R)``, detached.
        """
        sqrt_ab = alpha_bar_t.sqrt()
        with torch.enable_grad():
            if self.mode == GuidanceMode.exact:
                if not x_t.requires_grad:
                    raise RuntimeError("DISPGuidance(mode='exact') needs x_t with its graph through eps")
                x0_hat = (x_t - (1 - alpha_bar_t).sqrt() * eps) / sqrt_ab  # Eq. loss_uv
                loss = self.loss(x0_hat)
                (grad,) = torch.autograd.grad(loss.sum(), x_t)
            else:
                x0_hat = ((x_t - (1 - alpha_bar_t).sqrt() * eps) / sqrt_ab).detach().requires_grad_(True)
                loss = self.loss(x0_hat)
                (grad,) = torch.autograd.grad(loss.sum(), x0_hat)
                grad = grad / sqrt_ab
        loss = loss.detach()
        self.history.append(float(loss.mean()))
        step = torch.full_like(loss, self.rho)
        if self.rho_schedule == RhoSchedule.sqrt_alpha_bar:
            step = step * sqrt_ab.to(step)
        if self.normalise_step:
            step = step / loss.clamp_min(1e-8)
        return (step.reshape(-1, 1, 1, 1) * grad).detach()


def default_rho(steps: int, num_observed: int) -> float:
    """Guidance step size used when none is given (``reduction="mean"``).

    With the mean reduction each observed cell receives a kick of about ``rho / num_observed`` per
    step, so a constant total pull ``rho * steps / num_observed`` is kept:
    ``rho = 2.5 * num_observed / steps``. The constant 2.5 matches both the authors' setting
    (``rho = 40``, 1000 DDPM steps, of the order of 16k observed cells at 128 x 256) and the best
    value on the toy data of ``tests/diffusion`` (``rho ~ 5`` for 20 DDIM steps and 36 observed
    cells). Not tuned on garments yet: a starting point for a sweep.

    Args:
        steps: Number of sampler steps.
        num_observed: Number of observed cells in ``M~``.

    Returns:
        ``rho``.
    """
    return 2.5 * max(int(num_observed), 1) / max(int(steps), 1)
