"""ONNX segmenters and normal models for photos: their contracts, their checks and how dmap runs them.

Both take the image the same way: input ``image`` float32 ``(B, 3, H, W)``, RGB (not BGR) in [0, 1],
no mean/std normalisation (put your model's own normalisation inside the graph). ``H`` and ``W`` may
be fixed in the graph (dmap letterboxes the image to that size and maps the results back) or free
(dmap feeds the image at 128 x 128 letterboxed, or at ``size``).

**Segmenter**, one of two output forms (``docs/photo_models.md``):

* label map: output ``labels`` float32 ``(B, L, H, W)``, scores (logits or probabilities) of L
  classes; the class names come from the config (``classes``) or the model's metadata
  ``dmap.labels`` (a JSON list). A class named after a category of :data:`dmap.types.CATEGORIES`
  is that garment; a class named ``garment`` is the garment of the image-level category; any other
  name (``background``, ``body``, ``hair``, ...) is not the garment. Optional output ``category``
  float32 ``(B, 4)``: scores of the categories, for the ``garment`` class.
* per-garment masks: output ``masks`` float32 ``(B, 4, H, W)``, the probability in [0, 1] that a
  pixel belongs to the garment of each category, in :data:`dmap.types.CATEGORIES` order.

**Normal model**: output ``normals`` float32 ``(B, 3, H, W)``; ``frame`` says its axes
(``camera``: x right, y up, z towards the camera, dmap's own; ``opencv``: x right, y down, z away
from the camera, converted by negating y and z), ``value_range`` its encoding (``signed``: [-1, 1];
``unsigned``: ``(n + 1) / 2`` in [0, 1], as normal maps saved as images) and ``channel_order``
whether the channels are ``xyz`` or ``zyx`` (``bgr`` images of normal maps). dmap renormalises.

A model that does not meet its contract is refused when the stage is built, with one line naming the
file, the tensor and the mismatch (:func:`dmap.onnx.check_contract`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dmap._settings import Choice
from dmap.errors import ModelFileError
from dmap.onnx import OnnxContract, TensorSpec
from dmap.types import CATEGORIES

IMAGE = TensorSpec("image", "float32", ("B", 3, "H", "W"), "RGB in [0, 1], channel order R, G, B")
LABEL_MAP = OnnxContract("segmenter", (IMAGE,), (
    TensorSpec("labels", "float32", ("B", "L", "H", "W"), "class scores; names from classes or metadata dmap.labels"),))
GARMENT_MASKS = OnnxContract("segmenter", (IMAGE,), (
    TensorSpec("masks", "float32", ("B", len(CATEGORIES), "H", "W"), "per-category garment probability in [0, 1]"),))
NORMALS = OnnxContract("normal_estimator", (IMAGE,), (
    TensorSpec("normals", "float32", ("B", 3, "H", "W"), "front normals, frame/range/order as configured"),))
CATEGORY = TensorSpec("category", "float32", ("B", len(CATEGORIES)), "category scores (logits or probabilities)")
DEFAULT_SIZE = 128


class NormalFrame(Choice):
    """Axes of a normal model's output."""

    camera = "camera"
    opencv = "opencv"


class NormalRange(Choice):
    """Encoding of a normal model's output values."""

    signed = "signed"
    unsigned = "unsigned"


class ChannelOrder(Choice):
    """Order of a normal model's output channels."""

    xyz = "xyz"
    zyx = "zyx"


def _inputs_only(stage: str) -> OnnxContract:
    return OnnxContract(stage, (IMAGE,), ())


def _fixed_size(session: Any) -> tuple[int, int] | None:
    shape = session.get_inputs()[0].shape
    h, w = shape[2], shape[3]
    return (int(h), int(w)) if isinstance(h, int) and isinstance(w, int) else None


def _metadata(session: Any) -> dict[str, str]:
    from dmap.onnx import model_metadata

    return model_metadata(session)


