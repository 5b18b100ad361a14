"""The photo network as an ONNX file that meets both photo contracts (``dmap.photo.contracts``).

Input ``image`` float32 ``(B, 3, 128, 128)`` RGB in [0, 1]; outputs ``labels`` ``(B, 3, H, W)``
(logits of background, body, garment; metadata ``dmap.labels``), ``category`` ``(B, 4)`` logits,
``normals`` ``(B, 3, H, W)`` (unnormalised, dmap's camera frame, signed), ``heatmaps``
``(B, J, H/2, W/2)`` and ``in_image`` ``(B, J)``. So ``segmenter=onnx`` and ``normal_estimator=onnx``
run the shipped network through onnxruntime, and the file shows what a user's own export looks like.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

OUTPUTS = ("labels", "category", "normals", "heatmaps", "in_image")


class _Outputs(nn.Module):
    def __init__(self, net: Any) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor):
        out = self.net(image)
        return tuple(out[k] for k in OUTPUTS)


def export_photo_net(net: Any, path: str | Path, size: int = 128) -> Path:
    """Write ``net`` (a :class:`~dmap.photo.network.PhotoNet`, eval mode) as ONNX with its metadata."""
    from dmap.export.image import write_onnx
    from dmap.photo.data import LABELS

    net = net.eval().float()
    meta = getattr(net, "metadata", {}) or {}
    props = {"dmap.stage": "photo", "dmap.labels": json.dumps(list(LABELS)), "dmap.normal_frame": "camera",
             "dmap.keypoint_names": json.dumps(meta.get("keypoint_names", []))}
    feeds = {"image": torch.rand(1, 3, size, size, generator=torch.Generator().manual_seed(0))}
    return write_onnx(_Outputs(net), feeds, path, OUTPUTS, props)


def photo_parity(net: Any, path: str | Path, size: int = 128) -> float:
    """Largest absolute difference of the outputs between torch and onnxruntime on random images."""
    from dmap.onnx import OnnxContract, TensorSpec, load_session

    session = load_session(path, OnnxContract("photo", (TensorSpec("image", "float32", ("B", 3, "H", "W")),), ()))
    x = torch.rand(2, 3, size, size, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        ref = net.eval()(x)
    got = session.run(list(OUTPUTS), {"image": x.numpy()})
    return float(max(np.abs(g - ref[k].numpy()).max() for g, k in zip(got, OUTPUTS)))


def onnx_from_photo_weights(weights: str) -> Path:
    """The ONNX form of a photo checkpoint folder, exported into dmap's ONNX cache on first use
    (named by the weights' sha256, checked for parity with torch within 1e-4)."""
    from dmap.disp.bundle import sha256_of
    from dmap.export.image import keep_within
    from dmap.mapping.checkpoint import onnx_cache_dir
    from dmap.photo.network import WEIGHTS_FILE, load_photo_net
    from dmap.photo.predict import resolve_folder

    folder = Path(resolve_folder(weights))
    path = onnx_cache_dir() / f"photo-{sha256_of(folder / WEIGHTS_FILE)[:16]}.onnx"
    if not path.is_file():
        net = load_photo_net(folder)
        export_photo_net(net, path, int(net.metadata.get("image_size", 128)))
        keep_within(path, photo_parity(net, path, int(net.metadata.get("image_size", 128))), "photo", 1e-4)
    return path


class OnnxPhotoPredictor:
    """The exported photo network run by onnxruntime, with :class:`~dmap.photo.predict.PhotoPredictor`'s
    ``predict_batch`` (the same decoding), e.g. to measure the ONNX file with ``dmap.photo.evaluate``."""

    def __init__(self, path: str | Path, threads: int = 0) -> None:
        from dmap.onnx import OnnxContract, TensorSpec, load_session, model_metadata

        image = TensorSpec("image", "float32", ("B", 3, "H", "W"))
        self.session = load_session(path, OnnxContract("photo", (image,), ()), threads)
        self.image_size = int(self.session.get_inputs()[0].shape[2])
        self.keypoint_names = tuple(json.loads(model_metadata(self.session).get("dmap.keypoint_names", "[]")))

    def predict_batch(self, images: np.ndarray) -> Any:
        from dmap.photo.predict import decode_outputs

        got = self.session.run(list(OUTPUTS), {"image": np.ascontiguousarray(images, np.float32)})
        return decode_outputs({k: torch.from_numpy(v) for k, v in zip(OUTPUTS, got)}, images.shape[-2:])
