"""The segmenter and normal-estimator steps of the photo front end, for the torch network and ONNX models.

The plugins of ``dmap_plugins.photo_models`` are thin adapters around these functions:

* :func:`segment_with_network`, :func:`segment_with_onnx`: an :class:`~dmap.types.ImageInput` (a
  photo of any size) -> :class:`~dmap.types.Segmentation`. The category is the input's when given
  (``ImageInput.category``, e.g. from the command line), else the model's;
* :func:`normals_with_network`, :func:`normals_with_onnx`: the framed input and its segmentation ->
  :class:`~dmap.types.NormalMaps` with N_F on the garment mask (0 elsewhere).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmap.errors import InputError
from dmap.types import CATEGORIES, ImageInput, NormalMaps, Segmentation


def _no_garment(who: str) -> InputError:
    return InputError(f"segmenter {who} found no garment in the image; check that it shows a person wearing a "
                      f"{', '.join(CATEGORIES)} (or give the category), or try segmenter=grabcut")


def segment_with_network(predictor: Any, inp: ImageInput, refine: bool = True) -> Segmentation:
    """The photo network's garment mask and category (see the module docstring).

    Args:
        predictor: a :class:`~dmap.photo.predict.PhotoPredictor`.
        inp: the input.
        refine: a second pass on the garment framed as in training (``dmap.photo.predict``).
    """
    from dmap.photo.predict import predict_image

    p = predict_image(predictor, inp.image, refine=refine)
    if not p.garment_mask.any():
        raise _no_garment("photo_net")
    category = inp.category or p.category
    score = float(p.garment_prob[p.garment_mask].mean() * p.category_probs[CATEGORIES.index(category)])
    return Segmentation(p.garment_mask, category, float(np.clip(score, 0.0, 1.0)))


def segment_with_onnx(model: Any, inp: ImageInput, threshold: float = 0.5) -> Segmentation:
    """An ONNX segmenter's garment mask (``dmap.photo.contracts.OnnxSegmenterModel``).

    The category is the input's, else the one with the highest score; the mask is where that
    category's garment probability exceeds ``threshold``.
    """
    masks, scores = model.garment_scores(inp.image)
    category = inp.category or CATEGORIES[int(np.argmax(scores))]
    prob = masks[CATEGORIES.index(category)]
    mask = prob > threshold
    if not mask.any():
        raise _no_garment(f"onnx ({model.path.name})")
    score = float(np.clip(prob[mask].mean() * scores[CATEGORIES.index(category)], 0.0, 1.0))
    return Segmentation(mask, category, score)


def normals_with_network(predictor: Any, inp: ImageInput, segmentation: Segmentation) -> NormalMaps:
    """N_F of the photo network, run on the garment framed as in training (the mask's box + 8 %)."""
    from dmap.photo.predict import garment_box, predict_framed

    mask = segmentation.garment_mask
    p = predict_framed(predictor, inp.image, garment_box(mask))
    return _normal_maps(p.normals, mask, "photo_net")


def normals_with_onnx(model: Any, inp: ImageInput, segmentation: Segmentation) -> NormalMaps:
    """N_F of an ONNX normal model (``dmap.photo.contracts.OnnxNormalModel``), kept on the garment mask."""
    return _normal_maps(model.normals(inp.image), segmentation.garment_mask, f"onnx ({model.path.name})")


def _normal_maps(normals: np.ndarray, mask: np.ndarray, who: str) -> NormalMaps:
    """N_F on ``mask``; a mask pixel without a normal (outside the model's view) faces the camera."""
    n = np.asarray(normals, np.float32).copy()
    valid = np.linalg.norm(n, axis=0) > 0.5
    if not (valid & mask).any():
        raise InputError(f"normal_estimator {who} gave no normal on the garment mask; check the model's output")
    n[:, mask & ~valid] = np.array([0.0, 0.0, 1.0], np.float32)[:, None]
    return NormalMaps((n * mask).astype(np.float32), mask.copy())
