"""The refiners as stages: ``garment_refiner=displacement_field`` (paper Sec. 4.3.3) and
``body_refiner=anny_fit`` (Sec. 4.3.4).

The methods and their settings live in the core (``dmap.refine``); this module is the adapter: the
configs (the method's :class:`~dmap.refine.settings.GarmentRefinerSettings` or
:class:`~dmap.refine.settings.BodyRefineSettings` plus the torch threads), the factories and the
registration. Neither is a default: ``none`` stays the default of both until they are measured
with the learned networks (``docs/refinement.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from dmap._settings import nested
from dmap.errors import ConfigError
from dmap.hookspecs import hookimpl
from dmap.refine.settings import BodyRefineSettings, GarmentRefinerSettings

__all__ = ["DisplacementFieldRefinerConfig", "DisplacementFieldRefiner", "AnnyFitRefinerConfig", "AnnyFitRefiner"]


def _check_stage_settings(stage: str, check: Callable[[], None], threads: int) -> None:
    """Run a method's settings check with the stage's name before the key of a one-line error."""
    try:
        check()
    except ConfigError as exc:
        raise ConfigError(f"{stage}.{exc}") from None
    if int(threads) < 0:
        raise ConfigError(f"{stage}.threads={threads} must be >= 0")


@dataclass
class DisplacementFieldRefinerConfig(GarmentRefinerSettings):
    """Settings of the garment refiner: those of the method (``dmap.refine.settings``: ``ndf``,
    ``vertices``, ``weights``, ``visibility_every``, ``visibility_tolerance``, ``sliver_angle``,
    ``max_step``, ``progress``, ``seed``) and these.

    Attributes:
        threads: torch CPU threads (0 = leave torch's setting).
    """

    name: str = "displacement_field"
    threads: int = 0

    def __post_init__(self) -> None:
        _check_stage_settings("garment_refiner", super().__post_init__, self.threads)


class DisplacementFieldRefiner:
    """Refines the posed garment with ``dmap.refine.garment.refine_garment``; G_rest is kept."""

    def __init__(self, config: DisplacementFieldRefinerConfig) -> None:
        self.config = config

    def refine(self, garment, observations, ctx):
        from dmap._torch import set_threads
        from dmap.refine.garment import refine_garment

        set_threads(self.config.threads)
        return refine_garment(garment, observations, self.config)


def _make_refiner(config: Any) -> DisplacementFieldRefiner:
    return DisplacementFieldRefiner(nested(DisplacementFieldRefinerConfig, config))


@dataclass
class AnnyFitRefinerConfig(BodyRefineSettings):
    """Settings of the body refiner: those of the method (``dmap.refine.settings``: ``weights``,
    ``iterations``, ``pose_lr``, ``shape_lr``, ``translation_lr``, ``order_margin``,
    ``clothed_fraction``, ``min_thickness``, ``visibility_every``, ``hidden_tolerance``, ``max_step``,
    ``progress``) and these.

    Attributes:
        threads: torch CPU threads (0 = leave torch's setting).
    """

    name: str = "anny_fit"
    threads: int = 0

    def __post_init__(self) -> None:
        _check_stage_settings("body_refiner", super().__post_init__, self.threads)


class AnnyFitRefiner:
    """Refines the anny body estimate with ``dmap.refine.body.refine_body`` (S and D^b re-rendered)."""

    def __init__(self, config: AnnyFitRefinerConfig) -> None:
        self.config = config

    def refine(self, observations, ctx):
        from dmap._torch import set_threads
        from dmap.refine.body import refine_body

        set_threads(self.config.threads)
        return refine_body(observations, self.config).body


def _make_body_refiner(config: Any) -> AnnyFitRefiner:
    return AnnyFitRefiner(nested(AnnyFitRefinerConfig, config))


@hookimpl
def dmap_register_components(registry):
    registry.add("garment_refiner", "displacement_field", _make_refiner, DisplacementFieldRefinerConfig,
                 "neural displacement field, then free vertices; image and physics losses (Sec. 4.3.3)")
    registry.add("body_refiner", "anny_fit", _make_body_refiner, AnnyFitRefinerConfig,
                 "anny pose and shape against the garment masks and depths and the 2D keypoints (Sec. 4.3.4)")
