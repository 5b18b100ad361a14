"""Physical plausibility of a draped garment: body penetration and fabric stretch."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from dmap.physics.rest import RestState

__all__ = ["drape_quality"]


def _np(array, dtype=None) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().cpu().numpy()
    out = np.asarray(array)
    return out if dtype is None else out.astype(dtype, copy=False)


def drape_quality(
    garment_vertices,
    garment_faces,
    body_vertices,
    body_faces,
    rest: RestState | None = None,
) -> dict[str, float]:
    """Penetration and stretch statistics of a garment draped on a body.

    Inside test: if the body mesh is watertight, ``trimesh``'s ray-parity ``contains`` (embree);
    otherwise a vertex is inside when it lies behind the face normal of its nearest body surface
    point. Penetration depth is the distance to the nearest body surface point.

    Args:
        garment_vertices: ``(V, 3)`` garment positions in m (numpy or torch).
        garment_faces: ``(F, 3)`` garment faces (checked against ``rest.faces`` when given).
        body_vertices: ``(B, 3)`` body vertices in m.
        body_faces: ``(G, 3)`` body faces, counter-clockwise seen from outside.
        rest: rest state, needed for the stretch statistics (NaN without it).

    Returns:
        ``penetration_fraction``: fraction of garment vertices inside the body;
        ``max_penetration_m``: deepest inside vertex (0 if none);
        ``stretch_mean``, ``stretch_max``: mean and max over all mesh edges of the signed strain
        ``|e| / |e_rest| - 1`` (negative = compressed); ``stretch_abs_mean``: mean of its magnitude;
        ``body_watertight``: 1.0 if the ray-parity test was used, else 0.0.
    """
    gv = _np(garment_vertices, np.float64)
    gf = _np(garment_faces)
    bv = _np(body_vertices, np.float64)
    bf = _np(body_faces)
    if gv.ndim != 2 or gv.shape[1] != 3 or gv.shape[0] == 0:
        raise ValueError(f"garment_vertices must have shape (V, 3) with V > 0, got {gv.shape}")
    if bv.ndim != 2 or bv.shape[1] != 3 or bv.shape[0] == 0:
        raise ValueError(f"body_vertices must have shape (B, 3) with B > 0, got {bv.shape}")
    for name, faces, n in (("garment_faces", gf, gv.shape[0]), ("body_faces", bf, bv.shape[0])):
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
            raise ValueError(f"{name} must have shape (F, 3) with F > 0, got {faces.shape}")
        if faces.min() < 0 or faces.max() >= n:
            raise ValueError(f"{name} indexes outside [0, {n})")
    if not (np.all(np.isfinite(gv)) and np.all(np.isfinite(bv))):
        raise ValueError("garment_vertices or body_vertices contain NaN or inf")

    body = trimesh.Trimesh(bv, bf, process=False)
    watertight = bool(body.is_watertight)
    if watertight:
        inside = np.asarray(body.contains(gv), dtype=bool)
        depth = np.zeros(len(gv))
        if inside.any():
            _, dist, _ = trimesh.proximity.closest_point(body, gv[inside])
            depth[inside] = dist
    else:
        closest, dist, tri = trimesh.proximity.closest_point(body, gv)
        side = np.sum((gv - closest) * body.face_normals[tri], axis=1)
        inside = side < 0
        depth = np.where(inside, dist, 0.0)

    out = {
        "penetration_fraction": float(inside.mean()),
        "max_penetration_m": float(depth.max()) if inside.any() else 0.0,
        "body_watertight": 1.0 if watertight else 0.0,
    }
    if rest is None:
        out.update(stretch_mean=float("nan"), stretch_max=float("nan"), stretch_abs_mean=float("nan"))
        return out
    if gv.shape[0] != rest.num_vertices:
        raise ValueError(f"garment has {gv.shape[0]} vertices but the rest state has {rest.num_vertices}")
    if gf.shape != tuple(rest.faces.shape) or not np.array_equal(gf, rest.faces.numpy()):
        raise ValueError("garment_faces differ from rest.faces (give the welded faces of the same garment)")
    edges = rest.mesh_edges.numpy()
    rest_len = rest.mesh_edge_rest_length.double().numpy()
    length = np.linalg.norm(gv[edges[:, 1]] - gv[edges[:, 0]], axis=1)
    strain = length / rest_len - 1.0
    out.update(
        stretch_mean=float(strain.mean()),
        stretch_max=float(strain.max()),
        stretch_abs_mean=float(np.abs(strain).mean()),
    )
    return out
