"""Synthetic samples: compact storage, rendering on load, and the dataset that lists them.

A sample file (``<root>/<category>/<index:06d>.npz``) stores only what cannot be recomputed:
the sewing pattern (JSON), the body parameters (anny shape and pose), the draped garment vertices
(posed, and rest = settled on the rest body) quantised to 0.05 mm in int16, the view angle, and
the seeds of the appearance. The garment topology is re-triangulated from the pattern and checked
against a stored checksum; the body is rebuilt with anny; every observation is rendered on load
(about 0.1 s). See ``docs/data.md``.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from dmap.errors import InputError
from dmap.geometry.frames import rotation_y
from dmap.types import CATEGORIES

FORMAT_VERSION = 1
QUANT_STEP = 5e-5
"""Metres per int16 step of the stored vertex positions (range +-1.64 m around the origin)."""


def quantise(vertices: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Quantise positions to int16 steps of :data:`QUANT_STEP` around ``origin``.

    Raises:
        InputError: a vertex is farther than the int16 range from ``origin``.
    """
    q = np.round((np.asarray(vertices, np.float64) - origin) / QUANT_STEP)
    if np.abs(q).max(initial=0) > 32767:
        raise InputError("garment vertices span more than 1.6 m from their centre; cannot store them")
    return q.astype(np.int16)


