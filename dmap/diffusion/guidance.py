"""Manifold (DPS) guidance for completing a partial UV map with the DISP prior (paper Sec. 4.3.2).

Given the partial UV map ``U~`` and its mask ``M~`` back-projected from the image, and the panel mask
``M`` recovered by ISP, the reverse diffusion of ``epsilon_theta`` is steered by (Eq. guided_loss)

    x_{t-1} <- x_{t-1} - rho * grad_{x_t} L(x0_hat(x_t), U~, M~, M)

with ``x0_hat`` from Eq. loss_uv and (Eq. guidance) ``L = ||M~ * (U_hat - U~)||_2 + ||M_hat - M||_1``,
evaluated on the network layout ``(4, R, 2R)`` in the normalised space the prior was trained in.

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
from dataclasses import dataclass
from typing import Any, Literal, Sequence

import numpy as np
import torch
from torch import nn

from dmap.diffusion.sampling import SamplerConfig, sample
from dmap.geometry.uvmap import blend_observations, fill_nearest
from dmap.diffusion.schedule import NoiseSchedule

__all__ = [
    "SENTINEL",
    "CATEGORY_NAMES",
    "category_index",
    "uv_to_network_layout",
    "network_to_uv_layout",
    "UVNormaliser",
    "DISPGuidance",
    "default_rho",
    "complete_uv_map",
    "RHO_SCHEDULES",
]

RHO_SCHEDULES = ("constant", "sqrt_alpha_bar")
"""How the guidance step size varies over the reverse process (:class:`DISPGuidance`)."""

SENTINEL = -1.0
"""Value of empty UV cells, in metres (the UV map) and in the normalised network space alike."""

CATEGORY_NAMES = ("skirt", "trousers", "shirt", "open_shirt")
"""Category order of ``docs/conventions.md`` (``dmap.types.CATEGORIES`` where that exists)."""


def category_index(category: int | str) -> int:
    """Index of a garment category given by index or by name.

    Args:
        category: An int, or a name from ``dmap.types.CATEGORIES`` / :data:`CATEGORY_NAMES`.

    Returns:
        The category index.
    """
    if isinstance(category, str):
        try:
            from dmap.types import CATEGORIES as names  # type: ignore[attr-defined]
        except ImportError:
            names = CATEGORY_NAMES
        names = tuple(names)
        if category not in names:
            raise ValueError(f"unknown garment category {category!r}; known: {list(names)}")
        return names.index(category)
    return int(category)


def uv_to_network_layout(panels: torch.Tensor) -> torch.Tensor:
    """Place front and back panels side by side.

    Args:
        panels: ``(..., 2, C, R, R)`` (panel 0 = front, 1 = back).

    Returns:
        ``(..., C, R, 2R)``: front in columns ``[0, R)``, back in ``[R, 2R)``.
    """
    return torch.cat([panels[..., 0, :, :, :], panels[..., 1, :, :, :]], dim=-1)


def network_to_uv_layout(x: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`uv_to_network_layout`.

    Args:
        x: ``(..., C, R, 2R)``.

    Returns:
        ``(..., 2, C, R, R)``.
    """
    r = x.shape[-2]
    if x.shape[-1] != 2 * r:
        raise ValueError(f"network layout must be (..., C, R, 2R), got {tuple(x.shape)}")
    return torch.stack([x[..., :r], x[..., r:]], dim=-4)


def _as_tensor(a: Any, dtype: torch.dtype | None = torch.float32) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(a) if not isinstance(a, torch.Tensor) else a)
    return t if dtype is None else t.to(dtype)


