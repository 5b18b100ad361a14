"""The DDPM noise schedule (Ho et al. 2020) and the closed forms used by training and guidance.

Notation of the paper: ``alpha_bar_t`` is the cumulative product of ``1 - beta``;
``x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps`` (forward process, :meth:`q_sample`) and
``x0_hat = x_t / sqrt(alpha_bar_t) - sqrt((1 - alpha_bar_t) / alpha_bar_t) eps_theta`` (Eq. loss_uv,
:meth:`x0_from_eps`). Betas come from diffusers' ``DDPMScheduler`` so that training, the DDPM sampler
and the DDIM sampler share one definition.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import torch

from dmap._settings import Choice

__all__ = ["BetaSchedule", "ScheduleConfig", "NoiseSchedule"]


class BetaSchedule(Choice):
    """The betas of the forward process: linear (Ho et al.) or cosine (Nichol & Dhariwal)."""

    linear = "linear"
    cosine = "cosine"


_BETA_SCHEDULES = {BetaSchedule.linear: "linear", BetaSchedule.cosine: "squaredcos_cap_v2"}


@dataclass
class ScheduleConfig:
    """Noise schedule settings.

    Attributes:
        num_train_timesteps: Diffusion steps ``T`` (1000 in the paper).
        beta_schedule: ``"linear"`` (Ho et al.) or ``"cosine"`` (Nichol & Dhariwal).
        beta_start: First beta of the linear schedule.
        beta_end: Last beta of the linear schedule.
        clip_sample: Clip the samplers' ``x0_hat`` to ``[-clip_sample_range, clip_sample_range]``
            inside the scheduler step (diffusers' default, which the authors' code kept; the
            :class:`~dmap.diffusion.normaliser.UVNormaliser` fits its scale so that training data lie in
            ``[-1, 1]``). It keeps few-step sampling of a weak model bounded. Guidance always sees the
            unclipped ``x0_hat`` of Eq. loss_uv.
        clip_sample_range: See ``clip_sample``.
    """

    num_train_timesteps: int = 1000
    beta_schedule: BetaSchedule = BetaSchedule.linear
    beta_start: float = 1e-4
    beta_end: float = 0.02
    clip_sample: bool = True
    clip_sample_range: float = 1.0

    def __post_init__(self) -> None:
        try:
            self.beta_schedule = BetaSchedule(self.beta_schedule)
        except ValueError:
            raise ValueError(f"ScheduleConfig: beta_schedule {self.beta_schedule!r} not in "
                             f"{[b.value for b in BetaSchedule]}") from None
        if self.num_train_timesteps < 2:
            raise ValueError("ScheduleConfig: num_train_timesteps must be >= 2")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return dict(dataclasses.asdict(self), beta_schedule=self.beta_schedule.value)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ScheduleConfig":
        """Inverse of :meth:`to_dict`."""
        return cls(**data)

    def scheduler_kwargs(self) -> dict[str, Any]:
        """Keyword arguments shared by diffusers' DDPM and DDIM schedulers."""
        return dict(
            num_train_timesteps=self.num_train_timesteps,
            beta_schedule=_BETA_SCHEDULES[self.beta_schedule],
            beta_start=self.beta_start,
            beta_end=self.beta_end,
            clip_sample=self.clip_sample,
            clip_sample_range=self.clip_sample_range,
            prediction_type="epsilon",
        )


