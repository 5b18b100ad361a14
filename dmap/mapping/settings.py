"""Inference settings of the image models (no torch import: plugin configs use them)."""

from __future__ import annotations

from dataclasses import dataclass, field

from dmap._settings import nested


@dataclass
class SamplingSettings:
    """How a diffusion image model is sampled (ignored by regression networks).

    Attributes:
        num_steps: DDIM steps.
        eta: DDIM stochasticity.
        seed: seed of the initial noise.
    """

    num_steps: int = 20
    eta: float = 0.0
    seed: int = 0


@dataclass
class MappingSettings:
    """Inference settings of the mapping model.

    Attributes:
        body_order: keep the predicted garment depth in front of the body (see the module docstring).
        body_gap: minimum distance (m) of the garment in front of the body where it is enforced.
        sampling: diffusion sampling settings.
    """

    body_order: bool = True
    body_gap: float = 0.0
    sampling: SamplingSettings = field(default_factory=SamplingSettings)

    def __post_init__(self) -> None:
        self.sampling = nested(SamplingSettings, self.sampling)
