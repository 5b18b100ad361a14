"""Rest state of a garment: what the physics energies measure deformation against.

The refinement (paper Sec. 4.3, Eq. 9) uses the recovered rest-state garment ``G_bar`` as reference.
Its rest shape comes from the flat 2D sewing pattern, *not* from the 3D mesh: each face's rest
triangle is its panel triangle (metres of fabric), the rest dihedral angles are 0 and the rest edge
lengths are measured in 2D. :meth:`RestState.from_mesh` builds the same structure from a 3D rest mesh.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch

from dmap.physics.material import Material

__all__ = ["RestState"]


def _as_numpy(array, name: str, dtype=None) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().cpu().numpy()
    out = np.asarray(array)
    if dtype is not None:
        out = out.astype(dtype, copy=False)
    return out


def _check_faces(faces: np.ndarray, num_points: int, what: str) -> np.ndarray:
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] == 0:
        raise ValueError(f"faces must have shape (F, 3) with F > 0, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces must hold integer indices, got dtype {faces.dtype}")
    if faces.min() < 0 or faces.max() >= num_points:
        raise ValueError(f"faces index {what} outside [0, {num_points}): range [{faces.min()}, {faces.max()}]")
    return faces.astype(np.int64, copy=False)


def _face_normals_np(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    return cross / np.maximum(norm, 1e-300)[:, None], 0.5 * norm


def _interior_edges(faces: np.ndarray) -> tuple[np.ndarray, ...]:
    """Find the edges shared by exactly two consistently oriented faces.

    Args:
        faces: ``(F, 3)`` welded faces.

    Returns:
        ``(edges (E, 2), edge_faces (E, 2), edge_unique (E,), halfedge_edge (3F,), unique_edges (K, 2))``:
        interior edge
        ``(a, b)`` is the directed edge ``a -> b`` of face ``edge_faces[e, 0]`` and ``b -> a`` of face
        ``edge_faces[e, 1]``; ``edge_unique[e]`` is its index into ``unique_edges``;
        ``halfedge_edge[3 f + k]`` is the unique-edge index of the half edge
        ``faces[f, k] -> faces[f, (k + 1) % 3]`` into ``unique_edges`` (sorted vertex pairs).
    """
    num_faces = faces.shape[0]
    src = faces.reshape(-1)
    dst = faces[:, [1, 2, 0]].reshape(-1)
    keys = np.stack([np.minimum(src, dst), np.maximum(src, dst)], axis=1)
    unique_edges, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    face_of_half = np.repeat(np.arange(num_faces), 3)

    order = np.argsort(inverse, kind="stable")
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    two = np.flatnonzero(counts == 2)
    if np.any(counts > 2):
        warnings.warn(
            f"{int(np.sum(counts > 2))} non-manifold edges (more than two faces) get no bending term",
            stacklevel=3,
        )
    h0 = order[starts[two]]
    h1 = order[starts[two] + 1]
    consistent = src[h0] == dst[h1]
    if not np.all(consistent):
        warnings.warn(
            f"{int(np.sum(~consistent))} interior edges join inconsistently oriented faces and get no "
            "bending term",
            stacklevel=3,
        )
    h0, h1 = h0[consistent], h1[consistent]
    edges = np.stack([src[h0], dst[h0]], axis=1)
    edge_faces = np.stack([face_of_half[h0], face_of_half[h1]], axis=1)
    return edges, edge_faces, inverse[h0], inverse, unique_edges


def _dihedral_np(vertices: np.ndarray, faces: np.ndarray, edges: np.ndarray, edge_faces: np.ndarray) -> np.ndarray:
    normals, _ = _face_normals_np(vertices, faces)
    n0, n1 = normals[edge_faces[:, 0]], normals[edge_faces[:, 1]]
    e = vertices[edges[:, 1]] - vertices[edges[:, 0]]
    e = e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-300)
    return np.arctan2(np.sum(e * np.cross(n0, n1), axis=1), np.sum(n0 * n1, axis=1))


@dataclass(frozen=True)
class RestState:
    """Rest geometry of one garment, precomputed for the energies.

    All float tensors share one dtype (chosen at construction, see :meth:`to`); index tensors are int64.
    Vertex ids are *mesh* (welded) vertex ids, ``0 <= id < num_vertices``.

    Attributes:
        faces: ``(F, 3)`` welded faces, counter-clockwise seen from outside.
        rest_inv: ``(F, 2, 2)`` inverse rest shape matrices ``D_m^-1``, where
            ``D_m = [p1 - p0, p2 - p0]`` are the rest edge vectors in the face's 2D frame (m).
        face_area: ``(F,)`` rest areas in m^2.
        edges: ``(E, 2)`` interior edges ``(a, b)``: ``a -> b`` in face ``edge_faces[:, 0]``,
            ``b -> a`` in face ``edge_faces[:, 1]``.
        edge_faces: ``(E, 2)`` the two faces adjacent to each interior edge.
        edge_rest_length: ``(E,)`` rest length of each interior edge in m.
        edge_rest_angle: ``(E,)`` rest dihedral angle in radians (0 for a flat pattern); sign as in
            :func:`dmap.physics.dihedral_angles`.
        mesh_edges: ``(K, 2)`` every unique edge (boundary ones included), sorted vertex pairs.
        mesh_edge_rest_length: ``(K,)`` their rest lengths in m (mean over the faces sharing them).
        vertex_mass: ``(V,)`` lumped masses in kg: area density times a third of the rest area of
            each incident face.
        num_vertices: ``V``.
    """

    faces: torch.Tensor
    rest_inv: torch.Tensor
    face_area: torch.Tensor
    edges: torch.Tensor
    edge_faces: torch.Tensor
    edge_rest_length: torch.Tensor
    edge_rest_angle: torch.Tensor
    mesh_edges: torch.Tensor
    mesh_edge_rest_length: torch.Tensor
    vertex_mass: torch.Tensor
    num_vertices: int

    # ------------------------------------------------------------------ constructors
    @classmethod
    def _build(
        cls,
        dm: np.ndarray,
        faces: np.ndarray,
        halfedge_length: np.ndarray,
        num_vertices: int,
        material: Material,
        dtype: torch.dtype,
        rest_angle_fn=None,
    ) -> "RestState":
        det = dm[:, 0, 0] * dm[:, 1, 1] - dm[:, 0, 1] * dm[:, 1, 0]
        area = 0.5 * np.abs(det)
        degenerate = area <= 1e-14
        if np.any(degenerate):
            raise ValueError(
                f"{int(degenerate.sum())} rest triangles are degenerate (area <= 1e-14 m^2), "
                f"e.g. face {int(np.flatnonzero(degenerate)[0])}"
            )
        rest_inv = np.linalg.inv(dm)

        edges, edge_faces, edge_unique, halfedge_edge, unique_edges = _interior_edges(faces)
        sums = np.bincount(halfedge_edge, weights=halfedge_length, minlength=len(unique_edges))
        counts = np.bincount(halfedge_edge, minlength=len(unique_edges))
        unique_length = sums / counts
        edge_length = unique_length[edge_unique]

        rest_angle = np.zeros(len(edges)) if rest_angle_fn is None else rest_angle_fn(edges, edge_faces)
        mass = np.zeros(num_vertices)
        np.add.at(mass, faces.reshape(-1), np.repeat(area / 3.0, 3))
        mass *= material.area_density

        def f(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)

        def i(a: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(a).reshape(-1, 2), dtype=torch.int64)

        return cls(
            faces=torch.as_tensor(faces, dtype=torch.int64),
            rest_inv=f(rest_inv),
            face_area=f(area),
            edges=i(edges),
            edge_faces=i(edge_faces),
            edge_rest_length=f(edge_length),
            edge_rest_angle=f(rest_angle),
            mesh_edges=i(unique_edges),
            mesh_edge_rest_length=f(unique_length),
            vertex_mass=f(mass),
            num_vertices=int(num_vertices),
        )

    @classmethod
    def from_panels(
        cls,
        panel_positions_m,
        faces,
        vertex_of_panel,
        material: Material | None = None,
        num_vertices: int | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> "RestState":
        """Rest state from a flat sewing pattern (the way the garment is simulated and refined).

        Args:
            panel_positions_m: ``(P, 2)`` unwelded panel vertex positions in metres of fabric
                (``panel_uv * CATEGORY_SCALE``, see docs/conventions.md).
            faces: ``(F, 3)`` faces indexing panel vertices; every face lies in one panel.
            vertex_of_panel: ``(P,)`` welded mesh vertex id of each panel vertex (seams share one).
            material: gives the area density for the lumped masses (SNUG default).
            num_vertices: ``V``; defaults to ``vertex_of_panel.max() + 1``.
            dtype: float dtype of the stored tensors.

        Returns:
            The rest state over welded faces ``vertex_of_panel[faces]``, with rest dihedral angles 0.
            Edges along a seam are interior edges (they bend across the seam); their rest length is
            the mean of the two panels' lengths.
        """
        material = material or Material()
        pos = _as_numpy(panel_positions_m, "panel_positions_m", np.float64)
        if pos.ndim != 2 or pos.shape[1] != 2 or pos.shape[0] < 3:
            raise ValueError(f"panel_positions_m must have shape (P, 2) with P >= 3, got {pos.shape}")
        if not np.all(np.isfinite(pos)):
            raise ValueError("panel_positions_m contains NaN or inf")
        pfaces = _check_faces(_as_numpy(faces, "faces"), pos.shape[0], "panel vertices")
        vop = _as_numpy(vertex_of_panel, "vertex_of_panel")
        if vop.shape != (pos.shape[0],) or not np.issubdtype(vop.dtype, np.integer):
            raise ValueError(f"vertex_of_panel must be an integer array of shape ({pos.shape[0]},), got "
                             f"{vop.shape} {vop.dtype}")
        vop = vop.astype(np.int64)
        nv = int(vop.max()) + 1 if num_vertices is None else int(num_vertices)
        if vop.min() < 0 or vop.max() >= nv:
            raise ValueError(f"vertex_of_panel values must lie in [0, {nv})")
        welded = vop[pfaces]
        if np.any((welded[:, 0] == welded[:, 1]) | (welded[:, 1] == welded[:, 2]) | (welded[:, 0] == welded[:, 2])):
            raise ValueError("welding collapses some faces (two corners map to the same mesh vertex)")
        tri = pos[pfaces]  # (F, 3, 2)
        dm = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], axis=2)  # (F, 2, 2) columns
        half = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).reshape(-1)
        return cls._build(dm, welded, half, nv, material, dtype)

    @classmethod
    def from_garment(cls, garment, material: Material | None = None, dtype: torch.dtype = torch.float32) -> "RestState":
        """Rest state of a sewn garment (``dmap.synth.sewing.GarmentMesh`` or anything with
        ``panel_positions_m``, ``faces``, ``vertex_of_panel`` and ``num_vertices``).

        Equivalent to ``from_panels(garment.panel_positions_m, garment.faces, garment.vertex_of_panel,
        material, garment.num_vertices, dtype)``.
        """
        return cls.from_panels(
            garment.panel_positions_m, garment.faces, garment.vertex_of_panel, material, garment.num_vertices, dtype
        )

    @classmethod
    def from_mesh(
        cls,
        vertices,
        faces,
        material: Material | None = None,
        rest_angle: str = "mesh",
        dtype: torch.dtype = torch.float32,
    ) -> "RestState":
        """Rest state from a 3D rest mesh.

        Each face's rest triangle is expressed in its own orthonormal 2D frame
        ``(e1 = (x1 - x0)/|x1 - x0|, e2 = n x e1)``.

        Args:
            vertices: ``(V, 3)`` rest positions in m.
            faces: ``(F, 3)`` faces, counter-clockwise seen from outside.
            material: gives the area density for the lumped masses (SNUG default).
            rest_angle: ``"mesh"`` keeps the mesh's dihedral angles as rest angles (the mesh is then a
                true rest state); ``"flat"`` uses 0 (SNUG's choice for its template).
            dtype: float dtype of the stored tensors.

        Returns:
            The rest state.
        """
        material = material or Material()
        verts = _as_numpy(vertices, "vertices", np.float64)
        if verts.ndim != 2 or verts.shape[1] != 3 or verts.shape[0] < 3:
            raise ValueError(f"vertices must have shape (V, 3) with V >= 3, got {verts.shape}")
        if not np.all(np.isfinite(verts)):
            raise ValueError("vertices contains NaN or inf")
        if rest_angle not in ("mesh", "flat"):
            raise ValueError(f"rest_angle must be 'mesh' or 'flat', got {rest_angle!r}")
        mfaces = _check_faces(_as_numpy(faces, "faces"), verts.shape[0], "vertices")
        tri = verts[mfaces]
        a = tri[:, 1] - tri[:, 0]
        b = tri[:, 2] - tri[:, 0]
        la = np.linalg.norm(a, axis=1)
        e1 = a / np.maximum(la, 1e-300)[:, None]
        n = np.cross(a, b)
        n = n / np.maximum(np.linalg.norm(n, axis=1), 1e-300)[:, None]
        e2 = np.cross(n, e1)
        dm = np.zeros((len(mfaces), 2, 2))
        dm[:, 0, 0] = la
        dm[:, 0, 1] = np.sum(b * e1, axis=1)
        dm[:, 1, 1] = np.sum(b * e2, axis=1)
        half = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2).reshape(-1)
        angle_fn = (lambda edges, edge_faces: _dihedral_np(verts, mfaces, edges, edge_faces)) if rest_angle == "mesh" else None
        return cls._build(dm, mfaces, half, verts.shape[0], material, dtype, angle_fn)

    # ------------------------------------------------------------------ helpers
    @property
    def dtype(self) -> torch.dtype:
        """Float dtype of the stored tensors."""
        return self.rest_inv.dtype

    @property
    def total_mass(self) -> float:
        """Total garment mass in kg."""
        return float(self.vertex_mass.sum())

    def to(self, dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> "RestState":
        """Copy with float tensors cast to ``dtype`` and everything moved to ``device``."""
        def conv(t: torch.Tensor) -> torch.Tensor:
            return t.to(device=device, dtype=dtype if t.is_floating_point() else None)

        return RestState(
            **{k: (conv(v) if isinstance(v, torch.Tensor) else v) for k, v in self.__dict__.items()}
        )