class OnnxImageModel:
    """An ONNX image model opened with its input checked; subclasses check the outputs.

    Args:
        path: the ``.onnx`` file.
        stage: ``segmenter`` or ``normal_estimator`` (messages).
        size: the square size fed to a graph with a free ``H``, ``W``.
        threads: onnxruntime intra-op threads (0 = default).
    """

    def __init__(self, path: str | Path, stage: str, size: int = DEFAULT_SIZE, threads: int = 0) -> None:
        from dmap.onnx import load_session

        self.path = Path(path)
        self.session = load_session(self.path, _inputs_only(stage), threads)
        fixed = _fixed_size(self.session)
        self.size = fixed or (int(size), int(size))
        if min(self.size) < 8:
            raise ModelFileError(f"{stage} ONNX model {path}: input 'image' is {list(self.size)} pixels; "
                                 "the contract needs at least 8 x 8")

    def run(self, image: np.ndarray, contract: OnnxContract) -> tuple[list[np.ndarray], np.ndarray]:
        """Feed one ``(3, H, W)`` image letterboxed to the model's size.

        Returns:
            The outputs of ``contract`` (batch of 1, at the model's size) and the ``(3, 3)`` map from
            the image's pixels to the model's.
        """
        from dmap.onnx import run_session
        from dmap.photo.predict import letterbox

        x, to_model = letterbox(image, self.size)
        return run_session(self.session, contract, {"image": x[None]}), to_model