def dequantise(q: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quantise`: ``(V, 3)`` float32 metres."""
    return (q.astype(np.float64) * QUANT_STEP + origin).astype(np.float32)


def topology_checksum(panel_uv: np.ndarray, faces: np.ndarray, vertex_of_panel: np.ndarray) -> str:
    """Short checksum of a garment topology (detects a re-triangulation that differs)."""
    h = hashlib.sha1()
    h.update(np.round(np.asarray(panel_uv, np.float64), 5).astype(np.float32).tobytes())
    h.update(np.asarray(faces, np.int64).tobytes())
    h.update(np.asarray(vertex_of_panel, np.int64).tobytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class RenderSettings:
    """How a sample is rendered on load.

    Attributes:
        resolution: image height and width in pixels.
        margin: border around the garment's bounding box, as a fraction of its larger side.
        uv_resolution: R of the ground-truth UV maps.
    """

    resolution: int = 128
    margin: float = 0.08
    uv_resolution: int = 64


class ViewRotated:
    """What a ground-truth garment on a body seen at ``view_angle`` derives from its ``body`` and
    ``posed_vertices`` (both before the view rotation): the world-frame meshes. Shared by
    :class:`SyntheticSample` and ``dmap.cases.GarmentCase``."""

    @cached_property
    def _rotation(self) -> np.ndarray:
        return rotation_y(self.view_angle)

    def _rotate(self, v: np.ndarray) -> np.ndarray:
        return (np.asarray(v, np.float64) @ self._rotation.T).astype(np.float32)

    @property
    def body_vertices(self) -> np.ndarray:
        """``(Vb, 3)`` body vertices after the view rotation."""
        return self._rotate(self.body.vertices)

    @property
    def body_faces(self) -> np.ndarray:
        return np.asarray(self.body.faces, np.int64)

    @property
    def body_part_ids(self) -> np.ndarray:
        return np.asarray(self.body.part_ids, np.int64)

    @property
    def garment_vertices(self) -> np.ndarray:
        """``(V, 3)`` posed garment after the view rotation: the ground truth G."""
        return self._rotate(self.posed_vertices)


@dataclass
class SyntheticSample(ViewRotated):
    """One synthetic sample, as stored plus everything derived from it on demand.

    Attributes:
        category: garment category.
        index: index of the sample within its category.
        seed: the seed it was generated from.
        pattern_json: the sewing pattern (``dmap.synth.patterns.Pattern.to_json``).
        edge_length: target edge length (m) the pattern was triangulated with.
        body_params: ``{"resolution", "shape", "pose"}`` (``dmap.body.Body.params``).
        posed_vertices: ``(V, 3)`` float32 draped garment at the sample's frame (world, before
            the view rotation).
        rest_vertices: ``(V, 3)`` float32 garment settled on the rest (A-pose) body.
        view_angle: rotation about the world y axis applied to body and garment (radians).
        appearance_seed: seed of the shaded image's colours, texture and lights.
        info: provenance: motion kind, frame index, drape statistics, timings.
        render_settings: how observations are rendered.
    """

    category: str
    index: int
    seed: int
    pattern_json: str
    edge_length: float
    body_params: dict
    posed_vertices: np.ndarray
    rest_vertices: np.ndarray
    view_angle: float
    appearance_seed: int
    info: dict = field(default_factory=dict)
    render_settings: RenderSettings = field(default_factory=RenderSettings)
    topology_sha: str | None = None
    embedded_body: dict | None = None

    # -- derived, cached -------------------------------------------------------------------

    @cached_property
    def pattern(self) -> Any:
        from dmap.synth.patterns import Pattern

        return Pattern.from_json(self.pattern_json)

    @cached_property
    def garment(self) -> Any:
        """The sewn garment topology (``dmap.synth.sewing.GarmentMesh``)."""
        from dmap.synth.sewing import triangulate_pattern

        mesh = triangulate_pattern(self.pattern, edge_length=self.edge_length)
        if mesh.num_vertices != len(self.posed_vertices):
            raise InputError(
                f"sample {self.category}/{self.index}: the pattern re-triangulates to {mesh.num_vertices} vertices "
                f"but {len(self.posed_vertices)} are stored; regenerate it with this version of dmap-synth"
            )
        if self.topology_sha and topology_checksum(mesh.panel_uv, mesh.faces, mesh.vertex_of_panel) != self.topology_sha:
            raise InputError(
                f"sample {self.category}/{self.index}: the garment topology differs from the stored one "
                "(another triangle version?); regenerate the sample"
            )
        return mesh

    @cached_property
    def body(self) -> Any:
        """The posed body (world frame, before the view rotation): ``dmap.body.Body``-like."""
        if self.embedded_body is not None:
            return _EmbeddedBody(**self.embedded_body)
        from dmap.body import BodyModel

        return BodyModel(self.body_params["resolution"]).from_params(self.body_params)

    def garment_mesh(self, vertices: np.ndarray) -> Any:
        """The garment's topology with ``vertices`` (e.g. ``rest_vertices``, ``garment_vertices``).

        Returns:
            ``dmap.types.GarmentMeshData`` (float32 copy of ``vertices``, int64 panel sides).
        """
        from dmap.types import GarmentMeshData

        g = self.garment
        return GarmentMeshData(g.category, np.array(vertices, np.float32), g.panel_uv,
                               np.asarray(g.panel_side).astype(np.int64), g.faces, g.vertex_of_panel)

    @cached_property
    def camera(self) -> Any:
        from dmap.geometry.camera import frame_garment

        r = self.render_settings
        return frame_garment(self.garment_vertices, r.resolution, r.resolution, margin=r.margin)

    @cached_property
    def observations(self) -> Any:
        """All renders (``dmap.render.observations.Observations``)."""
        from dmap.render.observations import render_observations

        g = self.garment
        return render_observations(
            self.camera,
            self.garment_vertices,
            g.mesh_faces,
            g.panel_uv[g.faces],
            g.face_side,
            self.body_vertices,
            self.body_faces,
            self.body_part_ids,
            self._rotate(self.body.keypoints),
            rng=self.appearance_seed,
        )

    @cached_property
    def renders(self) -> dict[str, np.ndarray]:
        """The observations under the names the oracle stages and the trainers use."""
        o = self.observations
        kp = None
        if o.keypoints2d is not None:
            vis = o.keypoints_visible if o.keypoints_visible is not None else np.ones(len(o.keypoints2d), bool)
            kp = np.concatenate([o.keypoints2d, vis[:, None].astype(np.float32)], axis=1).astype(np.float32)
        out = {
            "rgb": o.shaded_rgb,
            "keypoints2d": kp,
        }
        for i, view in enumerate(("front", "back")):
            out[f"garment_mask_{view}"] = o.garment_mask[i]
            out[f"normals_{view}"] = o.garment_normals[i]
            out[f"garment_depth_{view}"] = o.garment_depth[i]
            out[f"coords_{view}"] = o.garment_coords[i]
            out[f"body_parts_{view}"] = o.body_parts[i]
            out[f"body_depth_{view}"] = o.body_depth[i]
        return out

    def uv_map(self, resolution: int | None = None, rest: bool = False,
               frame: str = "world") -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth UV position map U and panel mask M (paper Eqs. uv_map, uv_mask).

        Args:
            resolution: R (default: ``render_settings.uv_resolution``).
            rest: the rest garment's map (ISP atlas target) instead of the posed one.
            frame: frame of the posed map: ``"world"`` (after the view rotation, as the images see
                it) or ``"body"`` (before it: the frame of ``dmap.geometry.frames.body_frame``).

        Returns:
            ``(2, 3, R, R)`` float32 positions (the rest map is always in the body's frame) and
            ``(2, R, R)`` bool mask.
        """
        from dmap.geometry.uvmap import rasterize_uv_map

        if frame not in ("world", "body"):
            raise InputError(f"uv_map frame={frame!r} is not one of world, body")
        g = self.garment
        if rest:
            verts = self.rest_vertices
        else:
            verts = self.garment_vertices if frame == "world" else np.asarray(self.posed_vertices, np.float32)
        R = resolution or self.render_settings.uv_resolution
        return rasterize_uv_map(g.panel_uv, g.panel_side, g.faces, verts[g.vertex_of_panel], R)

    # -- conversions -----------------------------------------------------------------------

    def to_input(self) -> Any:
        """The sample as a pipeline input: its shaded image and camera (``dmap.types.ImageInput``)."""
        from dmap.types import ImageInput

        return ImageInput(image=self.renders["rgb"], camera=self.camera, name=f"{self.category}_{self.index:06d}")

    def to_context(self, seed: int = 0) -> Any:
        """The sample as a pipeline run: its input with the sample itself as the ground truth beside it
        (``dmap.types.RunContext``), for the oracle stages and scoring."""
        from dmap.types import RunContext

        return RunContext(self.to_input(), ground_truth=self, seed=seed)

    # -- storage ---------------------------------------------------------------------------

    def save(self, path: str | os.PathLike, embed_body: bool = False) -> Path:
        """Write the sample atomically (temporary file in the same folder, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        origin = np.round(self.posed_vertices.mean(0), 3)
        g = self.garment
        arrays: dict[str, Any] = {
            "format_version": np.int64(FORMAT_VERSION),
            "meta": np.array(json.dumps({
                "category": self.category, "index": self.index, "seed": self.seed,
                "edge_length": self.edge_length, "body_params": self.body_params,
                "view_angle": self.view_angle, "appearance_seed": self.appearance_seed,
                "info": self.info,
                "topology_sha": topology_checksum(g.panel_uv, g.faces, g.vertex_of_panel),
            })),
            "pattern_json": np.array(self.pattern_json),
            "origin": origin.astype(np.float64),
            "posed_q": quantise(self.posed_vertices, origin),
            "rest_q": quantise(self.rest_vertices, origin),
        }
        if embed_body:
            b = self.body
            borigin = np.round(np.asarray(b.vertices).mean(0), 3)
            arrays.update({
                "body_origin": borigin, "body_q": quantise(b.vertices, borigin),
                "body_faces": np.asarray(b.faces, np.int32), "body_part_ids": np.asarray(b.part_ids, np.int8),
                "body_keypoints": np.asarray(b.keypoints, np.float32),
            })
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".npz.partial", dir=path.parent)
        os.close(fd)
        try:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path


@dataclass(frozen=True)
class _EmbeddedBody:
    vertices: np.ndarray
    faces: np.ndarray
    part_ids: np.ndarray
    keypoints: np.ndarray


def load_sample(path: str | os.PathLike, render_settings: RenderSettings | None = None) -> SyntheticSample:
    """Read a sample file written by :meth:`SyntheticSample.save`.

    Raises:
        InputError: the file is missing, not a sample, or of another format version.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except FileNotFoundError:
        raise InputError(f"sample {path} does not exist") from None
    except Exception as exc:
        raise InputError(f"cannot read {path} as a dmap sample ({type(exc).__name__}); regenerate it with dmap-synth") from None
    if "format_version" not in arrays or "meta" not in arrays:
        raise InputError(f"{path} is not a dmap sample (no format_version/meta); regenerate it with dmap-synth")
    version = int(arrays["format_version"])
    if version != FORMAT_VERSION:
        raise InputError(f"{path} has sample format {version}, this dmap reads {FORMAT_VERSION}; regenerate it")
    meta = json.loads(str(arrays["meta"]))
    origin = arrays["origin"]
    embedded = None
    if "body_q" in arrays:
        embedded = {
            "vertices": dequantise(arrays["body_q"], arrays["body_origin"]),
            "faces": arrays["body_faces"].astype(np.int64),
            "part_ids": arrays["body_part_ids"].astype(np.int64),
            "keypoints": arrays["body_keypoints"],
        }
    return SyntheticSample(
        category=meta["category"], index=int(meta["index"]), seed=int(meta["seed"]),
        pattern_json=str(arrays["pattern_json"]), edge_length=float(meta["edge_length"]),
        body_params=meta["body_params"],
        posed_vertices=dequantise(arrays["posed_q"], origin),
        rest_vertices=dequantise(arrays["rest_q"], origin),
        view_angle=float(meta["view_angle"]), appearance_seed=int(meta["appearance_seed"]),
        info=meta.get("info", {}), render_settings=render_settings or RenderSettings(),
        topology_sha=meta.get("topology_sha"), embedded_body=embedded,
    )


SPLITS = ("train", "val", "test")


def split_of(category: str, index: int, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> str:
    """Deterministic split of a sample from a hash of (category, index): stable as data grows."""
    h = int(hashlib.sha1(f"{category}:{index}".encode()).hexdigest()[:8], 16) / 0xFFFFFFFF
    if h < fractions[0]:
        return "train"
    return "val" if h < fractions[0] + fractions[1] else "test"


class SyntheticDataset:
    """The samples under a root folder, optionally filtered by category and split.

    Args:
        root: dataset folder (``<root>/<category>/<index>.npz``).
        categories: categories to include (default all present).
        split: ``"train"``, ``"val"``, ``"test"`` or ``None`` for all.
        render_settings: how samples render on load.
    """

    def __init__(self, root: str | os.PathLike, categories: Sequence[str] | None = None,
                 split: str | None = None, render_settings: RenderSettings | None = None) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"dataset folder {self.root} does not exist; create it with dmap-synth")
        if split is not None and split not in SPLITS:
            raise InputError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        cats = list(categories) if categories else list(CATEGORIES)
        for c in cats:
            if c not in CATEGORIES:
                raise InputError(f"unknown category {c!r}; expected one of {', '.join(CATEGORIES)}")
        self.render_settings = render_settings or RenderSettings()
        self.items: list[tuple[str, int, Path]] = []
        for c in cats:
            for p in sorted((self.root / c).glob("[0-9]*.npz")):
                idx = int(p.stem)
                if split is None or split_of(c, idx) == split:
                    self.items.append((c, idx, p))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> SyntheticSample:
        return load_sample(self.items[i][2], self.render_settings)

    def __iter__(self) -> Iterator[SyntheticSample]:
        for i in range(len(self)):
            yield self[i]
