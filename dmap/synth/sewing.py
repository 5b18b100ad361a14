"""Triangulate a sewing pattern's panels and sew them into one garment mesh.

The mesh keeps the two index spaces of ``docs/conventions.md`` ("Meshes"): *panel vertices* (the
unwelded 2D pattern points, ``panel_uv``/``panel_side``; ``faces`` index them and every face lies in
one panel) and *mesh vertices* (welded; ``vertex_of_panel`` maps one to the other). Every boundary
segment is resampled at one spacing and partner seams get the same number of points, so the seam
points of the front and back panels weld one to one; ``triangle`` then meshes each outline without
adding points on its boundary (switch ``Y``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import triangle

from dmap.synth.patterns import PANEL_NAMES, Pattern

__all__ = ["GarmentMesh", "triangulate_pattern", "flat_rest_vertices", "resample_polyline"]

_AREA_FACTOR = 1.5
"""Maximum triangle area, in units of the equilateral triangle of side ``edge_length``; with the
quality bound the mean interior edge then comes out close to ``edge_length``."""


@dataclass(frozen=True, eq=False)
class GarmentMesh:
    """A sewn garment: triangulated front/back panels and their welding into one surface.

    Attributes:
        category: Garment category (``dmap.synth.patterns.CATEGORIES``).
        scale: Metres per UV unit of the category.
        panel_uv: ``(P, 2) float32`` panel-vertex UV coordinates in ``[-1, 1]^2``.
        panel_side: ``(P,) int8`` panel of each panel vertex, ``+1`` front, ``-1`` back.
        faces: ``(F, 3) int64`` triangles over panel vertices, each inside one panel, ordered so the
            sewn surface is counter-clockwise seen from outside the garment (front faces are CCW in
            UV, back faces CW in UV because the back is drawn as seen from the front).
        vertex_of_panel: ``(P,) int64`` mesh vertex of each panel vertex; the two panel vertices of a
            seam point share one mesh vertex.
        num_vertices: Number of mesh (welded) vertices ``V``.
        panel_boundary_labels: ``"front/<label>"`` or ``"back/<label>"`` -> ``(K,) int64`` panel
            vertices along that boundary segment, in the outline's counter-clockwise order, both end
            corners included (so consecutive segments share their corner vertex).
    """

    category: str
    scale: float
    panel_uv: np.ndarray
    panel_side: np.ndarray
    faces: np.ndarray
    vertex_of_panel: np.ndarray
    num_vertices: int
    panel_boundary_labels: dict[str, np.ndarray]

    @property
    def num_panel_vertices(self) -> int:
        """Number of panel (unwelded) vertices ``P``."""
        return int(self.panel_uv.shape[0])

    @property
    def mesh_faces(self) -> np.ndarray:
        """``(F, 3) int64`` faces over mesh vertices: ``vertex_of_panel[faces]``."""
        return self.vertex_of_panel[self.faces]

    @property
    def panel_positions_m(self) -> np.ndarray:
        """``(P, 2) float32`` flat rest shape in metres (``panel_uv * scale``): the 2D panels from which
        rest edge lengths, rest areas and rest angles (flat, 0) are taken."""
        return (self.panel_uv.astype(np.float64) * self.scale).astype(np.float32)

    @property
    def face_side(self) -> np.ndarray:
        """``(F,) int8`` panel side of each face."""
        return self.panel_side[self.faces[:, 0]]

    def representative_panel_vertex(self) -> np.ndarray:
        """``(V,) int64``: one panel vertex of each mesh vertex (the first in panel order)."""
        rep = np.empty(self.num_vertices, dtype=np.int64)
        rep[self.vertex_of_panel[::-1]] = np.arange(self.num_panel_vertices - 1, -1, -1)
        return rep

    def rest_face_areas(self) -> np.ndarray:
        """``(F,) float64`` rest areas (m^2) of the faces, from the flat panels."""
        p = self.panel_uv.astype(np.float64) * self.scale
        a, b, c = p[self.faces[:, 0]], p[self.faces[:, 1]], p[self.faces[:, 2]]
        return 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))

    def rest_edge_lengths(self) -> tuple[np.ndarray, np.ndarray]:
        """Unique mesh edges and their rest lengths from the flat panels.

        Returns:
            ``edges (E, 2) int64`` mesh-vertex pairs (``edges[:, 0] < edges[:, 1]``, sorted) and
            ``lengths (E,) float64`` in metres; a seam edge, present in both panels, gets the mean of
            its two (equal up to resampling round-off) panel lengths.
        """
        p = self.panel_uv.astype(np.float64) * self.scale
        pe = np.concatenate([self.faces[:, [0, 1]], self.faces[:, [1, 2]], self.faces[:, [2, 0]]], axis=0)
        length = np.linalg.norm(p[pe[:, 0]] - p[pe[:, 1]], axis=1)
        me = np.sort(self.vertex_of_panel[pe], axis=1)
        edges, inverse = np.unique(me, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        total = np.bincount(inverse, weights=length, minlength=len(edges))
        count = np.bincount(inverse, minlength=len(edges))
        return edges.astype(np.int64), total / count

    def boundary_vertices(self, label: str) -> np.ndarray:
        """Mesh vertices on the boundary segments named ``label`` on either panel.

        Args:
            label: A segment label; it also matches its ``_left``/``_right`` (or any ``label_*``)
                variants, e.g. ``"hem"`` gives the hem of every panel and both trouser legs.

        Returns:
            ``(K,) int64`` sorted unique mesh-vertex indices (empty when no segment matches).
        """
        idx = [v for key, v in self.panel_boundary_labels.items()
               if (lab := key.split("/", 1)[1]) == label or lab.startswith(label + "_")]
        if not idx:
            return np.zeros(0, dtype=np.int64)
        return np.unique(self.vertex_of_panel[np.concatenate(idx)])

    def boundary_loops(self) -> list[np.ndarray]:
        """Boundary loops of the welded mesh.

        Returns:
            One ``(K,) int64`` array of mesh vertices per loop, in the boundary's direction (the
            surface on the left when seen from outside), loops sorted by their smallest vertex index.
            A skirt has 2 (waist, hem), trousers 3, a shirt 4 (neck, hem, two cuffs or armholes), an
            open shirt 3 (neck + opening + hem as one loop, two cuffs or armholes).

        Raises:
            ValueError: If a boundary vertex has several outgoing boundary edges (non-manifold).
        """
        f = self.mesh_faces
        directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=0)
        und = np.sort(directed, axis=1)
        _, inverse, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
        boundary = directed[counts[inverse.reshape(-1)] == 1]
        nxt: dict[int, int] = {}
        for a, b in boundary.tolist():
            if a in nxt:
                raise ValueError(f"mesh vertex {a} has several outgoing boundary edges")
            nxt[a] = b
        loops = []
        while nxt:
            start = min(nxt)
            loop = [start]
            cur = nxt.pop(start)
            while cur != start:
                loop.append(cur)
                cur = nxt.pop(cur)
            loops.append(np.asarray(loop, dtype=np.int64))
        return loops

    def to_trimesh(self, vertices: np.ndarray):
        """Return a ``trimesh.Trimesh`` of the welded garment.

        Args:
            vertices: ``(V, 3)`` mesh-vertex positions (metres).
        """
        import trimesh

        vertices = np.asarray(vertices)
        if vertices.shape != (self.num_vertices, 3):
            raise ValueError(f"vertices must be ({self.num_vertices}, 3), got {vertices.shape}")
        return trimesh.Trimesh(vertices=vertices, faces=self.mesh_faces, process=False)


def resample_polyline(points: np.ndarray, num_intervals: int) -> np.ndarray:
    """Resample a polyline at equal arc-length steps.

    Args:
        points: ``(K, 2) float`` polyline, ``K >= 2``.
        num_intervals: Number ``n >= 1`` of equal pieces.

    Returns:
        ``(n + 1, 2) float64`` points, the first and last equal to the polyline's end points.
    """
    points = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], num_intervals + 1)
    out = np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)
    out[0], out[-1] = points[0], points[-1]
    return out


def triangulate_pattern(pattern: Pattern, edge_length: float = 0.015) -> GarmentMesh:
    """Mesh the panels of ``pattern`` and weld its seams.

    Args:
        pattern: The sewing pattern.
        edge_length: Target edge length in metres (boundary spacing; interior triangles have at most
            1.5 times the area of the equilateral triangle of this side and angles >= 30 deg).

    Returns:
        The sewn :class:`GarmentMesh`.

    Raises:
        ValueError: If ``edge_length`` is not positive or the welded mesh is not edge-manifold.
    """
    if not (edge_length > 0 and math.isfinite(edge_length)):
        raise ValueError(f"edge_length = {edge_length!r} must be a positive length in metres")
    h = edge_length / pattern.scale  # UV units
    max_area = _AREA_FACTOR * math.sqrt(3.0) / 4.0 * h * h
    # One interval count per label: partner seams get the same count (taken from the front).
    intervals: dict[str, int] = {}
    for outlines in pattern.panels:
        for o in outlines:
            for s in o.segments:
                intervals.setdefault(s.label, max(2, math.ceil(s.length() / h - 1e-9)))

    uv_parts, side_parts, face_parts = [], [], []
    labels: dict[str, np.ndarray] = {}
    base = 0
    for panel, (name, outlines) in enumerate(zip(PANEL_NAMES, pattern.panels)):
        side = 1 if panel == 0 else -1
        for o in outlines:
            pieces = [resample_polyline(s.points, intervals[s.label]) for s in o.segments]
            boundary = np.concatenate([p[:-1] for p in pieces], axis=0)
            n = len(boundary)
            start = 0
            for s, p in zip(o.segments, pieces):
                k = len(p) - 1
                labels[f"{name}/{s.label}"] = base + (start + np.arange(k + 1)) % n
                start += k
            ring = np.arange(n)
            tri = triangle.triangulate({"vertices": boundary, "segments": np.stack([ring, (ring + 1) % n], 1)},
                                       f"pq30a{max_area:.12f}YQ")
            verts = np.asarray(tri["vertices"], dtype=np.float64)
            if len(verts) < n or not np.array_equal(verts[:n], boundary):
                raise RuntimeError(f"triangle changed the boundary of the {name} panel ({pattern.category})")
            tris = np.asarray(tri["triangles"], dtype=np.int64)
            a, b, c = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
            cw = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) < 0
            tris[cw] = tris[cw][:, ::-1]  # all CCW in UV
            if side < 0:
                tris = tris[:, ::-1]  # back panel: outward normal points to -z
            uv_parts.append(verts)
            side_parts.append(np.full(len(verts), side, dtype=np.int8))
            face_parts.append(tris + base)
            base += len(verts)

    vertex_of_panel, num_vertices = _weld(base, [(labels[f"front/{lab}"], labels[f"back/{lab}"])
                                                 for lab in pattern.seam_labels()])
    uv, side, faces = np.concatenate(uv_parts), np.concatenate(side_parts), np.concatenate(face_parts)
    uv, side, faces, vertex_of_panel, num_vertices = _split_doubled_edges(uv, side, faces, vertex_of_panel,
                                                                          num_vertices)
    mesh = GarmentMesh(
        category=pattern.category,
        scale=float(pattern.scale),
        panel_uv=uv.astype(np.float32),
        panel_side=side,
        faces=np.ascontiguousarray(faces, dtype=np.int64),
        vertex_of_panel=vertex_of_panel,
        num_vertices=num_vertices,
        panel_boundary_labels=labels,
    )
    _check_edge_manifold(mesh)
    return mesh


def _weld(num_panel_vertices: int, pairs: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, int]:
    """Union the paired panel vertices; return ``(vertex_of_panel (P,) int64, V)`` numbered in order of
    first appearance."""
    parent = np.arange(num_panel_vertices)

    def find(x: int) -> int:
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for front, back in pairs:
        if len(front) != len(back):
            raise RuntimeError("partner seams were resampled to different point counts")
        for a, b in zip(front.tolist(), back.tolist()):
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    roots = np.array([find(i) for i in range(num_panel_vertices)], dtype=np.int64)
    _, first, inverse = np.unique(roots, return_index=True, return_inverse=True)
    order = np.argsort(np.argsort(first))  # renumber components by first appearance
    return order[inverse.reshape(-1)].astype(np.int64), int(len(first))


def _split_doubled_edges(uv: np.ndarray, side: np.ndarray, faces: np.ndarray, vertex_of_panel: np.ndarray,
                         num_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Split panel-interior edges that both panels have between the same two seam points.

    Identically shaped front and back panels can triangulate a corner between seams the same way; the
    welded edge then lies in three or four faces. Such an edge is split at its midpoint in a panel where
    it is interior (the back one when both; a new interior vertex, two faces become four), which keeps
    the sewn mesh edge-manifold.
    """
    mf = vertex_of_panel[faces]
    fside = side[faces[:, 0]]
    directed = np.concatenate([mf[:, [0, 1]], mf[:, [1, 2]], mf[:, [2, 0]]], axis=0)
    keys, inverse, counts = np.unique(np.sort(directed, axis=1), axis=0, return_inverse=True,
                                      return_counts=True)
    bad = np.flatnonzero(counts > 2)
    if bad.size == 0:
        return uv, side, faces, vertex_of_panel, num_vertices
    inverse = inverse.reshape(3, -1)  # [corner pair k, face]
    uv, side, vop = list(uv), list(side), list(vertex_of_panel)
    faces = faces.copy()
    new_faces, drop = [], set()
    for key in bad:
        for panel_side in (-1, 1):  # split where the edge is interior, preferably in the back panel
            pairs = [(f, k) for k in range(3) for f in np.flatnonzero((inverse[k] == key) & (fside == panel_side))]
            if len(pairs) == 2 and not drop.intersection(f for f, _ in pairs):
                break
        else:
            continue  # not an interior edge of either panel; the manifold check reports it
        a, b = faces[pairs[0][0], pairs[0][1]], faces[pairs[0][0], (pairs[0][1] + 1) % 3]
        m = len(uv)
        uv.append(0.5 * (uv[a] + uv[b]))
        side.append(np.int8(panel_side))
        vop.append(num_vertices)
        num_vertices += 1
        for f, k in pairs:
            p, q, r = faces[f, k], faces[f, (k + 1) % 3], faces[f, (k + 2) % 3]  # edge p -> q, apex r
            new_faces += [(p, m, r), (m, q, r)]
            drop.add(int(f))
    keep = np.setdiff1d(np.arange(len(faces)), np.fromiter(drop, dtype=np.int64))
    faces = np.concatenate([faces[keep], np.asarray(new_faces, dtype=np.int64).reshape(-1, 3)])
    return (np.asarray(uv), np.asarray(side, dtype=np.int8), faces, np.asarray(vop, dtype=np.int64),
            num_vertices)


