"""Export every network of a weight bundle to ONNX, each with its parity against torch.

An image-model bundle (``<bundle>/back_normals``, ``<bundle>/mapping``: checkpoint folders) gives
``back_normals.onnx`` and ``mapping.onnx``; a DISP bundle gives ``uv_prior.onnx``,
``isp_pattern.onnx`` and ``isp_atlas.onnx`` (:mod:`dmap.export.disp`). ``export.json`` beside them
records, per file, the stage, the parity (max absolute difference torch vs onnxruntime on the same
random inputs) and its sha256; an export into a folder that has one adds its entries to it. A file
whose parity is above the tolerance is removed and reported.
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
        image_models: an image-model bundle (asset URI or folder).
        disp: a DISP bundle (asset URI or folder). With neither given, both shipped bundles
            (:data:`SHIPPED`) are exported; with one given, only that one.
        out_dir: where the ONNX files go (default: beside the checkpoints, in each bundle's folder).
        tolerance: largest accepted parity error.
    """

    image_models: str = ""
    disp: str = ""
    out_dir: str = ""
    tolerance: float = 1e-4


SHIPPED = {"image_models": "builtin://weights/mapping-v5", "disp": "builtin://weights/disp-v4"}
"""What ``dmap-export`` exports when it is given no bundle."""


def write_record(out: Path, record: dict) -> Path:
    """Write ``record`` into ``out/export.json``, keeping the entries of other files already there
    whose file still exists."""
    path = out / "export.json"
    try:
        old = json.loads(path.read_text()) if path.is_file() else {}
    except ValueError:  # a damaged record is replaced
        old = {}
    kept = {k: v for k, v in old.items() if (out / k).is_file()} if isinstance(old, dict) else {}
    path.write_text(json.dumps({**kept, **record}, indent=2))
    return path


def export(settings: ExportSettings, log: Callable[[str], None] = print) -> dict:
    """Export the bundles ``settings`` names (or the shipped ones, see :class:`ExportSettings`).

    Returns:
        ``{"image_models": record, "disp": record}`` of the bundles exported (each record as
        written to its ``export.json``).
    """
    from dmap.export.disp import export_disp_bundle

    given = {k: getattr(settings, k) for k in SHIPPED if getattr(settings, k)} or SHIPPED
    run = {"image_models": export_image_bundle, "disp": export_disp_bundle}
    return {key: run[key](bundle, settings.out_dir or None, settings.tolerance, log) for key, bundle in given.items()}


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
    write_record(out, record)
    return record
