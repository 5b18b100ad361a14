"""2D COCO keypoints (and the person silhouette) of a photo, for the body fit (issue 21).

There is no keypoint stage in the pipeline: the body estimator that fits anny to keypoints and a
silhouette calls :func:`estimate_keypoints` (or :func:`estimate_person` for both) itself.

Keypoints follow ``dmap.types.BodyEstimate.keypoints2d``: ``(K, 3)`` float32 rows
``(column, row, confidence)`` in the given image's pixels (``docs/conventions.md``: pixel ``(i, j)``
has its centre at ``(j + 0.5, i + 0.5)``, as COCO and the keypoint files of ``dmap.frontend``), K = 23 in the order of ``dmap.body.Body.keypoint_names`` (the 17 COCO
body points, then big toe, small toe and heel per foot). The confidence in [0, 1] is the heatmap
peak's mass times the probability that the keypoint lies in the image: keypoints outside the framed
garment's view (the head of a person photographed for a skirt) come with a low confidence and
are set to confidence 0 (unknown) by :func:`estimate_keypoints` below :data:`CONFIDENCE_THRESHOLD`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmap.errors import InputError
from dmap.photo.predict import DEFAULT_WEIGHTS

CONFIDENCE_THRESHOLD = 0.3
"""Below this confidence a keypoint is better left out of a fit."""


def _predictor(weights: str, threads: int) -> Any:
    from dmap.photo.predict import shared_predictor

    return shared_predictor(weights, threads)


def _check_image(image: Any) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 3 or a.shape[0] != 3 or a.dtype.kind != "f":
        raise InputError(f"keypoints: the image must be a (3, H, W) float RGB array in [0, 1], got "
                         f"{a.dtype} {tuple(a.shape)}")
    return a.astype(np.float32)


def estimate_person(image: np.ndarray, garment_mask: np.ndarray | None = None, weights: str = DEFAULT_WEIGHTS,
                    threads: int = 0) -> Any:
    """The photo network's results on one image: keypoints, person and garment masks, normals, category.

    Args:
        image: ``(3, H, W)`` float RGB in [0, 1], any size.
        garment_mask: ``(H, W)`` bool, the garment if known (e.g. the segmenter's): the network then
            looks at the garment framed as in training; without it the network finds the garment
            itself (a first pass on the whole image, a second on its garment).
        weights: the photo network (checkpoint folder or asset URI).
        threads: torch threads (0 keeps torch's default).

    Returns:
        :class:`dmap.photo.predict.ImagePrediction` (``keypoints``, ``person_mask``, ...).
    """
    from dmap.photo.predict import garment_box, predict_framed, predict_image

    img = _check_image(image)
    predictor = _predictor(str(weights), int(threads))
    if garment_mask is None:
        return predict_image(predictor, img, refine=True)
    mask = np.asarray(garment_mask, bool)
    if mask.shape != img.shape[1:]:
        raise InputError(f"keypoints: the garment mask is {mask.shape[0]}x{mask.shape[1]} but the image is "
                         f"{img.shape[1]}x{img.shape[2]}")
    box = garment_box(mask)
    if box is None:
        raise InputError("keypoints: the garment mask is empty; give the segmenter's mask or none")
    return predict_framed(predictor, img, box)


def estimate_keypoints(image: np.ndarray, garment_mask: np.ndarray | None = None,
                       weights: str = DEFAULT_WEIGHTS, threads: int = 0,
                       min_confidence: float = CONFIDENCE_THRESHOLD) -> np.ndarray:
    """``(K, 3)`` float32 keypoints ``(column, row, confidence)`` of the person in ``image``.

    See :func:`estimate_person` for the arguments; the rows follow ``dmap.body`` keypoint names. A
    keypoint whose confidence is below ``min_confidence`` gets confidence 0 ("unknown" in the keypoint
    convention of ``dmap.frontend.keypoints``), so a fit leaves it out.
    """
    kp = estimate_person(image, garment_mask, weights, threads).keypoints.copy()
    kp[kp[:, 2] < min_confidence, 2] = 0.0
    return kp


def keypoint_names(weights: str = DEFAULT_WEIGHTS) -> tuple[str, ...]:
    """The names of the rows of :func:`estimate_keypoints` (as recorded with the network)."""
    return _predictor(str(weights), 0).keypoint_names
