"""Core choices that are not estimators: the ``identity`` framer and the pass-through refiners (``none``)."""

from __future__ import annotations

from dataclasses import dataclass

from dmap import hookimpl


@dataclass
class IdentityFramerConfig:
    """Keep the image as it is (synthetic samples are rendered in the networks' frame already)."""

    name: str = "identity"


@dataclass
class NoRefinerConfig:
    """Skip this refinement step (the paper's "w/o refinement" ablation)."""

    name: str = "none"


class IdentityFramer:
    """Hands on the input and segmentation unchanged, with the identity map back to the image.

    The photo front end replaces it with a framer that crops and scales the person into the
    networks' orthographic frame and maps the results back (``dmap.interfaces.Framer``).
    """

    def frame(self, inp, segmentation, ctx):
        from dmap.types import Framing

        return Framing(inp, segmentation)


class NoBodyRefiner:
    """Returns the estimated body unchanged."""

    def refine(self, observations, ctx):
        return observations.body


class NoGarmentRefiner:
    """Returns the prior's garment (posed and rest) unchanged."""

    def refine(self, garment, observations, ctx):
        return garment


@hookimpl
def dmap_register_components(registry):
    registry.add("framer", "identity", lambda cfg: IdentityFramer(), IdentityFramerConfig,
                 "no framing: the image is in the networks' frame already (synthetic samples)")
    registry.add("body_refiner", "none", lambda cfg: NoBodyRefiner(), NoRefinerConfig,
                 "no body refinement (ablation)")
    registry.add("garment_refiner", "none", lambda cfg: NoGarmentRefiner(), NoRefinerConfig,
                 "no garment refinement (ablation)")