class OnnxSegmenterModel(OnnxImageModel):
    """A segmenter ONNX model in either output form (see the module docstring).

    Args:
        path, size, threads: as :class:`OnnxImageModel`.
        classes: names of the label map's classes (empty: the model's metadata ``dmap.labels``).
    """

    def __init__(self, path: str | Path, size: int = DEFAULT_SIZE, threads: int = 0,
                 classes: Sequence[str] = ()) -> None:
        from dmap.onnx import check_contract

        super().__init__(path, "segmenter", size, threads)
        outputs = {o.name for o in self.session.get_outputs()}
        if "labels" in outputs:
            self.contract = LABEL_MAP
        elif "masks" in outputs:
            self.contract = GARMENT_MASKS
        else:
            raise ModelFileError(f"segmenter ONNX model {path}: no output named 'labels' (class-label map) or "
                                 f"'masks' (per-garment masks); it has {', '.join(sorted(outputs)) or 'none'} "
                                 "(docs/photo_models.md)")
        check_contract(self.session, self.contract, path)
        self.has_category = self.contract is LABEL_MAP and "category" in outputs
        self.run_contract = self.contract
        if self.has_category:
            self.run_contract = OnnxContract("segmenter", (IMAGE,), (*self.contract.outputs, CATEGORY))
            check_contract(self.session, self.run_contract, path)
        self.classes: tuple[str, ...] = ()
        if self.contract is LABEL_MAP:
            self.classes = tuple(classes) or self._metadata_classes()
            declared = self.session.get_outputs()[[o.name for o in self.session.get_outputs()].index("labels")].shape[1]
            if isinstance(declared, int) and declared != len(self.classes):
                raise ModelFileError(f"segmenter ONNX model {path}: output 'labels' has {declared} classes but "
                                     f"{len(self.classes)} class names are given ({', '.join(self.classes)})")
            if not any(c in CATEGORIES or c == "garment" for c in self.classes):
                raise ModelFileError(f"segmenter ONNX model {path}: no class names a garment (classes "
                                     f"{', '.join(self.classes)}); name one 'garment' or a category of "
                                     f"{', '.join(CATEGORIES)} (segmenter.classes=[...])")
            if "garment" in self.classes and not self.has_category:
                raise ModelFileError(f"segmenter ONNX model {path}: class 'garment' needs an output 'category' "
                                     "(B, 4) to say which garment; or name the classes after the categories")

    def _metadata_classes(self) -> tuple[str, ...]:
        raw = _metadata(self.session).get("dmap.labels")
        try:
            names = json.loads(raw) if raw else None
        except json.JSONDecodeError:
            names = None
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise ModelFileError(f"segmenter ONNX model {self.path}: the class names of output 'labels' are unknown; "
                                 "give segmenter.classes=[background,...] or store them as metadata dmap.labels")
        return tuple(names)

    def garment_scores(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-category garment probability ``(4, H, W)`` and category scores ``(4,)``, in the image's pixels."""
        from dmap.photo.predict import from_model

        H, W = image.shape[1:]
        outs, to_model = self.run(image, self.run_contract)
        if self.contract is GARMENT_MASKS:
            masks = np.clip(outs[0][0].astype(np.float64), 0.0, 1.0)
            area = masks.reshape(len(CATEGORIES), -1).sum(axis=1)
            return from_model(masks.astype(np.float32), to_model, (H, W)), (area / max(area.sum(), 1e-9)).astype(np.float32)
        scores = _softmax(outs[0][0].astype(np.float64), axis=0)
        cat_scores = _softmax(outs[1][0].astype(np.float64), axis=0) if self.has_category else None
        masks = np.zeros((len(CATEGORIES),) + scores.shape[1:], np.float64)
        for k, name in enumerate(self.classes):
            if name in CATEGORIES:
                masks[CATEGORIES.index(name)] += scores[k]
            elif name == "garment" and cat_scores is not None:
                masks[int(np.argmax(cat_scores))] += scores[k]
        area = masks.reshape(len(CATEGORIES), -1).sum(axis=1)
        cat = cat_scores if cat_scores is not None else area / max(area.sum(), 1e-9)
        return from_model(masks.astype(np.float32), to_model, (H, W)), np.asarray(cat, np.float32)


def _softmax(scores: np.ndarray, axis: int) -> np.ndarray:
    """Scores as probabilities: kept when they already are (in [0, 1], summing to 1), else a softmax."""
    if scores.min() >= 0 and scores.max() <= 1 and np.allclose(scores.sum(axis=axis), 1, atol=1e-3):
        return scores
    e = np.exp(scores - scores.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


@dataclass(frozen=True)
class NormalEncoding:
    """How a normal model's output relates to dmap's N_F (see the module docstring)."""

    frame: NormalFrame = NormalFrame.camera
    value_range: NormalRange = NormalRange.signed
    channel_order: ChannelOrder = ChannelOrder.xyz

    def decode(self, raw: np.ndarray) -> np.ndarray:
        """``(3, H, W)`` model output -> unit normals in dmap's camera frame (0 where undefined)."""
        n = np.asarray(raw, np.float32)
        if self.channel_order == ChannelOrder.zyx:
            n = n[::-1]
        if self.value_range == NormalRange.unsigned:
            n = n * 2.0 - 1.0
        if self.frame == NormalFrame.opencv:
            n = n * np.array([1.0, -1.0, -1.0], np.float32)[:, None, None]
        norm = np.linalg.norm(n, axis=0, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 1e-6)


class OnnxNormalModel(OnnxImageModel):
    """A normal model meeting :data:`NORMALS`, decoded with a :class:`NormalEncoding`."""

    def __init__(self, path: str | Path, encoding: NormalEncoding, size: int = DEFAULT_SIZE, threads: int = 0) -> None:
        from dmap.onnx import check_contract

        super().__init__(path, "normal_estimator", size, threads)
        check_contract(self.session, NORMALS, path)
        self.encoding = encoding

    def normals(self, image: np.ndarray) -> np.ndarray:
        """``(3, H, W)`` unit N_F in dmap's camera frame, in the image's pixels."""
        from dmap.photo.predict import from_model

        H, W = image.shape[1:]
        outs, to_model = self.run(image, NORMALS)
        n = from_model(self.encoding.decode(outs[0][0]), to_model, (H, W))
        norm = np.linalg.norm(n, axis=0, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 1e-6)
