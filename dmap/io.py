"""Reading inputs and writing reconstructions.

Inputs are an image file (PNG/JPEG, read with OpenCV), a synthetic sample (``.npz`` written by
``dmap-synth``) or a case folder (a garment mesh with no sewing pattern on an anny body,
``dmap.cases``, ``docs/cases.md``), given as a path or as an asset URI that a plugin resolves (the
shipped example is ``builtin://examples/synthetic_skirt.npz``). :func:`load_context` gives the input
in its run context, with a sample's or a case's ground truth beside it (for the oracle test doubles
and for metrics);
:func:`load_input` the input alone.
Outputs are written atomically: everything goes to a hidden sibling folder first and is moved into
place only when all files are complete, so a failed run leaves no partial result. The meshes and
maps are written here, the GLB scene, the sewing pattern and the summary image by ``dmap.output``
(``docs/outputs.md`` describes every file).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from dmap.errors import InputError
from dmap.types import ImageInput, Reconstruction, RunContext

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")

RUN_FORMAT_VERSION = 1
"""Version of a run folder's layout, written as ``format_version`` into ``summary.json`` and
``body.json``. Version 1 is the first with ``body.json``; a folder without the key comes from an
earlier dmap. Readers of run folders (``dmap.apps``) refuse other versions."""


def load_image(path: str | os.PathLike) -> np.ndarray:
    """Read a photo as ``(3, H, W)`` float32 RGB in [0, 1], with the checks of a photo
    (``dmap.frontend.images.read_image``, ``docs/photo.md``): grayscale copied into RGB, 16-bit
    divided by 65535, alpha composited over white, EXIF orientation applied, a huge photo reduced to
    2048 pixels on its longer side; a file that is no image and one smaller than 128 pixels are refused.

    Raises:
        InputError: the file is missing, not a readable image, too large to decode or too small.
    """
    from dmap.frontend.images import read_image

    return read_image(path).image


def load_input(path: str | os.PathLike, registry: Any = None) -> ImageInput:
    """Load an image or a synthetic sample as an :class:`~dmap.types.ImageInput` (without ground truth).

    Args and errors as :func:`load_context`.
    """
    return load_context(path, registry).input


def load_context(path: str | os.PathLike, registry: Any = None, seed: int = 0) -> RunContext:
    """Load an image, a synthetic sample or a case folder as a :class:`~dmap.types.RunContext`.

    Args:
        path: a file, a case folder (``dmap.cases``), or an asset URI that a plugin resolves
            (``builtin://examples/synthetic_skirt.npz`` is the shipped example;
            ``dmap.registry.resolve_asset``).
        registry: the registry whose plugins resolve an asset URI (default: the process-wide one).
        seed: the run's seed.

    Returns:
        The input; for a synthetic sample or a case with it as the ground truth.

    Raises:
        InputError: the file is missing, neither an image nor a synthetic sample, or a folder that is
            no case (or a bad one).
        ConfigError: no plugin provides the asset URI.
    """
    if "://" in str(path):
        from dmap.registry import resolve_asset

        path = resolve_asset(str(path), registry)
    p = Path(path)
    if p.is_dir():
        from dmap.cases import CASE_FILE, load_case

        if not (p / CASE_FILE).is_file():
            raise InputError(f"input folder {p} is not a case: it has no {CASE_FILE}; give input=<case folder "
                             "(docs/cases.md), sample .npz or image>")
        return load_case(p).to_context(seed)
    if p.suffix.lower() == ".npz":
        if not p.is_file():
            raise InputError(f"input sample {p} does not exist; give input=<sample .npz or image>")
        from dmap.synth.dataset import load_sample

        return load_sample(p).to_context(seed)
    if p.suffix.lower() in IMAGE_SUFFIXES:
        from dmap.frontend.images import load_photo

        return RunContext(load_photo(p), seed=seed)  # the photo checks of load_image, and how it was loaded
    raise InputError(
        f"input {p} is neither an image ({', '.join(IMAGE_SUFFIXES)}), a synthetic sample (.npz) nor a case folder"
    )


def _texture_uv(panel_uv: np.ndarray, panel_side: np.ndarray) -> np.ndarray:
    """Map panel (u, v) in [-1, 1]^2 to texture coordinates: front panel left half, back right half."""
    t = (panel_uv + 1.0) * 0.5
    u = t[:, 0] * 0.5 + np.where(panel_side > 0, 0.0, 0.5)
    return np.stack([u, t[:, 1]], axis=1).astype(np.float32)


def write_obj_with_pattern(path: Path, mesh: Any) -> None:
    """Write a garment mesh as OBJ with its pattern as texture coordinates.

    The vertex texture coordinates place the front panel in the left half of the texture square
    and the back panel in the right half, so the file opens in any modeller with its pattern.
    """
    from dmap._checks import to_numpy

    v = to_numpy(mesh.vertices).astype(np.float64)
    uv = _texture_uv(to_numpy(mesh.panel_uv), to_numpy(mesh.panel_side))
    faces = to_numpy(mesh.faces).astype(np.int64)
    vop = to_numpy(mesh.vertex_of_panel).astype(np.int64)
    lines = ["# dmap garment: v = welded 3D vertices (m), vt = pattern (front left, back right)"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    for f in faces:
        a, b, c = vop[f] + 1
        ta, tb, tc = f + 1
        lines.append(f"f {a}/{ta} {b}/{tb} {c}/{tc}")
    path.write_text("\n".join(lines) + "\n")


def _write_photo_overlay(result: Reconstruction, photo: Any, path: Path) -> None:
    """``overlay.png``: a photo input's reconstruction over the whole photo (nothing for other inputs)."""
    import cv2

    from dmap.frontend.overlay import reconstruction_overlay
    from dmap.frontend.types import PhotoInput

    if not isinstance(photo, PhotoInput) or result.observations.camera is None:
        return
    image = reconstruction_overlay(result, photo)
    if not cv2.imwrite(str(path), np.ascontiguousarray(image[..., ::-1])):
        raise OSError(f"could not write {path}")


