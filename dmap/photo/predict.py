"""Run the photo network on images: NumPy in, NumPy out.

:class:`PhotoPredictor` wraps a trained :class:`~dmap.photo.network.PhotoNet` (torch) and returns,
for a batch of images at the network's size, :class:`PhotoOutputs`. :func:`predict_image` runs it on
one image of any size: the image is scaled (letterboxed) to the network's square input and the
results are mapped back. With ``refine=True`` a second pass looks again at a crop around the first
pass's garment, framed as the training renders are (``dmap.geometry.camera.frame_garment``: the
garment's bounding box plus a margin of 8 % of its larger side), which is what a full-length photo
needs; the framer of the photo front end makes that crop for the later stages.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dmap.errors import InputError
from dmap.types import CATEGORIES

DEFAULT_WEIGHTS = "builtin://weights/photo-v1/photo_net"
GARMENT_LABEL = 2
FRAME_MARGIN = 0.08
RECENT_RESULTS = 4
"""Results a predictor remembers by the exact bytes of its input batch: the normal estimator and the
keypoint function see the same framed image, and the network then runs once for both."""


@dataclass(frozen=True)
class PhotoOutputs:
    """The network's results for a batch of B images of size ``(H, W)``.

    Attributes:
        label_probs: ``(B, 3, H, W)`` float32, softmax over :data:`dmap.photo.data.LABELS`.
        normals: ``(B, 3, H, W)`` float32 unit normals N_F in the camera frame (x right, y up, z towards
            the camera); defined everywhere, meaningful on the person.
        keypoints: ``(B, J, 3)`` float32 COCO keypoints (column, row, confidence in [0, 1]) in the
            input's pixels, as ``dmap.types.BodyEstimate.keypoints2d``.
        category_probs: ``(B, 4)`` float32 over :data:`dmap.types.CATEGORIES`.
    """

    label_probs: np.ndarray
    normals: np.ndarray
    keypoints: np.ndarray
    category_probs: np.ndarray

    @property
    def garment_mask(self) -> np.ndarray:
        """``(B, H, W)`` bool, pixels whose most likely label is the garment."""
        return self.label_probs.argmax(axis=1) == GARMENT_LABEL

    @property
    def person_mask(self) -> np.ndarray:
        """``(B, H, W)`` bool, pixels of the body or the garment."""
        return self.label_probs.argmax(axis=1) > 0

    @property
    def categories(self) -> list[str]:
        return [CATEGORIES[int(i)] for i in self.category_probs.argmax(axis=1)]


class PhotoPredictor:
    """A trained photo network on the CPU (or ``device``), in eval mode.

    It remembers its last :data:`RECENT_RESULTS` results by the exact input bytes (a pure memo: the
    same input gives the same output), so stages that run it on the same framed image share one pass.

    Args:
        net: a :class:`~dmap.photo.network.PhotoNet`, or a checkpoint folder / asset URI to load one from.
        threads: ``torch.set_num_threads`` (0 keeps torch's default).
        device: torch device.
    """

    def __init__(self, net: Any = DEFAULT_WEIGHTS, threads: int = 0, device: str = "cpu") -> None:
        import torch

        from dmap.photo.network import load_photo_net

        if threads:
            torch.set_num_threads(int(threads))
        if isinstance(net, (str, bytes)) or hasattr(net, "__fspath__"):
            net = load_photo_net(resolve_folder(str(net)))
        self.net = net.to(device).eval()
        self.device = device
        meta = getattr(net, "metadata", {}) or {}
        self.image_size = int(meta.get("image_size", 128))
        self.keypoint_names: tuple[str, ...] = tuple(meta.get("keypoint_names", ()))
        self._recent: dict[str, PhotoOutputs] = {}

    def predict_batch(self, images: np.ndarray) -> PhotoOutputs:
        """Run on ``(B, 3, H, W)`` float images in [0, 1] (H, W divisible by 16)."""
        import torch

        x = np.asarray(images, np.float32)
        if x.ndim != 4 or x.shape[1] != 3 or x.shape[2] % 16 or x.shape[3] % 16:
            raise InputError(f"the photo network takes (B, 3, H, W) images with H, W divisible by 16, got {x.shape}")
        import hashlib

        key = hashlib.sha1(np.ascontiguousarray(x).tobytes()).hexdigest()
        if key in self._recent:  # the same framed image from another stage (normals, then keypoints)
            return self._recent[key]
        with torch.inference_mode():
            out = self.net(torch.from_numpy(x).to(self.device))
            result = decode_outputs({k: v.cpu() for k, v in out.items()}, x.shape[-2:])
        self._recent[key] = result
        while len(self._recent) > RECENT_RESULTS:
            self._recent.pop(next(iter(self._recent)))
        return result


def decode_outputs(out: dict[str, Any], size: tuple[int, int]) -> PhotoOutputs:
    """The network's raw outputs (torch tensors: ``labels``, ``normals``, ``heatmaps``, ``in_image``,
    ``category``) as :class:`PhotoOutputs` for images of ``size``."""
    import torch

    from dmap.photo.losses import decode_heatmaps

    labels = torch.softmax(out["labels"], dim=1)
    normals = torch.nn.functional.normalize(out["normals"], dim=1, eps=1e-6)
    kp = decode_heatmaps(out["heatmaps"], tuple(size))
    kp[..., 2] = kp[..., 2] * torch.sigmoid(out["in_image"])
    cat = torch.softmax(out["category"], dim=1)
    return PhotoOutputs(labels.numpy(), normals.numpy(), kp.numpy(), cat.numpy())


@functools.lru_cache(maxsize=4)
def shared_predictor(weights: str, threads: int = 0) -> PhotoPredictor:
    """One :class:`PhotoPredictor` per weights for the whole process (the stages and the keypoint
    function share it, and with it its memo of recent results)."""
    return PhotoPredictor(weights, threads=threads)


def resolve_folder(weights: str) -> str:
    """An asset URI (``builtin://weights/photo-v1``) or a path, as an existing local folder (one-line error)."""
    return str(_resolve(weights, "photo-network weights", "train it with dmap-train task=photo or give "
                        "weights=<checkpoint folder>", folder=True))


def resolve_asset_file(location: str) -> str:
    """An asset URI or a path, as an existing local file (one-line error)."""
    return str(_resolve(location, "ONNX model", "give model_path=<file.onnx>", folder=False))


def _resolve(location: str, what: str, hint: str, folder: bool) -> Path:
    from dmap.errors import ConfigError, ModelFileError
    from dmap.registry import resolve_asset

    try:
        path = Path(resolve_asset(location)) if "://" in location else Path(location)
    except ConfigError:
        raise ModelFileError(f"{what} {location} are not shipped with this install; {hint}") from None
    if not (path.is_dir() if folder else path.is_file()):
        raise ModelFileError(f"{what} {location} not found; {hint}")
    return path


# ------------------------------------------------------------------------------ one image, any size
def _square_map(box: tuple[float, float, float, float], size: int) -> np.ndarray:
    """``(3, 3)`` OpenCV map (pixel indices) from source pixels to the network's for the square ``box``
    ``(x0, y0, side, side)`` given in dmap's pixel coordinates (the image spans ``[0, W] x [0, H]``)."""
    x0, y0, side, _ = box
    s = size / side
    return np.array([[s, 0, -x0 * s + 0.5 * s - 0.5], [0, s, -y0 * s + 0.5 * s - 0.5], [0, 0, 1]], np.float64)


def letterbox(image: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Scale a ``(3, H, W)`` image into ``size = (h, w)``, centred, aspect kept, borders replicated.

    Returns:
        The ``(3, h, w)`` float32 image and the ``(3, 3)`` map from the image's pixel coordinates to it.
    """
    H, W = image.shape[1:]
    h, w = size
    s = min(h / H, w / W)
    to_model = np.array([[s, 0, 0.5 * s - 0.5 + (w - s * W) / 2], [0, s, 0.5 * s - 0.5 + (h - s * H) / 2], [0, 0, 1]])
    hwc = np.ascontiguousarray(np.asarray(image, np.float32).transpose(1, 2, 0))
    import cv2

    flags = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    out = cv2.warpAffine(hwc, to_model[:2], (w, h), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(out.reshape(h, w, -1).transpose(2, 0, 1)), to_model


def from_model(maps: np.ndarray, to_model: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(C, h, w)`` maps at a model's pixels back to the image's ``size = (H, W)`` (bilinear, 0 outside)."""
    import cv2

    H, W = size
    inv = np.linalg.inv(to_model)[:2]
    return np.stack([cv2.warpAffine(np.ascontiguousarray(m, np.float32), inv, (W, H), flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=0) for m in maps])


def garment_box(mask: np.ndarray, margin: float = FRAME_MARGIN) -> tuple[float, float, float, float] | None:
    """The square ``(x0, y0, side, side)`` around a mask's bounding box plus ``margin`` of its larger side."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return None
    x0, x1, y0, y1 = xs.min(), xs.max() + 1.0, ys.min(), ys.max() + 1.0
    side = max(x1 - x0, y1 - y0) * (1 + 2 * margin)
    return (float((x0 + x1 - side) / 2), float((y0 + y1 - side) / 2), float(side), float(side))


@dataclass(frozen=True)
class ImagePrediction:
    """The network's results for one image, in that image's pixels.

    Attributes:
        garment_mask: ``(H, W)`` bool.
        person_mask: ``(H, W)`` bool (body or garment).
        normals: ``(3, H, W)`` float32 unit N_F in the camera frame wherever the network looked
            (0 outside its crop); meaningful on the person.
        keypoints: ``(J, 3)`` float32 (column, row, confidence).
        category_probs: ``(4,)`` float32.
        garment_prob: ``(H, W)`` float32, the garment label's probability.
    """

    garment_mask: np.ndarray
    person_mask: np.ndarray
    normals: np.ndarray
    keypoints: np.ndarray
    category_probs: np.ndarray
    garment_prob: np.ndarray

    @property
    def category(self) -> str:
        return CATEGORIES[int(np.argmax(self.category_probs))]


def _one_pass(predictor: PhotoPredictor, image_hwc: np.ndarray, box: tuple[float, float, float, float]):
    """The network on the square ``box`` of the image, its results mapped back to the image's pixels."""
    import cv2

    from dmap.photo.data import map_points

    size = predictor.image_size
    to_net = _square_map(box, size)
    flags = cv2.INTER_AREA if to_net[0, 0] < 1 else cv2.INTER_LINEAR
    crop = cv2.warpAffine(image_hwc, to_net[:2], (size, size), flags=flags, borderMode=cv2.BORDER_REPLICATE)
    out = predictor.predict_batch(crop.reshape(size, size, -1).transpose(2, 0, 1)[None])
    hw = image_hwc.shape[:2]
    probs = from_model(out.label_probs[0], to_net, hw)
    normals = from_model(out.normals[0], to_net, hw)
    inside = from_model(np.ones((1, size, size), np.float32), to_net, hw)[0] > 0.5
    kp = out.keypoints[0].copy()
    kp[:, :2] = map_points(np.linalg.inv(to_net), kp[:, :2])
    return probs, normals, kp, out.category_probs[0], inside


def _assemble(probs: np.ndarray, normals: np.ndarray, kp: np.ndarray, cat: np.ndarray) -> ImagePrediction:
    labels = probs.argmax(axis=0)
    person = labels > 0
    norm = np.linalg.norm(normals, axis=0, keepdims=True)
    normals = np.divide(normals, norm, out=np.zeros_like(normals), where=norm > 1e-6)
    return ImagePrediction(labels == GARMENT_LABEL, person, normals.astype(np.float32), kp.astype(np.float32),
                           np.asarray(cat, np.float32), probs[GARMENT_LABEL].astype(np.float32))


def _hwc(image: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(image, np.float32).transpose(1, 2, 0))


def predict_framed(predictor: PhotoPredictor, image: np.ndarray, box: tuple[float, float, float, float]) -> ImagePrediction:
    """Run the network on the square ``box`` ``(x0, y0, side, side)`` of a ``(3, H, W)`` image; results
    in the image's pixels (background outside the box)."""
    probs, normals, kp, cat, inside = _one_pass(predictor, _hwc(image), box)
    probs[0][~inside] = 1.0
    return _assemble(probs, normals, kp, cat)


def predict_image(predictor: PhotoPredictor, image: np.ndarray, refine: bool = True) -> ImagePrediction:
    """Run the network on one ``(3, H, W)`` float image in [0, 1] of any size.

    Args:
        predictor: the network.
        image: the RGB image.
        refine: look a second time at the garment framed as in training (see the module docstring).

    Returns:
        The results in the image's pixels.
    """
    img = _hwc(image)
    H, W = img.shape[:2]
    side = float(max(H, W))
    box = ((W - side) / 2, (H - side) / 2, side, side)
    probs, normals, kp, cat, _ = _one_pass(predictor, img, box)
    if refine:
        framed = garment_box(probs.argmax(axis=0) == GARMENT_LABEL)
        if framed is not None and framed[2] < 0.9 * side:
            probs2, normals2, kp, cat, inside = _one_pass(predictor, img, framed)
            probs = np.where(inside[None], probs2, probs)
            normals = np.where(inside[None], normals2, normals)
    return _assemble(probs, normals, kp, cat)
