"""Core choices that are not estimators: the pass-through refiners (``none``)."""

from __future__ import annotations

from dataclasses import dataclass

from dmap import hookimpl


@dataclass
class NoRefinerConfig:
    """Skip this refinement step (the paper's "w/o refinement" ablation)."""

    name: str = "none"


class NoBodyRefiner:
    """Returns the estimated body unchanged."""

    def refine(self, observations):
        return observations.body


class NoGarmentRefiner:
    """Returns the prior's garment unchanged."""

    def refine(self, garment, rest, observations, body):
        return garment


@hookimpl
def dmap_register_components(registry):
    registry.add("body_refiner", "none", lambda cfg: NoBodyRefiner(), NoRefinerConfig,
                 "no body refinement (ablation)")
    registry.add("garment_refiner", "none", lambda cfg: NoGarmentRefiner(), NoRefinerConfig,
                 "no garment refinement (ablation)")
