"""Evaluation metrics of the paper's experiments (Sec. 5.1): CD, IoU and NC.

Conventions, fixed here for every number the project reports:

* **Chamfer distance (CD)**, :func:`chamfer_distance_cm`: each mesh is sampled with ``num_samples``
  points uniformly by area, using its own ``numpy.random.default_rng(seed)`` (reproducible). By
  default (``target="surface"``) every sample of one mesh is compared with the *surface* of the
  other: its distance to the closest point on any triangle (``trimesh.proximity.closest_point``).
  The CD is the *symmetric mean of Euclidean (L2, not squared) distances*,
  ``0.5 * (mean_a d(a, B) + mean_b d(b, A))``, reported in **centimetres** (inputs are metres).
  ``squared=True`` gives ``0.5 * (mean d^2 + mean d^2)`` in cm^2 instead. A point cloud is used as
  given, and distances *to* it are to its nearest point.
  ``target="points"`` is the point-to-point estimator of many papers: distances to the nearest
  *sample* of the other mesh. It has a floor for two different meshes of the same surface (or a
  mesh and its resampling): with ``N`` samples on area ``A`` the nearest sample is on average
  about ``0.5 * sqrt(A / N)`` away, 0.3-0.5 cm for the synthetic garments (0.4-1.0 m^2) at
  ``N = 10,000``. That floor is as large as the accuracies this project measures, so the reported
  CD is point-to-surface, which is exactly 0 for the same surface however it is triangulated or
  sampled, and unbiased for small differences.
* **IoU**, :func:`mask_iou`: ``|pred & gt| / |pred | gt|`` of two boolean masks; 1.0 when both are
  empty.
* **Normal consistency (NC)**, :func:`normal_consistency`: the same area sampling (with face normals);
  for every sample of one mesh, the cosine between its normal and the normal of the other mesh's
  triangle closest to it (``target="surface"``, default) or of its nearest sample
  (``target="points"``); symmetric mean ``0.5 * (mean_a + mean_b)``. By default the absolute cosine
  ``|cos|`` (as in Occupancy Networks, insensitive to face orientation; in [0, 1]); ``signed=True``
  keeps the sign (in [-1, 1]; a surface against its flipped copy gives -1).
* **Mesh roughness**, :func:`median_dihedral_deg`: the median angle in degrees between the normals
  of the two faces at each interior edge of one mesh (0 for a flat sheet). Not a paper metric: it
  tells a smooth garment (simulated drapes: 5-11 degrees at 2 cm edges) from a crumpled one, which
  CD and NC at 10,000 samples hardly see.

Inputs may be numpy arrays or torch tensors (detached, moved to the CPU); results are python floats.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

CD_TARGETS = ("surface", "points")

__all__ = ["CD_TARGETS", "closest_on_surface", "compare_meshes", "sample_surface", "chamfer_distance_cm", "mask_iou",
           "normal_consistency", "median_dihedral_deg"]


def _np(array: Any, name: str) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().cpu().numpy()
    try:
        return np.asarray(array)
    except Exception as exc:  # pragma: no cover - ragged input
        raise ValueError(f"{name} cannot be converted to an array: {exc}") from exc


def _check_vertices(v: np.ndarray, name: str) -> np.ndarray:
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {v.shape}")
    if v.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if not np.issubdtype(v.dtype, np.number):
        raise ValueError(f"{name} must be numeric, got dtype {v.dtype}")
    v = v.astype(np.float64, copy=False)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} contains NaN or inf")
    return v


def _as_mesh(mesh: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(mesh, "vertices") and hasattr(mesh, "faces"):
        v, f = mesh.vertices, mesh.faces
    elif isinstance(mesh, (tuple, list)) and len(mesh) == 2:
        v, f = mesh
    else:
        raise ValueError(f"{name} must be a mesh: a (vertices, faces) pair or an object with .vertices/.faces")
    v = _check_vertices(_np(v, name), f"{name} vertices")
    f = _np(f, name)
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(f"{name} faces must have shape (F, 3) with F > 0, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"{name} faces must be integer indices, got dtype {f.dtype}")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise ValueError(f"{name} faces index outside [0, {v.shape[0]})")
    return v, f.astype(np.int64, copy=False)


def _is_mesh(obj: Any) -> bool:
    if hasattr(obj, "vertices") and hasattr(obj, "faces"):
        return True
    if isinstance(obj, (tuple, list)) and len(obj) == 2:
        return all(np.ndim(_np(part, "input")) == 2 for part in obj)
    return False


def sample_surface(vertices, faces, num_samples: int = 10_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Sample points uniformly by area on a triangle mesh.

    Args:
        vertices: ``(V, 3)`` positions.
        faces: ``(F, 3)`` faces.
        num_samples: ``N > 0``.
        seed: seed of the ``numpy.random.default_rng`` used (only for this call).

    Returns:
        ``(points (N, 3), normals (N, 3))``: float64 samples and the unit normal of the face each lies on.
    """
    v, f = _as_mesh((vertices, faces), "mesh")
    if int(num_samples) <= 0:
        raise ValueError(f"num_samples must be positive, got {num_samples}")
    tri = v[f]
    cross, double_area = _face_cross(v, f)
    total = double_area.sum()
    if not total > 0:
        raise ValueError("mesh has zero surface area")
    rng = np.random.default_rng(seed)
    face = rng.choice(len(f), size=int(num_samples), p=double_area / total)
    r1, r2 = rng.random((2, int(num_samples)))
    s = np.sqrt(r1)
    a, b, c = tri[face, 0], tri[face, 1], tri[face, 2]
    points = (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c
    normals = cross[face] / np.maximum(double_area[face], 1e-300)[:, None]
    return points, normals


def _points(obj: Any, name: str, num_samples: int, seed: int) -> np.ndarray:
    if _is_mesh(obj):
        v, f = _as_mesh(obj, name)
        return sample_surface(v, f, num_samples, seed)[0]
    return _check_vertices(_np(obj, name), name)


def _check_target(target: str) -> None:
    if target not in CD_TARGETS:
        raise ValueError(f"target={target!r} is not one of {', '.join(CD_TARGETS)}")


def closest_on_surface(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point to a triangle mesh's surface and the triangle that is closest.

    Args:
        points: ``(N, 3)``; vertices: ``(V, 3)``; faces: ``(F, 3)`` (same units).

    Returns:
        ``(distances (N,), triangle index (N,))``.
    """
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    _, dist, tri = trimesh.proximity.closest_point(mesh, np.asarray(points, np.float64))
    return np.asarray(dist, np.float64), np.asarray(tri, np.int64)


def _distances(src: np.ndarray, other: Any, other_points: np.ndarray, name: str, target: str) -> np.ndarray:
    """Distances from ``src`` points to ``other`` (its surface or its points, see ``target``)."""
    if target == "surface" and _is_mesh(other):
        v, f = _as_mesh(other, name)
        return closest_on_surface(src, v, f)[0]
    return cKDTree(other_points).query(src, k=1)[0]


def chamfer_distance_cm(a, b, num_samples: int = 10_000, seed: int = 0, squared: bool = False,
                        target: str = "surface") -> float:
    """Symmetric Chamfer distance in centimetres (see the module docstring for the convention).

    Args:
        a: a mesh — ``(vertices (V, 3), faces (F, 3))`` or an object with ``.vertices``/``.faces``
            — or a point cloud ``(N, 3)``, in metres.
        b: the same for the other shape.
        num_samples: samples per mesh (ignored for point clouds, which are used whole).
        seed: sampling seed (each mesh gets its own generator seeded with it).
        squared: return the mean of squared distances in cm^2 instead of the L2 mean in cm.
        target: ``"surface"`` (distances to the other mesh's surface) or ``"points"`` (to its
            nearest sample; biased upwards by the sampling floor, module docstring).

    Returns:
        ``0.5 * (mean_a d(a, B) + mean_b d(b, A))`` in cm (or cm^2 with ``squared=True``).

    Raises:
        ValueError: on empty inputs, wrong shapes, NaN/inf or an unknown ``target``.
    """
    _check_target(target)
    pa = _points(a, "a", num_samples, seed)
    pb = _points(b, "b", num_samples, seed)
    d_ab = _distances(pa, b, pb, "b", target) * 100.0
    d_ba = _distances(pb, a, pa, "a", target) * 100.0
    if squared:
        return float(0.5 * (np.mean(d_ab**2) + np.mean(d_ba**2)))
    return float(0.5 * (np.mean(d_ab) + np.mean(d_ba)))


def _mask(mask: Any, name: str) -> np.ndarray:
    m = _np(mask, name)
    if m.ndim == 3 and m.shape[0] == 1:
        m = m[0]
    if m.ndim != 2:
        raise ValueError(f"{name} must have shape (H, W) or (1, H, W), got {m.shape}")
    if m.size == 0:
        raise ValueError(f"{name} is empty")
    if m.dtype == bool:
        return m
    if not np.issubdtype(m.dtype, np.number):
        raise ValueError(f"{name} must be boolean or numeric, got dtype {m.dtype}")
    if np.issubdtype(m.dtype, np.floating) and not np.all(np.isfinite(m)):
        raise ValueError(f"{name} contains NaN or inf")
    return m > 0.5


def mask_iou(pred, gt) -> float:
    """Intersection over union of two masks.

    Args:
        pred: ``(H, W)`` (or ``(1, H, W)``) predicted mask; bool, or numeric thresholded at 0.5.
        gt: ground-truth mask of the same shape.

    Returns:
        ``|pred & gt| / |pred | gt|``, and 1.0 when both masks are empty.
    """
    p = _mask(pred, "pred")
    g = _mask(gt, "gt")
    if p.shape != g.shape:
        raise ValueError(f"pred and gt shapes differ: {p.shape} vs {g.shape}")
    union = np.logical_or(p, g).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(p, g).sum() / union)


def normal_consistency(mesh_a, mesh_b, num_samples: int = 10_000, seed: int = 0, signed: bool = False,
                       target: str = "surface") -> float:
    """Symmetric normal consistency between two meshes (see the module docstring).

    Args:
        mesh_a: ``(vertices (V, 3), faces (F, 3))`` or an object with ``.vertices``/``.faces``.
        mesh_b: the other mesh.
        num_samples: samples per mesh.
        seed: sampling seed (each mesh gets its own generator seeded with it).
        signed: keep the sign of the cosine (orientation-aware) instead of ``|cos|``.
        target: ``"surface"`` (the normal of the other mesh's closest triangle) or ``"points"``
            (the normal of its nearest sample).

    Returns:
        ``0.5 * (mean_a cos(n_a, n_B(a)) + mean_b cos(n_b, n_A(b)))``, ``|cos|`` unless ``signed``.
    """
    _check_target(target)
    va, fa = _as_mesh(mesh_a, "mesh_a")
    vb, fb = _as_mesh(mesh_b, "mesh_b")
    pair = _MeshPair(va, fa, vb, fb, num_samples, seed)
    cos_a, cos_b = pair.cosines(target)
    if not signed:
        cos_a, cos_b = np.abs(cos_a), np.abs(cos_b)
    return float(0.5 * (cos_a.mean() + cos_b.mean()))


class _MeshPair:
    """Two meshes sampled once (own generator each, ``seed``); nearest-sample and closest-triangle
    queries in both directions are made on first use and kept, so CD and NC share them."""

    def __init__(self, va, fa, vb, fb, num_samples: int, seed: int) -> None:
        self.meshes = ((va, fa), (vb, fb))
        self.samples = (sample_surface(va, fa, num_samples, seed), sample_surface(vb, fb, num_samples, seed))
        self._nearest: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._closest: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def nearest(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Samples of mesh ``i`` to the nearest sample of the other: ``(distances, indices)``."""
        if i not in self._nearest:
            self._nearest[i] = cKDTree(self.samples[1 - i][0]).query(self.samples[i][0], k=1)
        return self._nearest[i]

    def closest(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Samples of mesh ``i`` to the other mesh's surface: ``(distances, triangles)``."""
        if i not in self._closest:
            self._closest[i] = closest_on_surface(self.samples[i][0], *self.meshes[1 - i])
        return self._closest[i]

    def distances(self, i: int, target: str) -> np.ndarray:
        return (self.closest(i) if target == "surface" else self.nearest(i))[0]

    def cosines(self, target: str) -> tuple[np.ndarray, np.ndarray]:
        out = []
        for i in (0, 1):
            normals = self.samples[i][1]
            if target == "surface":
                other = _face_normals(*self.meshes[1 - i])[self.closest(i)[1]]
            else:
                other = self.samples[1 - i][1][self.nearest(i)[1]]
            out.append(np.sum(normals * other, axis=1))
        return out[0], out[1]


def compare_meshes(mesh_a, mesh_b, num_samples: int = 10_000, seed: int = 0) -> dict[str, float]:
    """CD (point-to-surface and point-to-point, cm) and NC (``|cos|``, surface) of two meshes at once.

    The same numbers as :func:`chamfer_distance_cm` (both ``target`` values) and
    :func:`normal_consistency` with the same ``num_samples`` and ``seed``, from one sampling and one
    set of queries.

    Returns:
        ``{"chamfer_cm", "chamfer_points_cm", "normal_consistency"}``.
    """
    va, fa = _as_mesh(mesh_a, "mesh_a")
    vb, fb = _as_mesh(mesh_b, "mesh_b")
    pair = _MeshPair(va, fa, vb, fb, num_samples, seed)
    cos_a, cos_b = pair.cosines("surface")

    def cd(target: str) -> float:
        return float(0.5 * (np.mean(pair.distances(0, target) * 100.0) + np.mean(pair.distances(1, target) * 100.0)))

    return {"chamfer_cm": cd("surface"), "chamfer_points_cm": cd("points"),
            "normal_consistency": float(0.5 * (np.abs(cos_a).mean() + np.abs(cos_b).mean()))}


def _face_cross(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per face: the edge cross product ``(F, 3)`` and its length, twice the face area ``(F,)``."""
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return cross, np.linalg.norm(cross, axis=1)


def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Unit normals of the faces (zero for degenerate ones)."""
    cross, double_area = _face_cross(v, f)
    return cross / np.maximum(double_area, 1e-300)[:, None]


def median_dihedral_deg(mesh: Any) -> float:
    """Median angle between the normals of adjacent faces (see the module docstring).

    Args:
        mesh: ``(vertices (V, 3), faces (F, 3))`` or an object with ``.vertices``/``.faces``.

    Returns:
        Degrees in ``[0, 180]``, over the edges shared by two faces; NaN when no edge is.
    """
    import trimesh

    v, f = _as_mesh(mesh, "mesh")
    angles = trimesh.Trimesh(v, f, process=False).face_adjacency_angles
    return float(np.degrees(np.median(angles))) if len(angles) else float("nan")