@dataclass
class UVNormaliser:
    """Maps UV maps in metres to the prior's normalised network space and back.

    Positions are mapped per category by ``(p - centre) / scale`` (one isotropic scale so that the
    geometry is not distorted), the mask ``{0, 1}`` to ``{-1, 1}``, and empty cells get the sentinel
    -1 in every position channel, like the paper's training data.

    Attributes:
        centre: Per-category centre in metres, ``K`` rows of ``(x, y, z)``.
        scale: Per-category scale in metres, ``K`` values (positions of the fitted data fall in
            ``[-1/margin, 1/margin]``).
    """

    centre: tuple[tuple[float, float, float], ...] = ((0.0, 1.0, 0.0),) * 4
    scale: tuple[float, ...] = (1.0,) * 4

    def __post_init__(self) -> None:
        self.centre = tuple(tuple(float(v) for v in c) for c in self.centre)
        self.scale = tuple(float(s) for s in self.scale)
        if len(self.centre) != len(self.scale) or any(len(c) != 3 for c in self.centre):
            raise ValueError("UVNormaliser: centre must be K x 3 and scale K values")
        if any(not s > 0 for s in self.scale):
            raise ValueError(f"UVNormaliser: scales must be > 0, got {self.scale}")

    @classmethod
    def fit(cls, uv_maps: Sequence[Any], masks: Sequence[Any], categories: Sequence[int],
            num_categories: int = 4, margin: float = 1.05) -> "UVNormaliser":
        """Fit centres (bounding-box middles) and scales (largest half-extent x margin).

        Args:
            uv_maps: Training UV maps, each ``(2, 3, R, R)`` metres.
            masks: Their masks, each ``(2, R, R)``.
            categories: Their category indices.
            num_categories: ``K``.
            margin: Safety factor (> 1 keeps unseen samples inside ``[-1, 1]``).

        Returns:
            The fitted normaliser; categories without data get the pooled statistics.
        """
        lo = np.full((num_categories, 3), np.inf)
        hi = np.full((num_categories, 3), -np.inf)
        for uv, m, c in zip(uv_maps, masks, categories):
            uv = np.asarray(uv, dtype=np.float64)
            m = np.asarray(m).astype(bool)
            pts = np.moveaxis(uv, 1, -1)[m]  # (N, 3)
            pts = pts[np.isfinite(pts).all(-1)]
            if len(pts):
                lo[c] = np.minimum(lo[c], pts.min(0))
                hi[c] = np.maximum(hi[c], pts.max(0))
        seen = np.isfinite(lo).all(1)
        if not seen.any():
            raise ValueError("UVNormaliser.fit: no valid cell in the data")
        lo[~seen], hi[~seen] = lo[seen].min(0), hi[seen].max(0)
        centre = (lo + hi) / 2
        scale = np.maximum((hi - lo).max(1) / 2 * margin, 1e-3)
        return cls(tuple(map(tuple, centre.tolist())), tuple(scale.tolist()))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {"centre": [list(c) for c in self.centre], "scale": list(self.scale)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "UVNormaliser":
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(tuple(c) for c in data["centre"]), tuple(data["scale"]))

    def stats(self, category: torch.Tensor | int, like: torch.Tensor, ndim_after: int = 2
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """Centre and scale of a category, shaped to broadcast against positions.

        Args:
            category: category index (int, or a tensor of indices ``(...)``).
            like: a tensor whose dtype and device the result takes.
            ndim_after: trailing axes after the xyz axis (2 for ``(3, R, R)`` or ``(3, R, 2R)``).

        Returns:
            ``centre (..., 3, 1...)`` and ``scale (..., 1, 1...)`` in metres, with ``ndim_after``
            trailing singleton axes; ``positions = normalised * scale + centre``.
        """
        cat = torch.as_tensor(category, dtype=torch.long)
        centre = torch.tensor(self.centre, dtype=like.dtype, device=like.device)[cat]  # (..., 3)
        scale = torch.tensor(self.scale, dtype=like.dtype, device=like.device)[cat]  # (...)
        # centre (..., 3) -> (..., 3, 1...), scale (...) -> (..., 1, 1...)
        centre = centre.reshape(centre.shape + (1,) * ndim_after)
        scale = scale.reshape(scale.shape + (1,) * (ndim_after + 1))
        return centre, scale

    def encode(self, uv_map: Any, mask: Any, category: torch.Tensor | int) -> torch.Tensor:
        """UV map (metres) to the network's ``x_0``.

        Args:
            uv_map: ``(..., 2, 3, R, R)`` metres (empty cells may hold anything, e.g. -1 or NaN).
            mask: ``(..., 2, R, R)`` bool or {0, 1}.
            category: Category index (int, or a tensor broadcasting to the batch dims ``...``).

        Returns:
            ``(..., 4, R, 2R)`` float32: normalised positions (sentinel -1 outside the mask) and the
            mask in {-1, 1}.
        """
        uv = _as_tensor(uv_map)
        m = _as_tensor(mask, None).bool()
        centre, scale = self.stats(category, uv, 2)
        if centre.ndim > 3:  # batch dims: insert the panel axis
            centre, scale = centre.unsqueeze(-4), scale.unsqueeze(-4)
        pos = (uv - centre) / scale
        pos = torch.where(m.unsqueeze(-3), pos, torch.full_like(pos, SENTINEL))
        mch = m.to(uv.dtype).unsqueeze(-3) * 2 - 1
        return uv_to_network_layout(torch.cat([pos, mch], dim=-3))

    def decode(self, x: torch.Tensor, category: torch.Tensor | int,
               mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Network ``x_0`` back to a UV map in metres.

        Args:
            x: ``(..., 4, R, 2R)`` normalised sample.
            category: Category index (int or tensor broadcasting to ``...``).
            mask: ``(..., 2, R, R)`` bool mask to use; default: mask channel ``> 0``.

        Returns:
            ``(uv_map (..., 2, 3, R, R) metres with the sentinel outside the mask, mask (..., 2, R, R)
            bool)``.
        """
        panels = network_to_uv_layout(x)  # (..., 2, 4, R, R)
        pos, mch = panels[..., :3, :, :], panels[..., 3, :, :]
        m = mch > 0 if mask is None else _as_tensor(mask, None).bool().to(x.device)
        centre, scale = self.stats(category, x, 2)
        if centre.ndim > 3:
            centre, scale = centre.unsqueeze(-4), scale.unsqueeze(-4)
        uv = pos * scale + centre
        uv = torch.where(m.unsqueeze(-3), uv, torch.full_like(uv, SENTINEL))
        return uv, m

    def normalise_positions(self, uv_map: torch.Tensor, category: int) -> torch.Tensor:
        """``(uv_map - centre) / scale`` for ``(2, 3, R, R)`` maps (no sentinel handling)."""
        centre, scale = self.stats(category, uv_map, 2)
        return (uv_map - centre) / scale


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
        category: Garment category (selects the normalisation).
        normaliser: The normalisation the prior was trained with.
        rho: Guidance step size.
        mode: ``"exact"`` (through the UNet) or ``"jacobian_free"`` (``eps`` held constant).
        normalise_step: Use ``rho / L`` (per sample) instead of ``rho``, the DPS step rule. Note that
            DPS states it for a *squared* residual; with the paper's unsquared norms
            ``rho * grad L`` is already of that form, so this is mostly for experiments.
        reduction: ``"mean"`` (authors' code) or ``"sum"`` (the literal norms of Eq. guidance).
        mask_weight: Weight of the ``||M_hat - M||_1`` term.
        observed_within_panel: Keep only observed cells inside ``M`` (the authors' code intersects
            with a dilated ISP mask); off by default, as in the paper's equation.
        rho_schedule: ``"constant"`` (the paper: the same ``rho`` at every step) or
            ``"sqrt_alpha_bar"`` (``rho * sqrt(alpha_bar_t)``: the correction of ``x_t`` is then
            ``rho * dL/dx0_hat`` in Jacobian-free mode, the same size at every noise level, instead
            of growing as ``1 / sqrt(alpha_bar_t)``, about 160x at ``t = T``; not in the paper).
        silhouette: a :class:`~dmap.geometry.silhouette.SilhouetteDistance` of the views' garment
            masks, or ``None``. With ``silhouette_weight > 0`` the loss gains a free-space term
            (not in the paper): ``silhouette_weight * sum_c h(d_sil(X_c)) / scale^2 / |M~|`` over
            the cells ``c`` of ``silhouette_cells``, ``X_c`` the cell's world position decoded from
            ``x0_hat``, ``d_sil`` its distance outside the silhouettes in metres, ``scale`` the
            category's normalisation and ``h`` the Huber function with knee
            :data:`SILHOUETTE_HUBER_M` (``d^2`` below it, linear above). Quadratic near the
            silhouette, so the pull is proportional to the distance: at the automatic rho
            (:func:`default_rho`) one step moves a cell ``d`` outside by about
            ``5 * silhouette_weight * d / steps`` (times ``sqrt(alpha_bar_t)`` with that schedule);
            linear far from it, so a wild ``x0_hat`` of an early, noisy step gets a bounded kick
            (as the data term's unsquared norm gives every observed cell).
        silhouette_weight: Weight of that term (0: the paper's loss).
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
        rho: float = 1.0,
        mode: Literal["exact", "jacobian_free"] = "exact",
        normalise_step: bool = False,
        reduction: Literal["mean", "sum"] = "mean",
        mask_weight: float = 1.0,
        observed_within_panel: bool = False,
        rho_schedule: Literal["constant", "sqrt_alpha_bar"] = "constant",
        silhouette: Any | None = None,
        silhouette_weight: float = 0.0,
        silhouette_cells: Any | None = None,
        base: Any | None = None,
        to_world: tuple[Any, Any] | None = None,
    ) -> None:
        if mode not in ("exact", "jacobian_free"):
            raise ValueError(f"DISPGuidance: mode {mode!r} not in ['exact', 'jacobian_free']")
        if rho_schedule not in RHO_SCHEDULES:
            raise ValueError(f"DISPGuidance: rho_schedule {rho_schedule!r} not in {list(RHO_SCHEDULES)}")
        if reduction not in ("mean", "sum"):
            raise ValueError(f"DISPGuidance: reduction {reduction!r} not in ['mean', 'sum']")
        uv = _as_tensor(partial_uv)
        pm = _as_tensor(partial_mask, None).bool()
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
            panel = _as_tensor(panel_mask, None).bool()
            if panel.shape != (2, r, r):
                raise ValueError(f"DISPGuidance: panel_mask must be (2, {r}, {r}), got {tuple(panel.shape)}")
            if observed_within_panel:
                observed = observed & panel
        else:
            panel = None
        if not observed.any():
            raise ValueError("DISPGuidance: no observed cell (partial_mask empty, not finite, or outside "
                             "the panel mask)")

        self.category = category_index(category)
        self.normaliser = normaliser
        self.rho = float(rho)
        self.mode = mode
        self.rho_schedule = rho_schedule
        self.normalise_step = normalise_step
        self.reduction = reduction
        self.mask_weight = float(mask_weight)
        self.resolution = r
        self.num_observed = int(observed.sum())
        self.observed_cells = observed  # (2, R, R) bool: the cells the data term uses
        uv_clean = torch.where(observed.unsqueeze(1), uv, torch.zeros_like(uv))
        x_obs = normaliser.encode(uv_clean, observed, self.category)  # (4, R, 2R)
        self.target_positions = x_obs[:3]  # (3, R, 2R)
        self.observed = x_obs[3] > 0  # (R, 2R)
        self.target_mask = None if panel is None else uv_to_network_layout(
            panel.float().unsqueeze(1) * 2 - 1)[0]  # (R, 2R) in {-1, 1}
        self.history: list[float] = []
        self.silhouette = silhouette
        self.silhouette_weight = float(silhouette_weight)
        if self.silhouette_weight < 0 or not np.isfinite(self.silhouette_weight):
            raise ValueError(f"DISPGuidance: silhouette_weight must be >= 0, got {silhouette_weight}")
        if self.silhouette_weight > 0:
            if silhouette is None:
                raise ValueError("DISPGuidance: silhouette_weight > 0 needs the views' silhouettes")
            cells = (observed if panel is None else panel | observed) if silhouette_cells is None else \
                _as_tensor(silhouette_cells, None).bool()
            if cells.shape != (2, r, r):
                raise ValueError(f"DISPGuidance: silhouette_cells must be (2, {r}, {r}), got {tuple(cells.shape)}")
            self.silhouette_cells = uv_to_network_layout(cells.unsqueeze(1))[0]  # (R, 2R)
            b = torch.zeros(2, 3, r, r) if base is None else _as_tensor(base)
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
        return self.mode == "exact"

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
        if self.reduction == "mean":
            cell = (res.square().sum(1) + 1e-12).sqrt()  # (B, R, 2R); eps keeps the gradient finite
            data = (cell * obs).sum((1, 2)) / self.num_observed
        else:
            data = ((res * obs).square().sum((1, 2, 3)) + 1e-12).sqrt()
        loss = data
        if self.target_mask is not None and self.mask_weight != 0:
            mres = (x0_hat[:, 3] - self.target_mask.to(x0_hat)).abs()
            mask_term = mres.mean((1, 2)) if self.reduction == "mean" else mres.sum((1, 2))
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
            if self.mode == "exact":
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
        if self.rho_schedule == "sqrt_alpha_bar":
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


@torch.no_grad()
def complete_uv_map(
    model: nn.Module,
    partial_uv: Any,
    partial_mask: Any,
    panel_mask: Any | None,
    category: int | str,
    normaliser: UVNormaliser,
    *,
    schedule: NoiseSchedule | None = None,
    sampler: Literal["ddpm", "ddim"] = "ddim",
    steps: int = 50,
    eta: float = 0.0,
    guidance_mode: Literal["exact", "jacobian_free"] = "exact",
    rho: float | None = None,
    rho_schedule: Literal["constant", "sqrt_alpha_bar"] = "constant",
    normalise_step: bool = False,
    reduction: Literal["mean", "sum"] = "mean",
    seed: int = 0,
    output_mask: Literal["predicted", "intersect", "panel"] = "predicted",
    start: Literal["noise", "nearest_fill", "guess"] = "noise",
    strength: float = 1.0,
    initial_uv: Any | None = None,
    keep_observed: bool = False,
    silhouette: Any | None = None,
    silhouette_weight: float = 0.0,
    base: Any | None = None,
    to_world: tuple[Any, Any] | None = None,
    progress: bool = False,
    return_guidance: bool = False,
):
    """Complete a partial UV map with the guided DISP prior (paper Sec. 4.3.2).

    Args:
        model: The trained prior ``epsilon_theta`` (a :class:`~dmap.diffusion.unet.DenoiserModel`
            with ``in_channels = out_channels = 4``).
        partial_uv: ``U~`` ``(2, 3, R, R)`` metres.
        partial_mask: ``M~`` ``(2, R, R)`` bool.
        panel_mask: ``M`` ``(2, R, R)`` bool from ISP, or ``None``.
        category: Garment category (index or name).
        normaliser: The prior's normalisation.
        schedule: The prior's training schedule (default: 1000 linear steps).
        sampler: ``"ddim"`` or ``"ddpm"``.
        steps: Sampler steps.
        eta: DDIM stochasticity.
        guidance_mode: ``"exact"`` or ``"jacobian_free"``.
        rho: Guidance step size; default :func:`default_rho` (``2.5 * |M~| / steps``, with
            ``steps`` the full count also when a ``strength < 1`` start runs only part of them).
        rho_schedule: ``"constant"`` or ``"sqrt_alpha_bar"`` (see :class:`DISPGuidance`).
        normalise_step: DPS step rule ``rho / L``.
        reduction: Loss reduction (see :class:`DISPGuidance`).
        seed: Seed of the initial noise and of stochastic steps.
        output_mask: Mask of the result: ``"predicted"`` (default: the sample's own mask channel
            ``> 0``, what the prior generates; the authors' code thresholds it alone too),
            ``"intersect"`` (predicted and ``M``), or ``"panel"`` (``M`` itself, positions read from
            the sample everywhere inside ``M`` -- useful when a mesh will be sampled at the ISP pattern
            vertices). With ``"panel"``, cells of ``M`` that the sample itself marks empty (its
            positions there are drawn towards the sentinel, not the garment) take the position of the
            nearest cell that both masks keep (``dmap.geometry.uvmap.fill_nearest``).
        start: ``"noise"`` (the paper: reverse diffusion from pure noise) or ``"nearest_fill"``:
            partial reverse diffusion (SDEdit) from U~ completed by nearest-neighbour filling inside
            ``M`` (or ``M~`` without a panel mask), noised to ``strength * T``; or ``"guess"``: the
            same from ``initial_uv`` moved onto U~ (:func:`dmap.geometry.uvmap.blend_observations`:
            U~ on the observed cells, the guess plus a smooth correction elsewhere).
        strength: Fraction of the schedule run from the ``"nearest_fill"`` or ``"guess"`` start
            (ignored for ``"noise"``).
        initial_uv: ``(2, 3, R, R)`` metres, the complete guess of ``start="guess"``, valid on every
            cell of ``M`` and of M~ (e.g. the rest garment skinned to the body).
        keep_observed: Replace the result by ``U~`` on the observed cells (inpainting-style data
            consistency; not in the paper, where the observations act only through the guidance).
        silhouette, silhouette_weight, base, to_world: the free-space term of the guidance and
            how the prior's positions reach the world (see :class:`DISPGuidance`); off by default.
        progress: Show a tqdm bar.
        return_guidance: Also return the :class:`DISPGuidance` (its ``history`` holds ``L`` per step).

    Returns:
        ``(uv_map (2, 3, R, R) float32 metres with the sentinel -1 outside the mask,
        mask (2, R, R) bool)`` on the CPU, plus the guidance object if ``return_guidance``.
    """
    cat = category_index(category)
    guidance = DISPGuidance(partial_uv, partial_mask, panel_mask, cat, normaliser,
                            rho=0.0 if rho is None else rho, mode=guidance_mode,
                            normalise_step=normalise_step, reduction=reduction, rho_schedule=rho_schedule,
                            silhouette=silhouette, silhouette_weight=silhouette_weight, base=base,
                            to_world=to_world)
    if rho is None:  # per step as in a full run, also for a partial (SDEdit) run: a short run
        # with rho scaled up by 1 / strength overshoots (one step at 25x the kick diverges)
        guidance.rho = default_rho(steps, guidance.num_observed)
    cfg = getattr(model, "config", None)
    if cfg is not None and (cfg.in_channels != 4 or cfg.cond_channels != 0):
        raise ValueError(f"complete_uv_map: the prior must take 4 channels and no conditions, got "
                         f"in_channels={cfg.in_channels}, cond_channels={cfg.cond_channels}")
    model_category = cat if cfg is None or cfg.num_class_embeds is not None else None
    r = guidance.resolution
    device = next(model.parameters()).device
    if start not in ("noise", "nearest_fill", "guess"):
        raise ValueError(f"complete_uv_map: start {start!r} not in ['guess', 'nearest_fill', 'noise']")
    if (start == "guess") != (initial_uv is not None):
        raise ValueError("complete_uv_map: initial_uv is given exactly when start='guess'")
    observed_np = guidance.observed_cells.numpy()
    x_start = None
    if start != "noise":
        region = observed_np if panel_mask is None else np.asarray(_as_tensor(panel_mask, None).bool()) | observed_np
        observed_uv = np.nan_to_num(np.asarray(_as_tensor(partial_uv)))
        if start == "nearest_fill":
            filled = fill_nearest(observed_uv, observed_np, region)
        else:
            guess = np.asarray(_as_tensor(initial_uv), np.float32)
            if guess.shape != observed_uv.shape:
                raise ValueError(f"complete_uv_map: initial_uv must have shape {observed_uv.shape}, got {guess.shape}")
            if not np.isfinite(np.where(region[:, None], guess, 0.0)).all():
                raise ValueError("complete_uv_map: initial_uv has NaN or infinite positions inside the panel mask")
            filled = blend_observations(guess, observed_uv, observed_np, region)
        x_start = normaliser.encode(filled, region, cat)[None].to(device)
    gen = torch.Generator().manual_seed(int(seed))
    x_T = torch.randn((1, 4, r, 2 * r), generator=gen)
    x0 = sample(model, schedule=schedule,
                sampler=SamplerConfig(kind=sampler, num_steps=steps, eta=eta),
                category=model_category, guidance=guidance, generator=gen, x_T=x_T.to(device),
                x_start=x_start, strength=strength,
                progress=progress)[0].float().cpu()
    predicted = network_to_uv_layout(x0)[:, 3] > 0  # (2, R, R)
    if output_mask == "predicted":
        mask = predicted
    elif output_mask in ("intersect", "panel"):
        if panel_mask is None:
            raise ValueError(f"complete_uv_map: output_mask={output_mask!r} needs a panel_mask")
        panel = _as_tensor(panel_mask, None).bool()
        mask = predicted & panel if output_mask == "intersect" else panel
    else:
        raise ValueError(f"complete_uv_map: output_mask {output_mask!r} not in "
                         "['intersect', 'panel', 'predicted']")
    uv, mask = normaliser.decode(x0, cat, mask=mask)
    if output_mask == "panel":
        valid = predicted & mask
        if bool(valid.any()) and bool((mask & ~predicted).any()):
            uv = torch.from_numpy(fill_nearest(uv.numpy(), valid.numpy(), mask.numpy()))
    if keep_observed:
        paste = guidance.observed_cells & mask
        uv = torch.where(paste.unsqueeze(1), _as_tensor(partial_uv), uv)
    if return_guidance:
        return uv, mask, guidance
    return uv, mask