def write_reconstruction(result: Reconstruction, out_dir: str | os.PathLike, config_yaml: str | None = None,
                         metrics: Mapping[str, float] | None = None, photo: Any = None) -> Path:
    """Write a reconstruction's files atomically into ``out_dir`` (``docs/outputs.md`` describes them).

    Files: ``garment.obj`` (final garment with its pattern as UVs), ``garment.glb`` (the same garment
    and the body, one glTF scene), ``garment_rest.obj`` (the final G_rest), ``pattern.json`` and
    ``pattern.svg`` (G_rest's sewing pattern, ``dmap.output.pattern``), ``body.ply``, ``body.json``
    (the body model's name and parameters, :func:`body_record`), ``maps.npz``
    (U~, M~, the prior's U^, the final rest garment's M and z), ``summary.png`` (input, observations,
    the reconstruction over them, the pattern), ``summary.json`` (category, timings and the
    ``metrics`` given) and ``config.yaml``. It writes what it is given and computes nothing but
    drawings: the metrics of a synthetic input come from ``dmap.evaluate.score``.

    Args:
        result: the reconstruction.
        out_dir: the folder (created; its files are replaced).
        config_yaml: the composed configuration, written as ``config.yaml`` when given.
        metrics: metric name -> value, written into ``summary.json`` when given.
        photo: the input when it was a photo (``dmap.frontend.types.PhotoInput``): ``overlay.png``,
            the reconstruction drawn over the whole photo (``dmap.frontend.overlay``), is added.
    """
    from dmap.output import write_outputs

    out = Path(out_dir)
    with atomic_folder(out) as tmp:
        _write_meshes_and_maps(result, tmp)
        write_outputs(result, tmp)
        (tmp / "summary.json").write_text(json.dumps(_summary(result, metrics), indent=2) + "\n")
        (tmp / "body.json").write_text(json.dumps(body_record(result.body), indent=2) + "\n")
        if photo is not None:
            _write_photo_overlay(result, photo, tmp / "overlay.png")
        if config_yaml is not None:
            (tmp / "config.yaml").write_text(config_yaml)
    return out


@contextmanager
def atomic_folder(out_dir: str | os.PathLike, replace: bool = False) -> Iterator[Path]:
    """Write a folder of outputs all or nothing.

    Yields a hidden sibling folder (``.<name>.partial-*``) to write into. When the block ends without
    an error its files move into ``out_dir``: beside the files already there (``replace=False``;
    same names are replaced) or instead of the whole folder (``replace=True``); a file in the way of
    the folder is removed. On an error nothing in ``out_dir`` changes. The hidden folder is removed
    either way, and the result has the user's usual permissions (not ``mkdtemp``'s private ones).
    """
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield tmp
        umask = os.umask(0o022)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)
        if out.is_dir() and not replace:
            for item in tmp.iterdir():
                os.replace(item, out / item.name)
        else:
            if out.is_dir():
                shutil.rmtree(out)
            elif out.exists():
                out.unlink()
            os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_meshes_and_maps(result: Reconstruction, folder: Path) -> None:
    """``garment.obj``, ``garment_rest.obj``, ``body.ply`` and ``maps.npz`` of ``result`` into ``folder``."""
    import trimesh

    from dmap._checks import to_numpy

    write_obj_with_pattern(folder / "garment.obj", result.garment.mesh)
    write_obj_with_pattern(folder / "garment_rest.obj", result.rest.mesh)
    body = result.body
    trimesh.Trimesh(to_numpy(body.vertices), to_numpy(body.faces), process=False).export(folder / "body.ply")
    obs = result.observations
    maps = {
        "partial_uv": to_numpy(obs.partial_uv.positions),
        "partial_mask": to_numpy(obs.partial_uv.mask),
        "panel_mask": to_numpy(result.rest.panel_mask),
        "latent": to_numpy(result.rest.latent),
    }
    if result.prior.posed.uv_map is not None:
        maps["uv_map"] = to_numpy(result.prior.posed.uv_map)
        maps["uv_mask"] = to_numpy(result.prior.posed.uv_mask)
    np.savez_compressed(folder / "maps.npz", **maps)


def _summary(result: Reconstruction, metrics: Mapping[str, float] | None) -> dict[str, Any]:
    """The content of ``summary.json``."""
    obs = result.observations
    summary: dict[str, Any] = {
        "format_version": RUN_FORMAT_VERSION,
        "input": obs.input.name,
        "category": obs.segmentation.category,
        "num_vertices": int(np.asarray(result.garment.mesh.vertices).shape[0]),
        "timings_s": {k: round(float(v), 4) for k, v in result.timings.items()},
    }
    if metrics is not None:
        summary["metrics"] = {k: float(v) for k, v in metrics.items()}
    return summary


def body_record(body: Any) -> dict[str, Any]:
    """The content of ``body.json``: ``format_version``, the body model's name (``model``) and its
    parameters (``params``, ``BodyEstimate.params`` with every array as a nested list), enough to
    rebuild the body with its model (for anny ``dmap.body.BodyModel.from_params``)."""
    params = {}
    for key, value in body.params.items():
        value = np.asarray(value)
        params[key] = value.item() if value.dtype.kind in "US" and value.ndim == 0 else value.tolist()
    return {"format_version": RUN_FORMAT_VERSION, "model": str(body.model), "params": params}
