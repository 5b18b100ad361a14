"""Reading a ``dmap-reconstruct`` run folder back (the input of the downstream applications).

:func:`open_run_folder` checks that a folder is a run folder of this dmap (``summary.json`` with the
``format_version`` of :data:`dmap.io.RUN_FORMAT_VERSION`) and gives a :class:`RunFolder` whose
files are read on first use, each with a one-line :class:`~dmap.errors.InputError` naming what is
missing and what to do. :func:`read_garment_obj` reads a garment OBJ written by
:func:`dmap.io.write_obj_with_pattern` back into a :class:`~dmap.types.GarmentMeshData`: ``v`` are
the welded vertices, ``vt`` the panel vertices (front panel in the left half of the texture square,
back panel in the right half), ``f v/vt`` the faces over panel vertices.
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from dmap.errors import InputError
from dmap.types import CATEGORIES, GarmentMeshData

__all__ = ["RunFolder", "open_run_folder", "read_garment_obj"]

RERUN = "re-run dmap-reconstruct to write it"


def read_garment_obj(path: str | os.PathLike, category: str) -> GarmentMeshData:
    """A garment OBJ with its pattern as texture coordinates, as a :class:`GarmentMeshData`.

    Args:
        path: an OBJ written by :func:`dmap.io.write_obj_with_pattern` (``garment.obj``,
            ``garment_rest.obj``).
        category: the garment's category (from ``summary.json``).

    Returns:
        The garment: ``panel_uv`` from ``vt`` (``u = 4 t_u - 1`` on the front half, ``4 t_u - 3`` on
        the back half, ``v = 2 t_v - 1``), ``panel_side`` from the half of the texture square each
        face lies in, ``faces`` the ``vt`` indices and ``vertex_of_panel`` the ``v`` of each ``vt``.

    Raises:
        InputError: the file is missing or is not such an OBJ.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p} is missing; {RERUN}")
    vertices, texcoords, faces = [], [], []
    try:
        for line in p.read_text().splitlines():
            if line.startswith("v "):
                vertices.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("vt "):
                texcoords.append([float(x) for x in line.split()[1:3]])
            elif line.startswith("f "):
                corners = [c.split("/") for c in line.split()[1:]]
                if len(corners) != 3 or any(len(c) < 2 or not c[1] for c in corners):
                    raise ValueError("a face is not a triangle with texture coordinates")
                faces.append([(int(c[0]) - 1, int(c[1]) - 1) for c in corners])
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"{p} is not a garment OBJ written by dmap ({exc}); {RERUN}") from None
    if not vertices or not texcoords or not faces:
        raise InputError(f"{p} has no vertices, texture coordinates or faces; {RERUN}")
    v = np.asarray(vertices, np.float32)
    t = np.asarray(texcoords, np.float64)
    f = np.asarray(faces, np.int64)  # (F, 3, 2): (v, vt) of each corner
    if f.min() < 0 or f[..., 0].max() >= len(v) or f[..., 1].max() >= len(t):
        raise InputError(f"{p}: a face indexes a vertex or texture coordinate that does not exist; {RERUN}")
    panel_faces = f[..., 1]
    vertex_of_panel = np.full(len(t), -1, np.int64)
    vertex_of_panel[panel_faces.reshape(-1)] = f[..., 0].reshape(-1)
    if (vertex_of_panel[panel_faces] != f[..., 0]).any() or (vertex_of_panel < 0).any():
        raise InputError(f"{p}: a texture coordinate belongs to two vertices, or to none; it is not a dmap garment OBJ")
    face_front = t[panel_faces, 0].mean(axis=1) < 0.5
    side = np.zeros(len(t), np.int64)
    side[panel_faces[face_front].reshape(-1)] = 1
    back = panel_faces[~face_front].reshape(-1)
    if (side[back] == 1).any():
        raise InputError(f"{p}: a texture coordinate is used by faces of both panels; it is not a dmap garment OBJ")
    side[back] = -1
    u = np.where(side > 0, 4.0 * t[:, 0] - 1.0, 4.0 * t[:, 0] - 3.0)
    panel_uv = np.stack([u, 2.0 * t[:, 1] - 1.0], axis=1).astype(np.float32)
    return GarmentMeshData(category, v, panel_uv, side, panel_faces, vertex_of_panel)


def _read_json(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        raise InputError(f"{path} is missing; {RERUN}")
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError):
        raise InputError(f"{path} is not valid JSON ({what}); {RERUN}") from None
    if not isinstance(data, dict):
        raise InputError(f"{path} does not hold a JSON object ({what}); {RERUN}")
    return data