class NoiseSchedule:
    """Closed-form quantities of a DDPM schedule.

    Args:
        config: Schedule settings (default: 1000 linear steps).

    Attributes:
        config: The settings.
        alphas_cumprod: ``alpha_bar_t`` for ``t = 0 .. T-1``, ``(T,)`` float64 on the CPU.
    """

    def __init__(self, config: ScheduleConfig | None = None) -> None:
        from diffusers import DDPMScheduler  # lazy

        self.config = config or ScheduleConfig()
        scheduler = DDPMScheduler(**self.config.scheduler_kwargs())
        self.alphas_cumprod = scheduler.alphas_cumprod.to(torch.float64)

    @property
    def num_train_timesteps(self) -> int:
        """``T``."""
        return self.config.num_train_timesteps

    def make_scheduler(self, kind: Literal["ddpm", "ddim"], **overrides: Any):
        """A fresh diffusers scheduler on this schedule.

        Args:
            kind: ``"ddpm"`` (ancestral, ``DDPMScheduler``) or ``"ddim"`` (``DDIMScheduler``).
            **overrides: Extra scheduler arguments (e.g. ``timestep_spacing``).

        Returns:
            A ``DDPMScheduler`` or ``DDIMScheduler``.
        """
        from diffusers import DDIMScheduler, DDPMScheduler  # lazy

        kwargs = self.config.scheduler_kwargs() | overrides
        if kind == "ddpm":
            return DDPMScheduler(**kwargs)
        if kind == "ddim":
            return DDIMScheduler(**kwargs)
        raise ValueError(f"unknown scheduler kind {kind!r}; known: ['ddim', 'ddpm']")

    def alpha_bar(self, t: torch.Tensor | int, like: torch.Tensor | None = None) -> torch.Tensor:
        """``alpha_bar_t``.

        Args:
            t: Integer timestep(s), any shape ``S``.
            like: If given, the result takes its dtype and device and is shaped
                ``S + (1,) * (like.ndim - len(S))`` so it broadcasts against ``like``.

        Returns:
            ``alpha_bar_t`` of shape ``S`` (float64 on the CPU) or broadcastable to ``like``.
        """
        t = torch.as_tensor(t, dtype=torch.long).cpu()
        if t.numel() and (t.min() < 0 or t.max() >= self.num_train_timesteps):
            raise ValueError(f"timestep outside [0, {self.num_train_timesteps}): {t.tolist()}")
        ab = self.alphas_cumprod[t]
        if like is None:
            return ab
        ab = ab.to(device=like.device, dtype=like.dtype)
        return ab.reshape(ab.shape + (1,) * (like.ndim - ab.ndim))

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor | int, eps: torch.Tensor) -> torch.Tensor:
        """Forward process ``x_t = sqrt(alpha_bar_t) x_0 + sqrt(1 - alpha_bar_t) eps``.

        Args:
            x0: Clean samples ``(B, C, H, W)``.
            t: Timesteps ``(B,)`` or an int.
            eps: Standard normal noise, shaped like ``x0``.

        Returns:
            ``x_t`` shaped like ``x0``.
        """
        ab = self.alpha_bar(t, like=x0)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * eps

    def x0_from_eps(self, x_t: torch.Tensor, t: torch.Tensor | int, eps: torch.Tensor) -> torch.Tensor:
        """Eq. loss_uv: ``x0_hat = x_t / sqrt(alpha_bar_t) - sqrt((1 - alpha_bar_t)/alpha_bar_t) eps``.

        Args:
            x_t: Noisy samples ``(B, C, H, W)``.
            t: Timesteps ``(B,)`` or an int.
            eps: Predicted (or true) noise shaped like ``x_t``.

        Returns:
            ``x0_hat`` shaped like ``x_t``.
        """
        ab = self.alpha_bar(t, like=x_t)
        return (x_t - (1 - ab).sqrt() * eps) / ab.sqrt()

    def eps_from_x0(self, x_t: torch.Tensor, t: torch.Tensor | int, x0: torch.Tensor) -> torch.Tensor:
        """The noise that maps ``x0`` to ``x_t``: ``(x_t - sqrt(alpha_bar_t) x0) / sqrt(1 - alpha_bar_t)``.

        Args:
            x_t: Noisy samples ``(B, C, H, W)``.
            t: Timesteps ``(B,)`` or an int.
            x0: Clean samples shaped like ``x_t``.

        Returns:
            ``eps`` shaped like ``x_t``.
        """
        ab = self.alpha_bar(t, like=x_t)
        return (x_t - ab.sqrt() * x0) / (1 - ab).sqrt()
