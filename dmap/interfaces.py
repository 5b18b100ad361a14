"""One ``typing.Protocol`` per stage of the reconstruction.

A plugin's factory returns an object that satisfies one of these protocols. The pipeline
(``dmap.pipeline``) only ever talks to these interfaces; it never imports a concrete plugin.
The stage names below are the keys of the registry and the Hydra config groups.

Any stage may also define ``begin(inp: ImageInput) -> None``; the pipeline calls it on every stage
once per input before the first stage runs (for per-image state such as caches; the oracle test
doubles use it to find the sample's ground truth).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from dmap.types import (
    BodyEstimate,
    ImageInput,
    MappingOutput,
    NormalMaps,
    Observations,
    PartialUVMap,
    PosedGarment,
    PriorResult,
    RestGarment,
    Segmentation,
)


@runtime_checkable
class Segmenter(Protocol):
    """Finds the target garment in the image and names its category."""

    def segment(self, inp: ImageInput) -> Segmentation:
        """Return the garment mask ``(H, W)`` and category."""
        ...


@runtime_checkable
class NormalEstimator(Protocol):
    """Estimates the visible garment normals N_F."""

    def estimate(self, inp: ImageInput, segmentation: Segmentation) -> NormalMaps:
        """Return front normals in the front camera frame (``back`` left ``None``)."""
        ...


@runtime_checkable
class BodyEstimator(Protocol):
    """Estimates the body (shape and pose) and renders S_F, S_B, D_F^b, D_B^b."""

    def estimate(self, inp: ImageInput, segmentation: Segmentation) -> BodyEstimate:
        """Return the body and its front/back part segmentation and depth renders."""
        ...


@runtime_checkable
class BackNormalModel(Protocol):
    """Predicts the back normals N_B from N_F, S and D^b (paper Sec. 4.1)."""

    def predict(self, normals: NormalMaps, body: BodyEstimate, category: str) -> NormalMaps:
        """Return ``normals`` with ``back`` and ``back_mask`` filled in."""
        ...


@runtime_checkable
class MappingModel(Protocol):
    """Predicts C = (u, v, side) and garment depth D^g for both views (paper Sec. 4.2)."""

    def predict(self, normals: NormalMaps, body: BodyEstimate, category: str) -> MappingOutput:
        """Return per-pixel pattern coordinates and garment depth, front and back."""
        ...


@runtime_checkable
class GarmentPrior(Protocol):
    """DISP: recovers the rest garment from M~ and completes the UV map from U~ (Sec. 4.3.1-2)."""

    def fit(self, partial: PartialUVMap, category: str, body: BodyEstimate) -> PriorResult:
        """Return the rest garment (z*, M, G_rest) and the posed garment G."""
        ...


@runtime_checkable
class BodyRefiner(Protocol):
    """Refines the body against the mask, joints and garment depth (paper Eq. bodyrefine)."""

    def refine(self, observations: Observations) -> BodyEstimate:
        """Return the refined body (with re-rendered S and D^b)."""
        ...


@runtime_checkable
class GarmentRefiner(Protocol):
    """Refines the posed garment against the observations (paper Eq. postrefine)."""

    def refine(
        self,
        garment: PosedGarment,
        rest: RestGarment,
        observations: Observations,
        body: BodyEstimate,
    ) -> PosedGarment:
        """Return the refined garment (same topology)."""
        ...


STAGE_PROTOCOLS: dict[str, type] = {
    "segmenter": Segmenter,
    "normal_estimator": NormalEstimator,
    "body_estimator": BodyEstimator,
    "back_normal_model": BackNormalModel,
    "mapping_model": MappingModel,
    "garment_prior": GarmentPrior,
    "body_refiner": BodyRefiner,
    "garment_refiner": GarmentRefiner,
}
"""Stage name -> protocol, in pipeline order."""
