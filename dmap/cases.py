"""Test cases that dmap's generator did not make: a garment mesh with no sewing pattern on an anny body.

A *case* is a folder (``docs/cases.md`` describes the format, version :data:`FORMAT_VERSION`)::

    <case>/case.json     format, version, category, view rotation, camera, garment/body file names
    <case>/garment.ply   the draped garment, the ground truth G (OBJ or PLY; metres, dmap's frame)
    <case>/body.json     the anny body it is draped on: {"resolution", "shape", "pose"}
    <case>/renders.npz   optional: observation renders that replace dmap's own

The observations the pipeline reads (garment mask, front normals N_F, body part segmentation S and
depth D^b, front and back, a shaded image) are rendered on load with :mod:`dmap.render`, as the
synthetic samples are, unless ``renders.npz`` gives them. A :class:`GarmentCase` behaves like a
``dmap.synth.dataset.SyntheticSample`` for the oracle estimators of front normals and body (the
paper's synthetic protocol), for the learned back normals and mapping, and for
``dmap.evaluate.score``; whatever needs the sewing pattern (the ground-truth mapping C, the true UV
map or rest garment) raises a one-line :class:`~dmap.errors.InputError`. A folder of cases is a
dataset (:class:`CaseDataset`, every case a test case: ``split=all``).

:func:`make_case` writes a case from a mesh and body parameters; :func:`case_from_sample` turns a
synthetic sample's draped garment into one (its pattern dropped).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from dmap.errors import InputError
from dmap.synth.dataset import ViewRotated
from dmap.types import CATEGORIES

FORMAT_NAME = "dmap-case"
"""The ``format`` value of ``case.json``."""
FORMAT_VERSION = 1
"""The case format this dmap reads and writes."""
CASE_FILE = "case.json"
MESH_SUFFIXES = (".ply", ".obj")
"""Garment mesh files of the documented format (``make_case`` reads anything trimesh loads)."""
BODY_KEYS = ("resolution", "shape", "pose")
"""The keys of ``body.json`` (``dmap.body.Body.params``)."""
RENDER_KEYS = {"garment_mask": ("2HW", "bool"), "normals": ("23HW", "float"),
               "body_parts": ("2HW", "int"), "body_depth": ("2HW", "float"), "rgb": ("3HW", "float")}
"""Arrays ``renders.npz`` may hold (any subset), their layout (views first) and kind."""
DEFAULT_RESOLUTION = 128
DEFAULT_MARGIN = 0.08
"""The framing of ``dmap.synth.dataset.RenderSettings``: a case made without a camera is framed so."""
_MIN_EXTENT_M, _MAX_EXTENT_M = 0.05, 3.0


_REST_HINT = ("garment_prior=oracle reads it, and so do nearest_fill and isp_skinning with their default "
              "garment_prior.rest_from=oracle: give them rest_from=isp")


def _pattern_error(name: str, what: str, hint: str) -> InputError:
    return InputError(f"case {name} has no sewing pattern, so no {what} exists ({hint}); "
                      "a case runs with the learned mapping (mapping_model=onnx, the default) and a prior "
                      "that fits its own rest garment")


@dataclass(frozen=True)
class CaseGarment:
    """The ground-truth garment's topology (the part of ``dmap.synth.sewing.GarmentMesh`` a case has).

    Attributes:
        case: the case's name (for messages).
        mesh_faces: ``(F, 3)`` int64 faces into the garment vertices, counter-clockwise seen from
            outside.
        num_vertices: V.
    """

    case: str
    mesh_faces: np.ndarray
    num_vertices: int

    def _no_pattern(self) -> InputError:
        return _pattern_error(self.case, "panel layout", _REST_HINT)

    @property
    def panel_uv(self) -> np.ndarray:
        raise self._no_pattern()

    @property
    def faces(self) -> np.ndarray:
        raise self._no_pattern()

    @property
    def panel_side(self) -> np.ndarray:
        raise self._no_pattern()

    @property
    def vertex_of_panel(self) -> np.ndarray:
        raise self._no_pattern()


class CaseRenders(dict):
    """The observations under the names of ``SyntheticSample.renders``; the pattern coordinates
    ``coords_front``/``coords_back`` (and the garment depth D^g of the ground-truth mapping) raise."""

    case = "?"

    def __missing__(self, key: str) -> Any:
        if key.startswith("coords_") or key.startswith("garment_depth_"):
            raise _pattern_error(self.case, f"ground-truth mapping ({key})",
                                 "mapping_model=oracle and experiment=ground_truth_mapping read it")
        raise KeyError(key)


@dataclass
class GarmentCase(ViewRotated):
    """One case: a garment mesh on an anny body, seen by a camera, with no sewing pattern.

    Attributes:
        path: the case folder.
        name: the case's name (its folder's name unless ``case.json`` gives one); the input's name.
        category: garment category (``dmap.types.CATEGORIES``).
        index: the case's number within its category (``case.json``'s, else its order in the dataset).
        posed_vertices: ``(V, 3)`` float32 draped garment in the frame of the body as
            ``dmap.body`` builds it from ``body_params`` (before the view rotation).
        mesh_faces: ``(F, 3)`` int64 garment faces.
        body_params: ``{"resolution", "shape", "pose"}`` (``dmap.body.Body.params``).
        view_angle: rotation about the world y axis applied to body and garment (radians).
        camera_dict: the camera (``Camera.to_dict``), or ``None``: framed on load like a synthetic
            sample (``dmap.geometry.camera.frame_garment``, ``resolution``, ``margin``).
        resolution: image size when the camera is framed on load.
        appearance_seed: seed of the shaded image's colours, texture and lights.
        info: free-form provenance from ``case.json``.
        stored_renders: arrays of ``renders.npz`` that replace the rendered ones (:data:`RENDER_KEYS`).
    """

    path: Path
    name: str
    category: str
    index: int
    posed_vertices: np.ndarray
    mesh_faces: np.ndarray
    body_params: dict
    view_angle: float = 0.0
    camera_dict: dict | None = None
    resolution: int = DEFAULT_RESOLUTION
    margin: float = DEFAULT_MARGIN
    appearance_seed: int = 0
    info: dict = field(default_factory=dict)
    stored_renders: dict = field(default_factory=dict)

    # -- what a case has ------------------------------------------------------------------

    @cached_property
    def garment(self) -> CaseGarment:
        """The ground truth's topology (``mesh_faces``; the pattern's fields raise)."""
        return CaseGarment(self.name, self.mesh_faces, len(self.posed_vertices))

    @cached_property
    def body(self) -> Any:
        """The posed body (before the view rotation): ``dmap.body.Body``."""
        from dmap.body import BodyModel

        return BodyModel.from_params(self.body_params)

    @cached_property
    def camera(self) -> Any:
        from dmap.geometry.camera import camera_from_dict, frame_garment

        if self.camera_dict is None:
            return frame_garment(self.garment_vertices, self.resolution, self.resolution, margin=self.margin)
        try:
            return camera_from_dict(self.camera_dict)
        except (TypeError, ValueError, KeyError) as exc:
            raise InputError(f"case {self.name}: {CASE_FILE} has a bad camera ({exc}); give the output of "
                             "Camera.to_dict() or leave camera out to frame the garment") from None

    @cached_property
    def observations(self) -> Any:
        """All renders (``dmap.render.observations.Observations``), with ``renders.npz``'s arrays in
        place of the rendered ones."""
        from dmap.render.observations import render_observations

        v = self.garment_vertices
        f = self.mesh_faces
        obs = render_observations(
            self.camera, v, f, _planar_uv(self.posed_vertices, f), np.ones(len(f), np.int8),
            self.body_vertices, self.body_faces, self.body_part_ids, self._rotate(self.body.keypoints),
            rng=self.appearance_seed,
        )
        s = self.stored_renders
        changes = {"garment_mask": s.get("garment_mask"), "garment_normals": s.get("normals"),
                   "body_parts": s.get("body_parts"), "body_depth": s.get("body_depth"),
                   "body_mask": None if "body_parts" not in s else s["body_parts"] > 0,
                   "shaded_rgb": s.get("rgb")}
        changes = {k: val for k, val in changes.items() if val is not None}
        return replace(obs, **changes) if changes else obs

    @cached_property
    def renders(self) -> CaseRenders:
        """The observations under the names the oracle stages read (``SyntheticSample.renders``
        without the pattern coordinates)."""
        o = self.observations
        kp = None
        if o.keypoints2d is not None:
            kp = np.concatenate([o.keypoints2d, o.keypoints_visible[:, None].astype(np.float32)], 1).astype(np.float32)
        out = CaseRenders(rgb=o.shaded_rgb, keypoints2d=kp)
        out.case = self.name
        for i, view in enumerate(("front", "back")):
            out[f"garment_mask_{view}"] = o.garment_mask[i]
            out[f"normals_{view}"] = o.garment_normals[i]
            out[f"body_parts_{view}"] = o.body_parts[i]
            out[f"body_depth_{view}"] = o.body_depth[i]
        return out

    # -- what needs a pattern --------------------------------------------------------------

    def garment_mesh(self, vertices: np.ndarray) -> Any:
        raise _pattern_error(self.name, "pattern mesh", _REST_HINT)

    def uv_map(self, resolution: int | None = None, rest: bool = False, frame: str = "world") -> Any:
        raise _pattern_error(self.name, "ground-truth UV map U", _REST_HINT)

    @property
    def rest_vertices(self) -> np.ndarray:
        raise _pattern_error(self.name, "rest garment G_rest", _REST_HINT)

    @property
    def pattern(self) -> Any:
        raise _pattern_error(self.name, "pattern", "only synthetic samples carry one")

    # -- conversions -----------------------------------------------------------------------

    def to_input(self) -> Any:
        """The case as a pipeline input: its shaded image and camera (``dmap.types.ImageInput``)."""
        from dmap.types import ImageInput

        return ImageInput(image=self.renders["rgb"], camera=self.camera, name=self.name)

    def to_context(self, seed: int = 0) -> Any:
        """The case as a pipeline run: its input with the case as the ground truth beside it
        (``dmap.types.RunContext``), for the oracle estimators of N_F and the body, and scoring."""
        from dmap.types import RunContext

        return RunContext(self.to_input(), ground_truth=self, seed=seed)


def _planar_uv(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(F, 3, 2)`` texture coordinates of the shaded image: the front projection of the garment
    onto ``[-1, 1]^2`` (a case has no pattern for the print to follow)."""
    v = np.asarray(vertices, np.float64)[:, :2]
    lo, hi = v.min(0), v.max(0)
    uv = 2.0 * (v - lo) / np.maximum(hi - lo, 1e-6).max() - 1.0
    return uv[np.asarray(faces, np.int64)]