def _check_version(path: Path, data: dict[str, Any]) -> None:
    from dmap.io import RUN_FORMAT_VERSION

    version = data.get("format_version")
    if version is None:
        raise InputError(f"{path} was written by an earlier dmap (no format_version); re-run dmap-reconstruct "
                         f"on its input to get a run folder of format {RUN_FORMAT_VERSION}")
    if version != RUN_FORMAT_VERSION:
        raise InputError(f"{path} has run format {version!r}, this dmap reads format {RUN_FORMAT_VERSION}; "
                         "re-run dmap-reconstruct on its input with this dmap")


class RunFolder:
    """A ``dmap-reconstruct`` run folder; each file is read and checked on first use.

    Attributes:
        path: the folder.
        summary: ``summary.json`` (read and version-checked by :func:`open_run_folder`).
    """

    def __init__(self, path: Path, summary: dict[str, Any]) -> None:
        self.path = path
        self.summary = summary

    @property
    def category(self) -> str:
        """The garment category of ``summary.json``."""
        category = self.summary.get("category")
        if category not in CATEGORIES:
            raise InputError(f"{self.path / 'summary.json'} names no garment category ({category!r}); {RERUN}")
        return str(category)

    @cached_property
    def garment(self) -> GarmentMeshData:
        """G, the posed garment of ``garment.obj``."""
        return read_garment_obj(self.path / "garment.obj", self.category)

    @cached_property
    def rest(self) -> GarmentMeshData:
        """G_rest of ``garment_rest.obj``, checked to share G's topology and pattern."""
        rest = read_garment_obj(self.path / "garment_rest.obj", self.category)
        g = self.garment
        same = (rest.vertices.shape == g.vertices.shape and np.array_equal(rest.faces, g.faces)
                and np.array_equal(rest.vertex_of_panel, g.vertex_of_panel)
                and np.array_equal(rest.panel_uv, g.panel_uv))
        if not same:
            raise InputError(f"{self.path}: garment.obj and garment_rest.obj differ in topology or pattern; {RERUN}")
        return rest

    @cached_property
    def body_record(self) -> dict[str, Any]:
        """``body.json``: ``model``, ``params`` (lists) and ``format_version``."""
        path = self.path / "body.json"
        if not path.is_file():
            raise InputError(f"{self.path} has no body.json: it was written by an earlier dmap; re-run "
                             "dmap-reconstruct on its input to retarget it")
        record = _read_json(path, "the body model's parameters")
        _check_version(path, record)
        if not isinstance(record.get("params"), dict) or "model" not in record:
            raise InputError(f"{path} holds no body model and parameters; {RERUN}")
        return record

    @property
    def body_model(self) -> str:
        """The body model's name (``anny``)."""
        return str(self.body_record["model"])

    @cached_property
    def body_params(self) -> dict[str, Any]:
        """The body model's parameters (``BodyEstimate.params``): strings as they are, the rest as arrays."""
        return {k: (v if isinstance(v, str) else np.asarray(v)) for k, v in self.body_record["params"].items()}

    @cached_property
    def body_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices (Vb, 3) float32, faces (Fb, 3) int64)`` of ``body.ply``."""
        import trimesh

        path = self.path / "body.ply"
        if not path.is_file():
            raise InputError(f"{path} is missing; {RERUN}")
        try:
            mesh = trimesh.load(path, process=False, force="mesh")
        except Exception as exc:  # trimesh raises many kinds for a broken file
            raise InputError(f"cannot read {path} as a mesh ({type(exc).__name__}); {RERUN}") from None
        return np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int64)


def open_run_folder(path: str | os.PathLike) -> RunFolder:
    """Open a ``dmap-reconstruct`` run folder.

    Args:
        path: the folder (its ``output_dir``).

    Returns:
        The :class:`RunFolder`; its garment, rest garment and body files are read on first use.

    Raises:
        InputError: the folder or its ``summary.json`` is missing, or it is of another run format
            (an earlier dmap: re-run dmap-reconstruct).
    """
    p = Path(path)
    if not p.is_dir():
        raise InputError(f"run folder {p} does not exist; give the output_dir of a dmap-reconstruct run")
    summary_path = p / "summary.json"
    if not summary_path.is_file():
        raise InputError(f"{p} has no summary.json: it is not a dmap-reconstruct run folder")
    summary = _read_json(summary_path, "the run's summary")
    _check_version(summary_path, summary)
    return RunFolder(p, summary)