def _check_edge_manifold(mesh: GarmentMesh) -> None:
    f = mesh.mesh_faces
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        raise ValueError(f"{mesh.category}: welding collapsed a face")
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=0)
    _, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    if counts.max() > 2:
        raise ValueError(f"{mesh.category}: sewn mesh is not edge-manifold ({int((counts > 2).sum())} edges "
                         "in more than two faces); try another edge_length")


def flat_rest_vertices(mesh: GarmentMesh, depth: float = 0.05, y_offset: float = 0.0) -> np.ndarray:
    """Place the panels flat: front at ``z = +depth``, back at ``z = -depth`` (a fallback and test
    placement; the start around a body is ``dmap.synth.wrap``'s, draping ``dmap.synth.drape``'s).

    ``x = u * scale``, ``y = v * scale + y_offset``; a seam vertex takes the mean of its panel
    vertices' positions, so seams sit at ``z = 0``.

    Args:
        mesh: The sewn garment.
        depth: Half the distance between the two panel planes (metres).
        y_offset: World ``y`` of ``v = 0``.

    Returns:
        ``(V, 3) float32`` mesh-vertex positions.
    """
    p = mesh.panel_uv.astype(np.float64) * mesh.scale
    pos = np.stack([p[:, 0], p[:, 1] + y_offset, mesh.panel_side.astype(np.float64) * depth], axis=1)
    total = np.zeros((mesh.num_vertices, 3))
    np.add.at(total, mesh.vertex_of_panel, pos)
    count = np.bincount(mesh.vertex_of_panel, minlength=mesh.num_vertices)[:, None]
    return (total / count).astype(np.float32)
