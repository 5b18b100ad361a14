"""Photo front end, learned: garment segmentation, front normals and 2D keypoints from an RGB photo, torch and ONNX (issue 21).

Thin adapters: configs, factories that load the photo network (``config.json`` +
``model.safetensors``, nothing unpickled) or an ONNX model checked against its contract
(``docs/photo_models.md``), and the registration. The steps are :mod:`dmap.photo.stages`; the
keypoints the body fit uses are :func:`dmap.photo.keypoints.estimate_keypoints` (no pipeline stage).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List

from dmap.hookspecs import hookimpl
from dmap.photo.contracts import ChannelOrder, NormalFrame, NormalRange
from dmap.photo.predict import DEFAULT_WEIGHTS


@dataclass
class PhotoNetSegmenterConfig:
    """Garment mask and category from the photo network trained on the synthetic renders.

    Attributes:
        weights: the network's folder (``builtin://weights/photo-v1``, a ``dmap-train task=photo`` run's
            ``best/`` or ``checkpoint/``).
        refine: look a second time at the garment framed as in training (for full-length photos).
        threads: ``torch.set_num_threads`` (0 keeps torch's default).
    """

    name: str = "photo_net"
    weights: str = DEFAULT_WEIGHTS
    refine: bool = True
    threads: int = 0


@dataclass
class OnnxSegmenterConfig:
    """Garment mask (and category) from an ONNX segmentation model meeting the segmenter contract.

    Attributes:
        model_path: the ``.onnx`` file (asset URI or path); empty: the photo network ``weights``
            exported to ONNX on first use (into ``~/.cache/dmap/onnx``, checked for parity).
        weights: the photo network exported when ``model_path`` is empty.
        classes: names of the channels of a label-map model's ``labels`` output (empty: its metadata
            ``dmap.labels``): a category name, ``garment`` or anything else (not the garment).
        threshold: garment probability above which a pixel is the garment.
        size: the square input size for a model whose graph leaves it free.
        threads: onnxruntime intra-op threads (0 = default).
    """

    name: str = "onnx"
    model_path: str = ""
    weights: str = DEFAULT_WEIGHTS
    classes: List[str] = field(default_factory=list)
    threshold: float = 0.5
    size: int = 128
    threads: int = 0


@dataclass
class PhotoNetNormalConfig:
    """Front normals N_F from the photo network, on the garment framed as in training.

    Attributes:
        weights: the network's folder.
        threads: ``torch.set_num_threads`` (0 keeps torch's default).
    """

    name: str = "photo_net"
    weights: str = DEFAULT_WEIGHTS
    threads: int = 0


@dataclass
class OnnxNormalConfig:
    """Front normals from an ONNX normal model meeting the normal contract (an exported foundation model).

    Attributes:
        model_path: the ``.onnx`` file; empty: the photo network ``weights`` exported on first use.
        weights: the photo network exported when ``model_path`` is empty.
        frame: the output's axes: ``camera`` (x right, y up, z towards the camera) or ``opencv``
            (x right, y down, z away from the camera).
        value_range: ``signed`` ([-1, 1]) or ``unsigned`` (``(n + 1) / 2`` in [0, 1]).
        channel_order: ``xyz`` or ``zyx``.
        size: the square input size for a model whose graph leaves it free.
        threads: onnxruntime intra-op threads (0 = default).
    """

    name: str = "onnx"
    model_path: str = ""
    weights: str = DEFAULT_WEIGHTS
    frame: NormalFrame = NormalFrame.camera
    value_range: NormalRange = NormalRange.signed
    channel_order: ChannelOrder = ChannelOrder.xyz
    size: int = 128
    threads: int = 0


def _predictor(cfg):
    from dmap.photo.predict import shared_predictor

    return shared_predictor(str(cfg.weights), int(cfg.threads))


def _onnx_path(cfg) -> str:
    from dmap.photo.export import onnx_from_photo_weights
    from dmap.photo.predict import resolve_asset_file

    return str(resolve_asset_file(cfg.model_path)) if cfg.model_path else str(onnx_from_photo_weights(cfg.weights))


class PhotoNetSegmenter:
    """Segmenter over :func:`dmap.photo.stages.segment_with_network`."""

    def __init__(self, cfg: PhotoNetSegmenterConfig) -> None:
        self.predictor = _predictor(cfg)
        self.refine = bool(cfg.refine)

    def segment(self, inp, ctx):
        from dmap.photo.stages import segment_with_network

        return segment_with_network(self.predictor, inp, self.refine)


class OnnxSegmenter:
    """Segmenter over :func:`dmap.photo.stages.segment_with_onnx`."""

    def __init__(self, cfg: OnnxSegmenterConfig) -> None:
        from dmap.photo.contracts import OnnxSegmenterModel

        self.model = OnnxSegmenterModel(_onnx_path(cfg), cfg.size, cfg.threads, tuple(cfg.classes))
        self.threshold = float(cfg.threshold)

    def segment(self, inp, ctx):
        from dmap.photo.stages import segment_with_onnx

        return segment_with_onnx(self.model, inp, self.threshold)


class PhotoNetNormalEstimator:
    """Normal estimator over :func:`dmap.photo.stages.normals_with_network`."""

    def __init__(self, cfg: PhotoNetNormalConfig) -> None:
        self.predictor = _predictor(cfg)

    def estimate(self, inp, segmentation, ctx):
        from dmap.photo.stages import normals_with_network

        return normals_with_network(self.predictor, inp, segmentation)


class OnnxNormalEstimator:
    """Normal estimator over :func:`dmap.photo.stages.normals_with_onnx`."""

    def __init__(self, cfg: OnnxNormalConfig) -> None:
        from dmap.photo.contracts import NormalEncoding, OnnxNormalModel

        encoding = NormalEncoding(NormalFrame(cfg.frame), NormalRange(cfg.value_range), ChannelOrder(cfg.channel_order))
        self.model = OnnxNormalModel(_onnx_path(cfg), encoding, cfg.size, cfg.threads)

    def estimate(self, inp, segmentation, ctx):
        from dmap.photo.stages import normals_with_onnx

        return normals_with_onnx(self.model, inp, segmentation)


@hookimpl
def dmap_register_components(registry):
    registry.add("segmenter", "photo_net", PhotoNetSegmenter, PhotoNetSegmenterConfig,
                 "photo network trained on the synthetic renders: garment mask and category, torch")
    registry.add("segmenter", "onnx", OnnxSegmenter, OnnxSegmenterConfig,
                 "ONNX segmentation model (class-label map or per-garment masks, docs/photo_models.md), onnxruntime")
    registry.add("normal_estimator", "photo_net", PhotoNetNormalEstimator, PhotoNetNormalConfig,
                 "photo network trained on the synthetic renders: N_F in the camera frame, torch")
    registry.add("normal_estimator", "onnx", OnnxNormalEstimator, OnnxNormalConfig,
                 "ONNX normal model (frame, value range, channel order configurable, docs/photo_models.md), onnxruntime")
