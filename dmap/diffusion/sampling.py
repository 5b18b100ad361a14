"""Reverse-diffusion samplers with an optional guidance callback.

The update rules are diffusers' ``DDPMScheduler.step`` (ancestral, Ho et al.) and
``DDIMScheduler.step`` (Song et al., ``eta`` interpolates between deterministic DDIM, 0, and DDPM-like
noise, 1). The loop is ours because manifold guidance (Eq. guided_loss) needs, at each step, the
network's ``eps`` *with its graph* and a correction of ``x_{t-1}``:

    x_{t-1} <- step(eps_theta(x_t, t), x_t) - guidance(x_t, t, eps, alpha_bar_t)

where the guidance callback returns ``rho * grad_{x_t} L`` (see :mod:`dmap.diffusion.guidance`).

The network is any :class:`~dmap.diffusion.denoiser.Denoiser` (torch or onnxruntime; a torch
``DenoiserModel`` is wrapped as :class:`~dmap.diffusion.denoiser.TorchDenoiser`); one that predicts
``x_0`` (``prediction == "x0"``) is turned into the noise its ``x_0`` implies,
``eps = (x_t - sqrt(ab_t) x_0) / sqrt(1 - ab_t)``, so every update rule and guidance sees noise.
Guidance that differentiates through the network (``requires_model_grad``, the exact mode) needs a
differentiable one; the Jacobian-free mode runs with any.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol, runtime_checkable

import torch

from dmap.diffusion.denoiser import Denoiser, as_denoiser
from dmap.diffusion.schedule import NoiseSchedule
from dmap.diffusion.settings import SamplerConfig, SamplerKind
from dmap.errors import ConfigError

__all__ = ["SamplerConfig", "Guidance", "sample", "predict_regression"]


@runtime_checkable
class Guidance(Protocol):
    """A guidance term for :func:`sample`.

    Attributes:
        requires_model_grad: If true, the sampler evaluates the network with autograd enabled and
            ``x_t.requires_grad``, so the callback can differentiate through ``eps_theta(x_t)``.
    """

    requires_model_grad: bool

    def __call__(self, x_t: torch.Tensor, t: int, eps: torch.Tensor,
                 alpha_bar_t: torch.Tensor) -> torch.Tensor:
        """Correction to subtract from ``x_{t-1}``.

        Args:
            x_t: Current sample ``(B, C, H, W)`` (a leaf requiring grad when ``requires_model_grad``).
            t: Current timestep.
            eps: Network prediction ``(B, C, H, W)`` (attached to ``x_t``'s graph when
                ``requires_model_grad``).
            alpha_bar_t: ``alpha_bar_t`` as a 0-d tensor of ``x_t``'s dtype and device.

        Returns:
            ``rho * grad_{x_t} L`` shaped like ``x_t`` (detached).
        """
        ...


def _eval_model(model: Denoiser, x: torch.Tensor, t: int, cond, category, with_grad: bool):
    if with_grad:
        x = x.detach().requires_grad_(True)
        with torch.enable_grad():
            eps = model(x, t, cond, category)
        return x, eps
    with torch.no_grad():
        return x, model(x, t, cond, category)


def sample(
    model: Denoiser | Any,
    shape: tuple[int, int, int, int] | None = None,
    *,
    schedule: NoiseSchedule | None = None,
    sampler: SamplerConfig | None = None,
    cond: torch.Tensor | None = None,
    category: torch.Tensor | int | None = None,
    guidance: Guidance | None = None,
    generator: torch.Generator | None = None,
    x_T: torch.Tensor | None = None,
    x_start: torch.Tensor | None = None,
    strength: float = 1.0,
    x0_constraint: Callable[[torch.Tensor], torch.Tensor] | None = None,
    progress: bool = False,
) -> torch.Tensor:
    """Draw samples ``x_0`` from ``model`` by reverse diffusion.

    Args:
        model: ``model(x_t, t, cond, category) -> eps`` (or ``x_0``, see the module docstring): a
            :class:`~dmap.diffusion.denoiser.Denoiser`,
            or a :class:`~dmap.diffusion.unet.DenoiserModel` (run as a ``TorchDenoiser``).
        shape: ``(B, C, H, W)`` of the sample; defaults to ``x_T.shape``, or to
            ``(cond.shape[0], model.in_channels, *cond.shape[2:])`` for a conditional model.
        schedule: The training noise schedule (default: 1000 linear steps).
        sampler: Sampler settings (default: :class:`~dmap.diffusion.settings.SamplerConfig`'s).
        cond: Conditions ``(B, Cc, H, W)`` concatenated with ``x_t`` by the model, or ``None``.
        category: Garment category, an int or a ``(B,)`` long tensor, for class-conditioned models.
        guidance: Optional guidance callback (see :class:`Guidance`); one that
            ``requires_model_grad`` needs a differentiable denoiser.
        generator: Random generator for the initial noise and the stochastic steps.
        x_T: Initial noise ``(B, C, H, W)``; drawn from ``generator`` when ``None``.
        x_start: A clean starting guess ``x_0`` ``(B, C, H, W)`` for partial reverse diffusion
            (SDEdit, Meng et al. 2022): it is noised to the first sampler timestep ``t0`` below
            ``strength * T`` with ``x_T`` as the noise, ``x_t0 = sqrt(ab) x_start + sqrt(1 - ab) x_T``,
            and only the sampler steps from ``t0`` down run. ``None``: start from pure noise.
        strength: Fraction of the schedule to run when ``x_start`` is given (1 = all of it, i.e.
            ``x_start`` barely matters; 0.3 = keep most of it). Ignored without ``x_start``.
        x0_constraint: Optional ``x_0 (B, C, H, W) -> x_0`` (e.g. a depth order): at every step the
            ``x_0`` that ``eps`` implies is constrained and the step taken with the ``eps`` of the
            constrained ``x_0``, so the remaining steps stay consistent with it.
        progress: Show a tqdm bar.

    Returns:
        The final sample ``x_0`` ``(B, C, H, W)``, detached, in the network's normalised space.

    Raises:
        ConfigError: guidance that differentiates through the network with a denoiser that is not
            differentiable (an ONNX model).
    """
    from tqdm.auto import tqdm

    schedule = schedule or NoiseSchedule()
    sampler = sampler or SamplerConfig()
    model = as_denoiser(model)
    device, dtype = model.device, model.dtype
    with_grad = guidance is not None and guidance.requires_model_grad
    if with_grad and not model.differentiable:
        raise ConfigError(f"exact guidance differentiates through the denoiser, and {type(model).__name__} is not "
                          "differentiable; use the Jacobian-free mode (guidance.mode=jacobian_free) or a torch model")
    if x_T is None:
        if shape is None:
            if cond is None:
                raise ValueError("sample: give shape, x_T or cond")
            shape = (cond.shape[0], model.in_channels, *cond.shape[2:])
        x_T = torch.randn(shape, generator=generator, device=generator.device if generator else device,
                          dtype=dtype)
    x = x_T.to(device=device, dtype=dtype)
    if cond is not None:
        cond = cond.to(device=device, dtype=dtype)

    scheduler = schedule.make_scheduler(sampler.kind.value, timestep_spacing=sampler.timestep_spacing.value)
    scheduler.set_timesteps(min(sampler.num_steps, schedule.num_train_timesteps))
    timesteps = scheduler.timesteps.tolist()
    if x_start is not None:
        if not 0.0 < float(strength) <= 1.0:
            raise ValueError(f"sample: strength must be in (0, 1], got {strength}")
        if tuple(x_start.shape) != tuple(x.shape):
            raise ValueError(f"sample: x_start {tuple(x_start.shape)} and x_T {tuple(x.shape)} differ in shape")
        limit = float(strength) * schedule.num_train_timesteps
        kept = [t for t in timesteps if t < limit] or timesteps[-1:]
        timesteps = kept
        ab0 = schedule.alpha_bar(timesteps[0]).to(device=device, dtype=dtype)
        x = ab0.sqrt() * x_start.to(device=device, dtype=dtype) + (1 - ab0).sqrt() * x
    step_kwargs = {"eta": sampler.eta} if sampler.kind == SamplerKind.ddim else {}
    predicts_x0 = _predicts_x0(model)
    for t in tqdm(timesteps, disable=not progress, desc=f"{sampler.kind.value} sampling", leave=False):
        x_t, out = _eval_model(model, x, t, cond, category, with_grad)
        if x0_constraint is not None:
            x0 = out if predicts_x0 else schedule.x0_from_eps(x_t.detach(), t, out)
            eps = schedule.eps_from_x0(x_t.detach(), t, x0_constraint(x0))
        else:
            eps = schedule.eps_from_x0(x_t, t, out) if predicts_x0 else out
        # diffusers draws the step noise on the generator's device: keep it there and move after.
        out = scheduler.step(eps.detach(), t, x_t.detach(), generator=generator, **step_kwargs)
        x_prev = out.prev_sample
        if guidance is not None:
            ab = schedule.alpha_bar(t).to(device=device, dtype=dtype)
            x_prev = x_prev - guidance(x_t, t, eps, ab)
        x = x_prev.detach()
    return x


def _predicts_x0(model: Any) -> bool:
    from dmap.diffusion.unet import PREDICTIONS

    prediction = getattr(model, "prediction", "epsilon")
    if prediction not in PREDICTIONS:
        raise ConfigError(f"the denoiser's prediction {prediction!r} is neither 'epsilon' nor 'x0'")
    return prediction == "x0"


@torch.no_grad()
def predict_regression(model: Denoiser | Any, cond: torch.Tensor,
                       category: torch.Tensor | int | None = None) -> torch.Tensor:
    """Single pass of a regression network (``in_channels == 0``): ``x_0 = f(cond)``.

    Args:
        model: A :class:`~dmap.diffusion.denoiser.Denoiser` (or a ``DenoiserModel`` trained with
            ``objective="regression"``).
        cond: Conditions ``(B, Cc, H, W)``.
        category: Garment category for class-conditioned models.

    Returns:
        Prediction ``(B, out_channels, H, W)``.
    """
    return as_denoiser(model)(None, 0, cond, category)
