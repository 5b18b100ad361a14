"""Settings of the reverse-diffusion samplers and of the manifold (DPS) guidance.

Importable without torch: the ``disp`` plugin config nests them (``garment_prior.sampler``,
``garment_prior.guidance``), and ``dmap-plugins`` lists them without loading a network. The defaults
are the DISP prior's tuned values; the docstrings record the measurements behind them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Optional

from dmap._settings import Choice, as_choice, check_range

__all__ = ["SamplerKind", "TimestepSpacing", "SamplerConfig", "GuidanceMode", "RhoSchedule", "Reduction",
           "GuidanceConfig"]


class SamplerKind(Choice):
    """The reverse process: ancestral DDPM (Ho et al.) or DDIM (Song et al.)."""

    ddim = "ddim"
    ddpm = "ddpm"


class TimestepSpacing(Choice):
    """diffusers' spacing of the sub-sampled timesteps."""

    trailing = "trailing"
    leading = "leading"
    linspace = "linspace"


@dataclass
class SamplerConfig:
    """Reverse-process settings (:func:`dmap.diffusion.sampling.sample`).

    Attributes:
        kind: ``ddim`` (default) or ``ddpm`` (the paper's, with 1000 steps).
        num_steps: network evaluations (1000 = every training step for DDPM; 10-100 for DDIM).
        eta: DDIM stochasticity (0 = deterministic, 1 = the DDPM posterior noise on the shortened
            schedule); ignored by DDPM. *Deviation* from DDIM's usual 0 (the authors' code used
            0.5): with disp-v1 on 12 validation garments (25 steps, Jacobian-free guidance,
            ``rho_schedule=sqrt_alpha_bar``) eta = 1 gave CD 1.69 vs 2.55 cm with both views and
            5.1 vs 7.2 cm front only; with 50 steps it was worse (4.2 vs 2.6 cm), so ``eta`` and
            ``num_steps`` are tuned together (``benchmarks/disp_prior.py --split val --per-category 3
            --ddim-steps 25 50 --fit-iterations 50 --modes jacobian_free [--front-only]
            --set sampler.eta=0.0|1.0``).
        timestep_spacing: ``trailing`` starts at ``t = T - 1`` (recommended for few steps);
            ``leading`` is diffusers' default.
    """

    kind: SamplerKind = SamplerKind.ddim
    num_steps: int = 25
    eta: float = 1.0
    timestep_spacing: TimestepSpacing = TimestepSpacing.trailing

    def __post_init__(self) -> None:
        self.kind = as_choice(SamplerKind, self.kind, "sampler.kind")
        self.timestep_spacing = as_choice(TimestepSpacing, self.timestep_spacing, "sampler.timestep_spacing")
        check_range("sampler.num_steps", self.num_steps, 1)
        check_range("sampler.eta", self.eta, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        d = dataclasses.asdict(self)
        d.update(kind=self.kind.value, timestep_spacing=self.timestep_spacing.value)
        return d


class GuidanceMode(Choice):
    """How the guidance gradient reaches ``x_t`` (``dmap.diffusion.guidance``)."""

    exact = "exact"
    jacobian_free = "jacobian_free"


class RhoSchedule(Choice):
    """How the guidance step size varies over the reverse process."""

    constant = "constant"
    sqrt_alpha_bar = "sqrt_alpha_bar"


class Reduction(Choice):
    """Scale of the guidance loss."""

    mean = "mean"
    sum = "sum"


@dataclass
class GuidanceConfig:
    """Manifold guidance towards ``U~``, ``M~`` and ``M`` (paper Eqs. guided_loss, guidance).

    Attributes:
        mode: ``exact`` differentiates through the UNet, as in the paper; ``jacobian_free`` holds
            ``eps`` constant (no backward pass, about half the cost per step). *Deviation*: the
            default is ``jacobian_free`` because with the shipped prior disp-v1 exact guidance was
            worse: with a constant rho and eta = 0 it did not converge (4 validation garments, both
            views, 25 DDIM steps: 13.9 cm at the automatic rho, 9.0 cm at rho = 3, against 3.8 cm
            Jacobian-free); with the current defaults 2.26 cm against 1.59 cm on the 4 test garments
            of docs/benchmarks.md (``benchmarks/disp_prior.py --per-category 1``); with the residual
            prior of disp-v4 the two are close there (0.97 vs 0.90 cm, exact 1.4 times slower).
        rho: step size; ``None`` (default) = automatic, ``dmap.diffusion.guidance.default_rho``
            (``2.5 |M~| / num_steps``, the per-step value of a full run also for a partial SDEdit
            run); 0 = no guidance.
        rho_schedule: ``constant`` (the paper) or ``sqrt_alpha_bar`` (``rho`` scaled by
            ``sqrt(alpha_bar_t)``, so the correction of ``x_t`` does not grow as the noise level
            rises). *Deviation*: the default is ``sqrt_alpha_bar``; with 25 DDIM steps a constant
            ``rho`` kicks ``x_t`` up to 160x harder in the first (noisiest) steps than in the last
            ones. With disp-v1 on 4 validation garments (Jacobian-free, automatic rho) it lowered CD
            from 3.8 to 2.64 cm with both views and from 13.5 to 7.0 cm with the front view only;
            the automatic rho was the best of 30, 100, auto, 500, 1000 (7.2, 3.2, 2.6, 5.9, 11.1 cm)
            (``benchmarks/disp_prior.py --split val --per-category 1 --ddim-steps 25
            --fit-iterations 50 [--front-only] --set guidance.rho_schedule=constant|sqrt_alpha_bar``).
        normalise_step: the DPS step rule ``rho / L`` instead of ``rho`` (DPS states it for a
            squared residual; with the paper's unsquared norms ``rho * grad L`` is already of that
            form, so this is mostly for experiments).
        reduction: ``mean`` (the authors' code: the per-cell residual averaged over the observed
            cells, the mask residual over all cells) or ``sum`` (the literal norms of Eq. guidance).
        mask_weight: weight of the ``||M_hat - M||_1`` term.
        silhouette_weight: weight of the free-space term (not in the paper; 0 = off): every cell of
            ``M`` is pulled back inside the garment masks of the observed views, in proportion to
            how far out it is up to 5 cm and with a bounded pull beyond (a Huber penalty;
            ``dmap.diffusion.guidance.DISPGuidance``, ``dmap.geometry.silhouette``).
    """

    mode: GuidanceMode = GuidanceMode.jacobian_free
    rho: Optional[float] = None
    rho_schedule: RhoSchedule = RhoSchedule.sqrt_alpha_bar
    normalise_step: bool = False
    reduction: Reduction = Reduction.mean
    mask_weight: float = 1.0
    silhouette_weight: float = 0.0

    def __post_init__(self) -> None:
        self.mode = as_choice(GuidanceMode, self.mode, "guidance.mode")
        self.rho_schedule = as_choice(RhoSchedule, self.rho_schedule, "guidance.rho_schedule")
        self.reduction = as_choice(Reduction, self.reduction, "guidance.reduction")
        if self.rho is not None:
            check_range("guidance.rho", self.rho, 0.0)
        check_range("guidance.mask_weight", self.mask_weight, 0.0)
        check_range("guidance.silhouette_weight", self.silhouette_weight, 0.0)
