"""One ``typing.Protocol`` per stage of the reconstruction.

A plugin's factory returns an object that satisfies one of these protocols. The pipeline
(``dmap.pipeline``) only ever talks to these interfaces; it never imports a concrete plugin.
The stage names below are the keys of the registry and the Hydra config groups.

Every method takes the run context last (``ctx``, :class:`dmap.types.RunContext`: the input as given,
a synthetic sample's ground truth, the run's seed). A stage keeps no per-input state between calls:
what it needs of the input comes through its arguments and ``ctx``, so stages may serve several
inputs at once. The data passed in and returned are the NumPy types of :mod:`dmap.types`.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from dmap.types import (
    BodyEstimate,
    Framing,
    GarmentEstimate,
    ImageInput,
    MappingOutput,
    NormalMaps,
    Observations,
    RunContext,
    Segmentation,
)


@runtime_checkable
class Segmenter(Protocol):
    """Finds the target garment in the image and names its category."""

    def segment(self, inp: ImageInput, ctx: RunContext) -> Segmentation:
        """Return the garment mask ``(H, W)`` and category."""
        ...


@runtime_checkable
class Framer(Protocol):
    """Brings the person into the frame the networks take (between segmenter and normal estimator).

    The photo front end crops and scales the person into the networks' orthographic frame here
    (their image size, about a centimetre per pixel) and hands the later stages the framed image,
    mask and camera; ``Framing.to_source`` maps their results back onto the original image. On a
    synthetic sample, rendered in that frame already, the ``identity`` framer changes nothing.
    """

    def frame(self, inp: ImageInput, segmentation: Segmentation, ctx: RunContext) -> Framing:
        """Return the framed input and segmentation and the map back to the original pixels."""
        ...


@runtime_checkable
class NormalEstimator(Protocol):
    """Estimates the visible garment normals N_F."""

    def estimate(self, inp: ImageInput, segmentation: Segmentation, ctx: RunContext) -> NormalMaps:
        """Return front normals in the front camera frame (``back`` left ``None``), for the framed input."""
        ...


@runtime_checkable
class BodyEstimator(Protocol):
    """Estimates the body (shape and pose) and renders S_F, S_B, D_F^b, D_B^b."""

    def estimate(self, inp: ImageInput, segmentation: Segmentation, ctx: RunContext) -> BodyEstimate:
        """Return the body and its front/back part segmentation and depth renders, for the framed input."""
        ...


@runtime_checkable
class BackNormalModel(Protocol):
    """Predicts the back normals N_B from N_F, S and D^b (paper Sec. 4.1)."""

    def predict(self, normals: NormalMaps, body: BodyEstimate, category: str, ctx: RunContext) -> NormalMaps:
        """Return ``normals`` with ``back`` and ``back_mask`` filled in."""
        ...


@runtime_checkable
class MappingModel(Protocol):
    """Predicts C = (u, v, side) and garment depth D^g for both views (paper Sec. 4.2)."""

    def predict(self, normals: NormalMaps, body: BodyEstimate, category: str, ctx: RunContext) -> MappingOutput:
        """Return per-pixel pattern coordinates and garment depth, front and back."""
        ...


@runtime_checkable
class GarmentPrior(Protocol):
    """DISP: recovers the rest garment from M~ and completes the UV map from U~ (Sec. 4.3.1-2).

    It sees all the observations: U~ and M~ (``observations.partial_uv``), the category, the body
    (its depths say where it hides fabric), the camera and the garment masks of the views that were
    back-projected (``observations.silhouettes``: where the garment is not). A prior with weights
    may also expose ``uv_resolution``, the R of its bundle, which the pipeline then adopts.
    """

    def fit(self, observations: Observations, ctx: RunContext) -> GarmentEstimate:
        """Return the rest garment (z*, M, G_rest) and the posed garment G."""
        ...


@runtime_checkable
class BodyRefiner(Protocol):
    """Refines the body against the mask, joints and garment depth (paper Eq. bodyrefine)."""

    def refine(self, observations: Observations, ctx: RunContext) -> BodyEstimate:
        """Return the refined body (with re-rendered S and D^b)."""
        ...


@runtime_checkable
class GarmentRefiner(Protocol):
    """Refines the garment against the observations (paper Eq. postrefine)."""

    def refine(self, garment: GarmentEstimate, observations: Observations, ctx: RunContext) -> GarmentEstimate:
        """Return the refined garment: the posed one (same topology as its rest garment) and the rest
        garment, refitted or ``garment.rest`` unchanged. ``observations.body`` is the refined body."""
        ...


STAGE_PROTOCOLS: dict[str, type] = {
    "segmenter": Segmenter,
    "framer": Framer,
    "normal_estimator": NormalEstimator,
    "body_estimator": BodyEstimator,
    "back_normal_model": BackNormalModel,
    "mapping_model": MappingModel,
    "garment_prior": GarmentPrior,
    "body_refiner": BodyRefiner,
    "garment_refiner": GarmentRefiner,
}
"""Stage name -> protocol, in pipeline order."""
