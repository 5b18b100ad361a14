"""Export every network of a weight bundle to ONNX, each with its parity against torch.

An image-model bundle (``<bundle>/back_normals``, ``<bundle>/mapping``: checkpoint folders) gives
``back_normals.onnx`` and ``mapping.onnx``. ``export.json`` beside them records, per file, the
stage, the parity (max absolute difference torch vs onnxruntime on the same random inputs) and its
sha256. A file whose parity is above the tolerance is removed and reported.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from dmap.errors import ModelFileError

IMAGE_MODELS = {"back_normals": "back_normal_model", "mapping": "mapping_model"}
"""Sub-folder of an image-model bundle -> stage."""


@dataclass
class ExportSettings:
    """``dmap-export`` settings.

    Attributes:
        image_models: an image-model bundle (asset URI or folder), or empty to skip.
        out_dir: where the ONNX files go (default: beside the checkpoints, in the bundle folder).
        tolerance: largest accepted parity error.
    """

    image_models: str = "builtin://weights/mapping-v1"
    out_dir: str = ""
    tolerance: float = 1e-4


def export_image_bundle(bundle: str, out_dir: str | Path | None = None, tolerance: float = 1e-4,
                        log: Callable[[str], None] = print) -> dict:
    """Export the networks of an image-model bundle (see the module docstring).

    Returns:
        ``{file name: {"stage", "parity", "sha256"}}`` (also written to ``export.json``).

    Raises:
        ModelFileError: the bundle holds no image model.
        NumericalError: a parity above ``tolerance``.
    """
    from dmap.diffusion.unet import load_denoiser
    from dmap.disp.bundle import sha256_of
    from dmap.export.image import export_checked
    from dmap.mapping.checkpoint import resolve_weights, weights_file

    root = resolve_weights(bundle)
    out = Path(out_dir) if out_dir else root
    record = {}
    for sub, stage in IMAGE_MODELS.items():
        folder = root / sub
        if not folder.is_dir():
            continue
        try:
            model, meta = load_denoiser(folder, weights_file=weights_file(folder).name)
        except (FileNotFoundError, ValueError) as exc:
            raise ModelFileError(f"{folder}: {exc}") from None
        path = out / f"{sub}.onnx"
        err = export_checked(model.float(), path, stage, {"dmap.source": str(folder), **{
            f"dmap.{k}": v for k, v in meta.items() if k in ("variant", "conditions", "targets")}}, tolerance)
        record[path.name] = {"stage": stage, "parity": err, "sha256": sha256_of(path)}
        log(f"{path}: parity {err:.2e}")
    if not record:
        raise ModelFileError(f"{root} holds no image model (expected {', '.join(IMAGE_MODELS)} folders)")
    (out / "export.json").write_text(json.dumps(record, indent=2))
    return record
