"""Physical plausibility of a draped garment (penetration, stretch) and of its mesh (topology, slivers)."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from dmap.physics.rest import RestState

__all__ = ["drape_quality", "mesh_quality", "smallest_angles"]


def _np(array, dtype=None) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().cpu().numpy()
    out = np.asarray(array)
    return out if dtype is None else out.astype(dtype, copy=False)


def _mesh_arrays(vname: str, vertices, fname: str, faces) -> tuple[np.ndarray, np.ndarray]:
    """``(V, 3)`` float64 vertices and ``(F, 3)`` int64 faces, checked; ValueError names the bad one."""
    v = _np(vertices, np.float64)
    f = _np(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise ValueError(f"{vname} must have shape (V, 3) with V > 0, got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(f"{fname} must have shape (F, 3) with F > 0, got {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{fname} indexes outside [0, {len(v)})")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{vname} contain NaN or inf")
    return v, f.astype(np.int64)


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
    gv, gf = _mesh_arrays("garment_vertices", garment_vertices, "garment_faces", garment_faces)
    bv, bf = _mesh_arrays("body_vertices", body_vertices, "body_faces", body_faces)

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


def smallest_angles(triangles) -> np.ndarray:
    """``(F,)`` smallest corner angle, in degrees, of ``(F, 3, D)`` triangles in 2D or 3D.

    Each corner's angle comes from its two edges by ``arctan2(|a x b|, a . b)``: the law of cosines
    is unstable for slivers.
    """
    tri = _np(triangles, np.float64)
    edges = tri[:, [1, 2, 0]] - tri
    angles = np.empty(tri.shape[:2])
    for k in range(3):
        a, b = edges[:, k], -edges[:, (k + 2) % 3]
        if tri.shape[2] == 2:
            cross = np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
        else:
            cross = np.linalg.norm(np.cross(a, b), axis=1)
        angles[:, k] = np.arctan2(cross, np.sum(a * b, axis=1))
    return np.degrees(angles.min(axis=1))


def mesh_quality(vertices, faces, sliver_angle_deg: float = 5.0) -> dict[str, float]:
    """Topology and triangle shape of a garment mesh: is it fit for a cloth simulator?

    Cloth solvers and the physics losses (strain per face, bending per interior edge) want one
    edge-manifold, consistently wound surface without degenerate or needle triangles: a face with a
    tiny angle has a near-singular rest shape, so its strain gradient is huge. Faces are welded
    (indices into ``vertices``, e.g. ``vertex_of_panel[faces]`` of a ``GarmentMeshData``).

    Args:
        vertices: ``(V, 3)`` positions (numpy or torch).
        faces: ``(F, 3)`` vertex indices.
        sliver_angle_deg: a face whose smallest angle is below this counts as a sliver.

    Returns:
        ``faces``, ``vertices``; ``components``: face groups connected through shared edges;
        ``largest_component_fraction``: share of faces in the largest; ``nonmanifold_edges``: edges
        of more than two faces; ``boundary_edges``: edges of one face; ``nonmanifold_vertices``:
        vertices on more than two boundary edges (two fans meeting at a point); ``misoriented_edges``:
        interior edges that both faces traverse in the same direction (inconsistent winding);
        ``degenerate_faces``: zero area (below 1e-12 of the squared median edge length);
        ``sliver_faces``; ``min_angle_deg`` and ``min_angle_p1_deg``: smallest face angle, over
        all faces and at the 1st percentile; ``unreferenced_vertices``.

    Raises:
        ValueError: malformed arrays or non-finite vertices.
    """
    v, f = _mesh_arrays("vertices", vertices, "faces", faces)
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    key, inverse, count = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    # Winding: an interior edge is traversed once in each direction by its two faces.
    forward = directed[:, 0] < directed[:, 1]
    n_forward = np.bincount(inverse, weights=forward, minlength=len(key))
    misoriented = int(np.sum((count == 2) & (n_forward != 1)))
    # Components: faces joined through edges shared by exactly two faces.
    adjacency = trimesh.graph.face_adjacency(faces=f)
    sizes = np.bincount(trimesh.graph.connected_component_labels(adjacency, node_count=len(f)))
    boundary = key[count == 1]
    boundary_degree = np.bincount(boundary.reshape(-1), minlength=len(v))
    edge_vectors = v[f[:, [1, 2, 0]]] - v[f]
    lengths = np.linalg.norm(edge_vectors, axis=2)
    area = 0.5 * np.linalg.norm(np.cross(edge_vectors[:, 0], -edge_vectors[:, 2]), axis=1)
    scale = float(np.median(lengths)) ** 2 or 1.0
    degenerate = area <= 1e-12 * scale
    min_angle = smallest_angles(v[f])
    min_angle[degenerate] = 0.0
    return {
        "faces": float(len(f)),
        "vertices": float(len(v)),
        "components": float(len(sizes)),
        "largest_component_fraction": float(sizes.max() / len(f)),
        "nonmanifold_edges": float(np.sum(count > 2)),
        "boundary_edges": float(len(boundary)),
        "nonmanifold_vertices": float(np.sum(boundary_degree > 2)),
        "misoriented_edges": float(misoriented),
        "degenerate_faces": float(degenerate.sum()),
        "sliver_faces": float(np.sum(min_angle < sliver_angle_deg)),
        "min_angle_deg": float(min_angle.min()),
        "min_angle_p1_deg": float(np.percentile(min_angle, 1)),
        "unreferenced_vertices": float(len(v) - len(np.unique(f))),
    }
