"""The ``displacement_field`` garment refiner: ``dmap.refine`` (paper Sec. 4.3.3) as a stage.

The method and its settings live in the core (``dmap.refine``); this module is the adapter: the
config (the method's :class:`~dmap.refine.settings.GarmentRefinerSettings` plus the torch
threads), the factory and the registration. It is not a default: ``garment_refiner=none`` stays the
default until the refiner is measured with the learned networks (``docs/refinement.md``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dmap._settings import nested
from dmap.errors import ConfigError
from dmap.hookspecs import hookimpl
from dmap.refine.settings import GarmentRefinerSettings

__all__ = ["DisplacementFieldRefinerConfig", "DisplacementFieldRefiner"]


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
        try:
            super().__post_init__()
        except ConfigError as exc:
            raise ConfigError(f"garment_refiner.{exc}") from None
        if int(self.threads) < 0:
            raise ConfigError(f"garment_refiner.threads={self.threads} must be >= 0")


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


@hookimpl
def dmap_register_components(registry):
    registry.add("garment_refiner", "displacement_field", _make_refiner, DisplacementFieldRefinerConfig,
                 "neural displacement field, then free vertices; image and physics losses (Sec. 4.3.3)")