# -- reading ----------------------------------------------------------------------------------


def _read_manifest(folder: Path) -> dict:
    path = folder / CASE_FILE
    if not path.is_file():
        raise InputError(f"{folder} is not a case folder: it has no {CASE_FILE} (docs/cases.md)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read {path} as JSON ({type(exc).__name__}: {exc}); fix or remake the case") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise InputError(f"{path} is not a dmap case (its \"format\" is not {FORMAT_NAME!r}; docs/cases.md)")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise InputError(f"{path} has case format version {version!r}, this dmap reads {FORMAT_VERSION}; "
                         "remake it with dmap.cases.make_case or convert it (docs/cases.md)")
    category = manifest.get("category")
    if category not in CATEGORIES:
        raise InputError(f"{path}: category {category!r} is not one of {', '.join(CATEGORIES)}")
    return manifest


def check_body_params(params: Any, where: str) -> dict:
    """The body parameters as plain JSON values, checked: ``{"resolution", "shape", "pose"}``.

    Raises:
        InputError: another set of keys, a shape of other than 6 values in [0, 1], a pose of another
            size, an unknown resolution (one line, naming ``where``).
    """
    from dmap.body import POSE_BONES, RESOLUTIONS, SHAPE_NAMES

    expected = (f"expected {{\"resolution\": one of {'/'.join(RESOLUTIONS)}, \"shape\": {len(SHAPE_NAMES)} "
                f"anny phenotype values ({', '.join(SHAPE_NAMES)}), \"pose\": {len(POSE_BONES)} x 3 rotation "
                "vectors}, as dmap.body.Body.params() gives")
    if hasattr(params, "params") and callable(params.params):  # a dmap.body.Body
        params = params.params()
    if not isinstance(params, Mapping):
        raise InputError(f"{where}: the body parameters are a {type(params).__name__}, not a mapping; {expected}")
    keys = sorted(params)
    if keys != sorted(BODY_KEYS):
        extra = [k for k in keys if k not in BODY_KEYS]
        missing = [k for k in BODY_KEYS if k not in params]
        what = "; ".join(x for x in (f"unknown {extra}" if extra else "", f"missing {missing}" if missing else "") if x)
        raise InputError(f"{where}: body parameters have the wrong keys ({what}); {expected}")
    if params["resolution"] not in RESOLUTIONS:
        raise InputError(f"{where}: body resolution {params['resolution']!r} is not one of {', '.join(RESOLUTIONS)}")
    try:
        shape = np.asarray(params["shape"], np.float64)
        pose = np.asarray(params["pose"], np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: body shape and pose must be numbers; {expected}") from None
    if shape.shape != (len(SHAPE_NAMES),) or not np.isfinite(shape).all() or shape.min() < 0 or shape.max() > 1:
        raise InputError(f"{where}: body shape must be {len(SHAPE_NAMES)} values in [0, 1] "
                         f"({', '.join(SHAPE_NAMES)}), got shape {shape.shape}")
    if pose.shape != (len(POSE_BONES), 3) or not np.isfinite(pose).all():
        raise InputError(f"{where}: body pose must be {len(POSE_BONES)} x 3 finite rotation vectors "
                         f"(bones {', '.join(POSE_BONES[:3])}, ...), got shape {pose.shape}")
    return {"resolution": str(params["resolution"]), "shape": shape.astype(np.float32).tolist(),
            "pose": pose.astype(np.float32).tolist()}


def read_mesh(source: Any, where: str) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh as ``(V, 3)`` float32 vertices and ``(F, 3)`` int64 faces, checked.

    Args:
        source: a file trimesh reads (OBJ, PLY, GLB, OFF, STL, ...), a ``trimesh.Trimesh``, or a
            ``(vertices, faces)`` pair. Vertices that a file repeats for its UV or normal seams (one
            3D point written several times) are welded; vertex order is kept otherwise.
        where: what to name in a message.

    Raises:
        InputError: missing or unreadable file, no triangles, non-finite or out-of-range values, an
            extent that is not metres.
    """
    import trimesh

    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        if not path.is_file():
            raise InputError(f"{where}: garment mesh {path} does not exist")
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as exc:  # trimesh raises many kinds for a bad file
            raise InputError(f"{where}: cannot read {path} as a mesh ({type(exc).__name__}: {exc})") from None
        if not isinstance(mesh, trimesh.Trimesh):
            raise InputError(f"{where}: {path} holds no triangle mesh")
        mesh = _welded(mesh)
        vertices, faces = mesh.vertices, mesh.faces
    elif isinstance(source, trimesh.Trimesh):
        vertices, faces = source.vertices, source.faces
    else:
        try:
            vertices, faces = source
        except (TypeError, ValueError):
            raise InputError(f"{where}: give the garment as a mesh file, a trimesh.Trimesh or (vertices, faces), "
                             f"not a {type(source).__name__}") from None
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InputError(f"{where}: the garment mesh needs (V, 3) vertices and (F, 3) triangles, "
                         f"got {v.shape} and {f.shape}")
    if not np.isfinite(v).all():
        raise InputError(f"{where}: the garment mesh has NaN or infinite vertices")
    if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
        raise InputError(f"{where}: the garment mesh's faces index outside its {len(v)} vertices")
    extent = float((v.max(0) - v.min(0)).max())
    if not _MIN_EXTENT_M <= extent <= _MAX_EXTENT_M:
        raise InputError(f"{where}: the garment mesh spans {extent:.3g} units; it must be in metres "
                         f"({_MIN_EXTENT_M}-{_MAX_EXTENT_M} m, dmap's frame: docs/conventions.md)")
    return v.astype(np.float32), f.astype(np.int64)


def _welded(mesh: Any) -> Any:
    """The mesh with the exact repeats of a 3D point (a file's UV or normal seams) merged."""
    v = np.asarray(mesh.vertices)
    if len(np.unique(v, axis=0)) == len(v):
        return mesh
    mesh = mesh.copy()
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return mesh


def _read_body(folder: Path, manifest: dict, name: str) -> dict:
    path = folder / str(manifest.get("body", "body.json"))
    if not path.is_file():
        raise InputError(f"case {name}: body parameter file {path} does not exist")
    try:
        params = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"case {name}: cannot read {path} as JSON ({type(exc).__name__})") from None
    return check_body_params(params, f"case {name} ({path.name})")


def _read_renders(folder: Path, manifest: dict, name: str, shape: tuple[int, int]) -> dict:
    file = manifest.get("renders")
    if not file:
        return {}
    path = folder / str(file)
    if not path.is_file():
        raise InputError(f"case {name}: renders file {path} does not exist; remove \"renders\" from {CASE_FILE} "
                         "to render the observations on load")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except Exception as exc:
        raise InputError(f"case {name}: cannot read {path} ({type(exc).__name__}); write it with numpy.savez") from None
    unknown = sorted(set(arrays) - set(RENDER_KEYS))
    if unknown:
        raise InputError(f"case {name}: {path.name} has unknown arrays {unknown}; known: {', '.join(RENDER_KEYS)}")
    H, W = shape
    out = {}
    for key, value in arrays.items():
        layout, kind = RENDER_KEYS[key]
        want = tuple({"2": 2, "3": 3, "H": H, "W": W}[c] for c in layout)
        ok_kind = {"bool": value.dtype == bool, "int": np.issubdtype(value.dtype, np.integer),
                   "float": np.issubdtype(value.dtype, np.floating)}[kind]
        if value.shape != want or not ok_kind:
            raise InputError(f"case {name}: {path.name}[{key!r}] must be {kind} of shape {want} (the camera's "
                             f"image), got {value.dtype} {value.shape}")
        if kind == "float" and not np.isfinite(value).all():
            raise InputError(f"case {name}: {path.name}[{key!r}] has NaN or infinite values")
        out[key] = value.astype({"bool": bool, "int": np.int64, "float": np.float32}[kind])
    if "rgb" in out and (out["rgb"].min() < 0 or out["rgb"].max() > 1):
        raise InputError(f"case {name}: {path.name}['rgb'] must lie in [0, 1]")
    return out


def load_case(folder: str | os.PathLike, index: int | None = None) -> GarmentCase:
    """Read one case folder (``docs/cases.md``).

    Args:
        folder: the folder holding ``case.json``.
        index: the case's index when ``case.json`` gives none (default 0).

    Raises:
        InputError: no or unreadable ``case.json``, another format version, an unknown category, a
            missing or unreadable mesh, body parameters with wrong keys or values, a bad camera or
            renders file (one line each).
    """
    folder = Path(folder)
    manifest = _read_manifest(folder)
    name = str(manifest.get("name") or folder.name)
    mesh_file = folder / str(manifest.get("garment", "garment.ply"))
    if not mesh_file.is_file():
        raise InputError(f"case {name}: garment mesh {mesh_file} does not exist; a case needs its ground-truth "
                         f"mesh ({' or '.join(MESH_SUFFIXES)}, named by \"garment\" in {CASE_FILE})")
    vertices, faces = read_mesh(mesh_file, f"case {name}")
    body = _read_body(folder, manifest, name)
    try:
        view = float(manifest.get("view_angle", 0.0))
        resolution = int(manifest.get("resolution", DEFAULT_RESOLUTION))
        appearance_seed = int(manifest.get("appearance_seed", 0))
        idx = int(manifest["index"]) if manifest.get("index") is not None else int(index or 0)
    except (TypeError, ValueError) as exc:
        raise InputError(f"case {name}: {CASE_FILE} has a non-numeric value ({exc})") from None
    if not math.isfinite(view) or not 16 <= resolution <= 2048 or idx < 0:
        raise InputError(f"case {name}: {CASE_FILE} needs a finite view_angle (radians), resolution in "
                         "[16, 2048] and index >= 0")
    case = GarmentCase(path=folder, name=name, category=manifest["category"], index=idx,
                       posed_vertices=vertices, mesh_faces=faces, body_params=body, view_angle=view,
                       camera_dict=manifest.get("camera"), resolution=resolution,
                       appearance_seed=appearance_seed, info=dict(manifest.get("info") or {}))
    camera = case.camera  # a bad camera fails here, not in the middle of a run
    case.stored_renders = _read_renders(folder, manifest, name, (camera.height, camera.width))
    return case


def is_case(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a case folder (holds ``case.json``)."""
    return (Path(path) / CASE_FILE).is_file()


def is_case_dataset(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a folder of cases (a case itself, or any ``case.json`` below it)."""
    p = Path(path)
    return p.is_dir() and (is_case(p) or next(p.rglob(CASE_FILE), None) is not None)


class CaseDataset:
    """The cases under a folder (every ``case.json`` below it, or the folder itself if it is one).

    Every case is a test case (``split=all``). Listing reads only the ``case.json`` files; a case's
    mesh and body are read by ``ds[i]``, which raises :class:`~dmap.errors.InputError` for that case
    alone (an evaluator can count it and go on). A case whose ``case.json`` gives no ``index`` is
    numbered by its order among the cases of its category in path order.

    Args:
        root: the folder.
        categories: categories to include (default all).

    Attributes:
        items: ``(category, index, folder)`` per case, by category (``dmap.types.CATEGORIES``
            order), then index, as ``SyntheticDataset.items``.
        unreadable: ``(folder, message)`` of the cases whose ``case.json`` cannot be read (another
            format version, no JSON, an unknown category, a bad index); they are not in ``items``.

    Raises:
        InputError: the folder does not exist or holds no case, an unknown category, two cases with
            the same category and index.
    """

    def __init__(self, root: str | os.PathLike, categories: Sequence[str] | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"case folder {self.root} does not exist")
        for c in categories or ():
            if c not in CATEGORIES:
                raise InputError(f"unknown category {c!r}; expected one of {', '.join(CATEGORIES)}")
        folders = [self.root] if is_case(self.root) else sorted(p.parent for p in self.root.rglob(CASE_FILE))
        if not folders:
            raise InputError(f"{self.root} holds no case (no {CASE_FILE} in it or below it; docs/cases.md)")
        counts: dict[str, int] = {}
        seen: dict[tuple[str, int], Path] = {}
        self.unreadable: list[tuple[Path, str]] = []
        for folder in folders:
            try:
                manifest = _read_manifest(folder)
            except InputError as exc:
                self.unreadable.append((folder, str(exc)))
                continue
            cat = manifest["category"]
            position = counts.get(cat, 0)
            counts[cat] = position + 1
            index = manifest.get("index", position)
            if isinstance(index, bool) or not isinstance(index, int) or index < 0:
                self.unreadable.append((folder, f"{folder / CASE_FILE}: index {index!r} is not an integer >= 0"))
                continue
            if (cat, index) in seen:
                raise InputError(f"cases {seen[cat, index]} and {folder} are both {cat} number {index}; "
                                 f"give each a distinct \"index\" in {CASE_FILE}")
            seen[cat, index] = folder
        wanted = categories or CATEGORIES
        self.items: list[tuple[str, int, Path]] = sorted(
            ((c, i, f) for (c, i), f in seen.items() if c in wanted), key=lambda t: (CATEGORIES.index(t[0]), t[1]))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> GarmentCase:
        _, index, folder = self.items[i]
        return load_case(folder, index)

    def __iter__(self) -> Iterator[GarmentCase]:
        for i in range(len(self)):
            yield self[i]


def load_cases(folder: str | os.PathLike, categories: Sequence[str] | None = None) -> list[GarmentCase]:
    """Every case under ``folder`` (:class:`CaseDataset`), read; the first bad one raises."""
    return list(CaseDataset(folder, categories))


# -- writing ----------------------------------------------------------------------------------


def make_case(mesh: Any, body_params: Any, category: str, out_dir: str | os.PathLike, view_angle: float = 0.0, *,
              name: str | None = None, index: int | None = None, camera: Any = None,
              resolution: int = DEFAULT_RESOLUTION, appearance_seed: int = 0, info: Mapping | None = None,
              store_renders: bool = False, overwrite: bool = False) -> Path:
    """Write a case folder from a garment mesh and the anny body it is draped on.

    Args:
        mesh: the draped garment, the ground truth: a file trimesh reads (OBJ, PLY, GLB, ...), a
            ``trimesh.Trimesh`` or ``(vertices, faces)``; metres, in the frame of the body as
            ``dmap.body`` builds it from ``body_params`` (y up, facing +z, feet at y = 0), before
            the view rotation; faces counter-clockwise seen from outside.
        body_params: ``{"resolution", "shape", "pose"}`` (``dmap.body.Body.params()``, or the
            ``Body`` itself).
        category: one of ``dmap.types.CATEGORIES``.
        out_dir: the case folder to create.
        view_angle: rotation of body and garment about the world y axis (radians), as a synthetic
            sample's ``view_angle``.
        name: the case's name (default: the folder's name).
        index: its number within its category (default: its order in a dataset).
        camera: a ``dmap.geometry.camera`` camera; default: the garment framed as dmap-synth's
            samples are (``resolution`` pixels square, margin 0.08). It is stored in ``case.json``.
        resolution: image size of the default camera.
        appearance_seed: seed of the shaded image's appearance.
        info: provenance stored in ``case.json`` (JSON values).
        store_renders: also write dmap's renders into ``renders.npz`` (the case then keeps these
            images even if dmap's renderer changes).
        overwrite: replace an existing ``out_dir``.

    Returns:
        ``out_dir``; the files appear together (written into a hidden sibling folder and moved).

    Raises:
        InputError: an unknown category, a bad mesh or body, a garment that is not on the body,
            an existing ``out_dir`` without ``overwrite``.
    """
    import trimesh

    from dmap.geometry.camera import frame_garment

    out = Path(out_dir)
    where = f"make_case {out.name}"
    if category not in CATEGORIES:
        raise InputError(f"{where}: category {category!r} is not one of {', '.join(CATEGORIES)}")
    if out.exists() and not overwrite:
        raise InputError(f"{where}: {out} exists; choose another folder or pass overwrite=True")
    vertices, faces = read_mesh(mesh, where)
    tm = trimesh.Trimesh(vertices, faces, process=False)
    if not tm.is_winding_consistent:  # vertex normals (N_F) need one orientation across the garment
        trimesh.repair.fix_winding(tm)
        faces = np.asarray(tm.faces, np.int64)
    params = check_body_params(body_params, where)
    try:
        json.dumps(dict(info or {}))
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: info must hold JSON values only ({exc})") from None
    case = GarmentCase(path=out, name=name or out.name, category=category, index=index or 0,
                       posed_vertices=vertices, mesh_faces=faces, body_params=params, view_angle=float(view_angle),
                       resolution=resolution, appearance_seed=int(appearance_seed), info=dict(info or {}))
    _check_on_body(case, where)
    cam = camera if camera is not None else frame_garment(case.garment_vertices, resolution, resolution,
                                                          margin=DEFAULT_MARGIN)
    manifest = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "name": case.name, "category": category,
                "index": index, "garment": "garment.ply", "body": "body.json", "view_angle": float(view_angle),
                "camera": cam.to_dict(), "appearance_seed": int(appearance_seed), "info": dict(info or {})}
    if index is None:
        del manifest["index"]
    if not case.name or case.name == out.name:
        del manifest["name"]
    from dmap.io import atomic_folder

    with atomic_folder(out, replace=True) as tmp:
        tm.export(tmp / "garment.ply", encoding="binary")
        (tmp / "body.json").write_text(json.dumps(params) + "\n")
        if store_renders:
            case.camera_dict = cam.to_dict()
            o = case.observations
            np.savez_compressed(tmp / "renders.npz", garment_mask=o.garment_mask, normals=o.garment_normals,
                                body_parts=o.body_parts, body_depth=o.body_depth, rgb=o.shaded_rgb)
            manifest["renders"] = "renders.npz"
        (tmp / CASE_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
    return out


def _check_on_body(case: GarmentCase, where: str) -> None:
    """Refuse a garment whose centre lies outside the body's box grown by 20 cm (another frame or
    unit, or a garment not fitted to this body)."""
    body = np.asarray(case.body.vertices, np.float64)
    centre = np.asarray(case.posed_vertices, np.float64).mean(0)
    lo, hi = body.min(0) - 0.2, body.max(0) + 0.2
    if (centre < lo).any() or (centre > hi).any():
        raise InputError(f"{where}: the garment's centre {np.round(centre, 3).tolist()} m is not on the body "
                         f"(box {np.round(lo, 2).tolist()}..{np.round(hi, 2).tolist()} m); give the mesh in the "
                         "frame of dmap.body's body for these parameters (docs/conventions.md), in metres")


def case_from_sample(sample: Any, out_dir: str | os.PathLike, **kwargs: Any) -> Path:
    """Write a synthetic sample's draped garment as a case: its mesh, body, view, camera and
    appearance seed, without its sewing pattern (the same observations, a garment dmap cannot read
    a pattern from).

    Args:
        sample: a ``dmap.synth.dataset.SyntheticSample``.
        out_dir: the case folder.
        **kwargs: passed to :func:`make_case` (``store_renders``, ``overwrite``, ``name``, ...).
    """
    kwargs.setdefault("name", f"{sample.category}_{sample.index:06d}")
    kwargs.setdefault("index", sample.index)
    kwargs.setdefault("info", {"source": "dmap.synth sample", "seed": sample.seed,
                               "motion": sample.info.get("motion"), "frame_index": sample.info.get("frame_index")})
    return make_case((sample.posed_vertices, sample.garment.mesh_faces), sample.body_params, sample.category, out_dir,
                     sample.view_angle, camera=sample.camera, appearance_seed=sample.appearance_seed, **kwargs)


__all__ = ["CASE_FILE", "FORMAT_NAME", "FORMAT_VERSION", "CaseDataset", "CaseGarment", "GarmentCase",
           "case_from_sample", "check_body_params", "is_case", "is_case_dataset", "load_case", "load_cases",
           "make_case", "read_mesh"]
