"""Pattern meshing from the ISP SDF, sewing by labels, and the rest garment ``G_bar``.

The authors' way (``meshing="grid"``, the default): a regular UV grid clipped by each panel's SDF.

1. The grid has ``G x G`` square cells over ``[-1, 1]^2`` (nodes ``grid_nodes(G)``), each split into
   two triangles along the bottom-left/top-right diagonal.
2. A triangle is kept when at least one of its nodes is inside (``s <= 0``). Every outside node of a
   kept triangle is joined to an inside node by a grid edge crossing the zero level; it is snapped to
   the zero crossing found by linear interpolation of ``s`` along that edge (the mean of the crossings
   when several edges cross). Triangles that become degenerate are dropped. The mesh boundary then
   consists of snapped vertices only.
3. Front and back are meshed separately. Front triangles are counter-clockwise in UV (normals +z,
   away from the body); back triangles are reversed, since the back panel is drawn as seen from the
   front (conventions.md) and its outside faces -z.
4. Sewing: every boundary vertex takes the label ``argmax l`` of its own panel at its UV point. For
   each seam label (``ISPConfig.seam_label_ids``: names starting with ``seam``), front and back
   boundary vertices with that label are matched one-to-one, greedily by increasing UV distance (front
   and back side seams lie at the same ``u``), up to ``max_weld_distance``; each matched pair becomes
   one mesh vertex. Vertices without a partner stay unwelded, so a seam whose two sides have
   different vertex counts keeps small openings rather than collapsed triangles.
5. Rest positions come from the atlas ``A_Phi(u, side, z)`` (plus the body's anchor joint for a
   model with ``rest_anchor="joint"``, ``dmap.isp.anchor``); a welded vertex takes the mean of its
   panel vertices' positions.

Known limitation: an outside node between two inside regions closer than a grid cell (for example
the crotch of trousers) is snapped to the mean of crossings on both sides, i.e. into the gap; use a
grid finer than the narrowest gap. The clipped boundary also leaves needle triangles (an outside
node snapped next to an inside one), pinches and misoriented seam faces (``docs/results.md``, "Is the
rest garment fit for simulation?").

The ``outline`` method (``meshing="outline"``, not the authors'): the traced outline re-meshed by
``triangle``, as the synthetic world meshes its garments (``dmap.synth.sewing``).

1. Outline: the zero level of each panel's node SDF (``max(s, cut)`` with a cut) on the same grid,
   traced by marching squares with sub-cell crossings (:func:`zero_level_contours`): closed
   contours, outlines counter-clockwise, holes clockwise. Contours enclosing less than
   ``4 max(cell, edge_length)^2`` are dropped (specks and pinholes); every larger outline is kept
   (the open shirt's front is two), with the holes inside it; a hole outside every outline is
   dropped.
2. Labels: each contour point takes ``argmax l`` of its panel; runs of one label shorter than two
   grid cells are flicker and take their neighbours' label (:func:`smooth_labels`). The contour is
   split into runs of one label; a corner sits midway between the last point of one run and the
   first of the next.
3. Seams: each front run of a seam label is paired with the back run of that label that is nearest
   (mean distance at equal fractions of their arc lengths, same direction: both contours run
   counter-clockwise and the back is drawn as seen from the front), if within
   ``max_weld_distance`` (default four grid cells). A pair's corners become one corner, at the mean
   position, and so do the two ends of a corner of a contour, unless that would put two corners of
   one panel in one (two welded runs adjacent in one panel and not in the other): then the panel
   gets a straight open gap between them. A pair shares one curve, the mean of both runs, so both
   panels take exactly the same resampled points.
4. Every run is resampled at ``edge_length`` (at least one interval, the ends kept), each outline
   with its holes is triangulated by ``triangle`` (``pq30a<area>YQ``: angles of at least 30 degrees,
   area at most 1.5 equilateral triangles of side ``edge_length``, no point added on the boundary),
   front counter-clockwise and back reversed, and the seam points are welded by index; an edge that
   both panels have between the same two seam points is split in the back panel
   (``dmap.synth.sewing``). Unpaired seam runs stay open.
5. Rest positions as step 5 above. A boundary vertex's label is its run's (a corner's: the run that
   starts there).

If the outline method fails on a latent (no outline, ``triangle`` changed the outline, a non-manifold
result), :func:`rest_garment_from_latent` logs a warning and meshes it on the grid instead
(``RestGarmentMesh.meshing`` says which method did). In UV every triangle then has angles of at
least 30 degrees except at outline corners; in 3D the atlas's own distortion remains (a few faces of
some latents fold under 5 degrees), and a welded seam vertex is the mean of the atlas's two sides.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree

from dmap.isp.networks import ISPModel
from dmap.isp.sdf import PanelShape, grid_nodes, polygon_sdf

__all__ = [
    "MESHING_METHODS",
    "RestGarmentMesh",
    "boundary_vertex_mask",
    "clip_grid_mesh",
    "outline_mesh",
    "rest_garment_from_latent",
    "sew_panels",
    "smooth_labels",
    "split_pinched_vertices",
    "zero_level_contours",
]

_log = logging.getLogger(__name__)

MESHING_METHODS = ("grid", "outline")
"""The meshing methods of :func:`rest_garment_from_latent` (module docstring)."""


@dataclass(frozen=True)
class RestGarmentMesh:
    """A rest-state garment meshed from ISP, in the index spaces of conventions.md (Meshes).

    Attributes:
        panel_uv: ``(P, 2) float32`` unwelded pattern points.
        panel_side: ``(P,) int64``, +1 front, -1 back.
        faces: ``(F, 3) int64`` indexing panel vertices; counter-clockwise seen from outside.
        vertex_of_panel: ``(P,) int64`` mesh vertex of each panel vertex.
        vertices: ``(V, 3) float32`` welded rest positions in metres (atlas output).
        boundary_label: ``(P,) int64`` label of boundary panel vertices, -1 for interior ones.
        meshing: the method that meshed it, ``grid`` or ``outline`` (:data:`MESHING_METHODS`).
    """

    panel_uv: np.ndarray
    panel_side: np.ndarray
    faces: np.ndarray
    vertex_of_panel: np.ndarray
    vertices: np.ndarray
    boundary_label: np.ndarray
    meshing: str = "grid"

    @property
    def mesh_faces(self) -> np.ndarray:
        """``(F, 3) int64`` faces indexing the welded ``vertices``."""
        return self.vertex_of_panel[self.faces]

    def to_mesh_data(self, category: str):
        """The same mesh as a :class:`dmap.types.GarmentMeshData` (drops ``boundary_label``)."""
        from dmap.types import GarmentMeshData

        return GarmentMeshData(category=category, vertices=self.vertices, panel_uv=self.panel_uv,
                               panel_side=self.panel_side, faces=self.faces,
                               vertex_of_panel=self.vertex_of_panel)


def clip_grid_mesh(node_sdf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Meshes one panel: the regular grid clipped by its SDF (steps 1-2 of the module docstring).

    Args:
        node_sdf: ``(G + 1, G + 1)`` SDF at ``grid_nodes(G)`` (row 0 on top).

    Returns:
        ``(uv, faces)``: ``uv (P, 2) float64`` and counter-clockwise ``faces (F, 3) int64``. Empty
        arrays when no node is inside.
    """
    s = np.asarray(node_sdf, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] != s.shape[1] or s.shape[0] < 2:
        raise ValueError(f"clip_grid_mesh: node_sdf must be (G+1, G+1), got {s.shape}")
    g = s.shape[0] - 1
    nodes = grid_nodes(g).reshape(-1, 2)
    s = s.reshape(-1)
    idx = np.arange((g + 1) ** 2).reshape(g + 1, g + 1)
    tl, tr = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    bl, br = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.stack([bl, br, tr], 1), np.stack([bl, tr, tl], 1)])
    inside = s <= 0.0
    tris = tris[inside[tris].any(1)]
    if len(tris) == 0:
        return np.zeros((0, 2)), np.zeros((0, 3), dtype=np.int64)
    # Edges of kept triangles that cross the zero level.
    edges = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    cross = inside[edges[:, 0]] != inside[edges[:, 1]]
    e = edges[cross]
    a = np.where(inside[e[:, 0]], e[:, 0], e[:, 1])        # inside end
    b = np.where(inside[e[:, 0]], e[:, 1], e[:, 0])        # outside end
    t = s[a] / (s[a] - s[b])
    pts = nodes[a] + t[:, None] * (nodes[b] - nodes[a])
    pos = nodes.copy()
    acc = np.zeros_like(nodes)
    cnt = np.zeros(len(nodes))
    np.add.at(acc, b, pts)
    np.add.at(cnt, b, 1.0)
    snapped = cnt > 0
    pos[snapped] = acc[snapped] / cnt[snapped, None]
    # Drop triangles that collapsed.
    p0, p1, p2 = pos[tris[:, 0]], pos[tris[:, 1]], pos[tris[:, 2]]
    area2 = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (
        p2[:, 0] - p0[:, 0])
    h = 2.0 / g
    tris = tris[area2 > 1e-6 * h * h]
    used, inverse = np.unique(tris, return_inverse=True)
    return pos[used], inverse.reshape(-1, 3).astype(np.int64)


def boundary_vertex_mask(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """Vertices on the boundary of a triangle mesh (on an edge used by exactly one face).

    Args:
        faces: ``(F, 3) int``.
        num_vertices: ``P``.

    Returns:
        ``(P,) bool``.
    """
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    mask = np.zeros(num_vertices, dtype=bool)
    mask[uniq[count == 1].ravel()] = True
    return mask


def sew_panels(panel_uv: np.ndarray, panel_side: np.ndarray, boundary_label: np.ndarray,
               seam_labels: Sequence[int], max_weld_distance: float) -> np.ndarray:
    """Welds front and back boundary vertices that share a seam label (step 4 of the module doc).

    Args:
        panel_uv: ``(P, 2)`` panel vertices.
        panel_side: ``(P,)`` +1 front / -1 back.
        boundary_label: ``(P,)`` label of boundary vertices, -1 elsewhere.
        seam_labels: label ids that are sewn.
        max_weld_distance: largest UV distance of a welded pair.

    Returns:
        ``vertex_of_panel (P,) int64``: mesh vertex ids, ``0..V-1``, in panel-vertex order.
    """
    n = len(panel_uv)
    partner = np.full(n, -1, dtype=np.int64)
    for lab in seam_labels:
        fi = np.flatnonzero((boundary_label == lab) & (panel_side > 0))
        bi = np.flatnonzero((boundary_label == lab) & (panel_side < 0))
        if len(fi) == 0 or len(bi) == 0:
            continue
        tree = cKDTree(panel_uv[bi])
        k = min(4, len(bi))
        dist, nn = tree.query(panel_uv[fi], k=k, distance_upper_bound=max_weld_distance)
        dist, nn = dist.reshape(len(fi), k), nn.reshape(len(fi), k)
        ok = np.isfinite(dist)
        cand_d = dist[ok]
        cand_f = np.repeat(fi[:, None], k, 1)[ok]
        cand_b = bi[nn[ok]]
        for j in np.argsort(cand_d, kind="stable"):
            f, b = cand_f[j], cand_b[j]
            if partner[f] < 0 and partner[b] < 0:
                partner[f], partner[b] = b, f
    root = np.arange(n)
    has = partner >= 0
    root[has] = np.minimum(root[has], partner[has])
    _, vertex_of_panel = np.unique(root, return_inverse=True)
    return vertex_of_panel.astype(np.int64)


# ------------------------------------------------------------------------- the outline method
_AREA_FACTOR = 1.5
"""Largest triangle of the outline method, in units of the equilateral triangle whose side is the
edge length (the synthetic garments' bound, ``dmap.synth.sewing``)."""

# Marching squares: per inside-code of a cell (bits TL=1, TR=2, BR=4, BL=8), the segments between
# its edges (0 top, 1 right, 2 bottom, 3 left), each directed with the inside on its left in UV
# (v up). The saddles 5 and 10 have two tables: centre of the cell outside, inside.
_MS_SEGMENTS = {1: ((3, 0),), 2: ((0, 1),), 4: ((1, 2),), 8: ((2, 3),),
                14: ((0, 3),), 13: ((1, 0),), 11: ((2, 1),), 7: ((3, 2),),
                3: ((3, 1),), 6: ((0, 2),), 12: ((1, 3),), 9: ((2, 0),)}
_MS_SADDLES = {5: (((3, 0), (1, 2)), ((1, 0), (3, 2))), 10: (((0, 1), (2, 3)), ((0, 3), (2, 1)))}


def zero_level_contours(node_sdf: np.ndarray) -> list[np.ndarray]:
    """Closed contours of the zero level of a panel SDF on the grid nodes (marching squares).

    A node is inside where ``s <= 0``, as for :func:`clip_grid_mesh`; each contour point is the
    zero crossing of ``s`` on a grid edge by linear interpolation, and a saddle cell is resolved by
    the mean of its four nodes. The grid is padded with outside nodes, so a panel reaching the
    border of the UV square closes there (up to one cell outside it).

    Args:
        node_sdf: ``(G + 1, G + 1)`` SDF at ``grid_nodes(G)`` (row 0 on top).

    Returns:
        Closed polylines ``(K, 2) float64`` (the first point not repeated), each with the inside on
        its left: outlines counter-clockwise (positive area), holes clockwise.
    """
    s = np.asarray(node_sdf, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] != s.shape[1] or s.shape[0] < 2:
        raise ValueError(f"zero_level_contours: node_sdf must be (G+1, G+1), got {s.shape}")
    h = 2.0 / (s.shape[0] - 1)
    s = np.pad(s, 1, constant_values=h)
    s[s == 0.0] = -1e-9 * h                      # a node exactly on the level counts as inside
    n = s.shape[0]
    coord = -1.0 + (np.arange(n) - 1) * h        # u of column j; v of row i is -coord[i]
    inside = s <= 0.0
    # zero crossings: horizontal edges (i, j)-(i, j+1), then vertical edges (i, j)-(i+1, j)
    nh = n * (n - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        th = s[:, :-1] / (s[:, :-1] - s[:, 1:])
        tv = s[:-1, :] / (s[:-1, :] - s[1:, :])
    uh = coord[None, :-1] + np.nan_to_num(th) * h
    vv = -coord[:-1, None] - np.nan_to_num(tv) * h
    point = np.concatenate([np.stack([uh, np.broadcast_to(-coord[:, None], uh.shape)], -1).reshape(-1, 2),
                            np.stack([np.broadcast_to(coord[None, :], vv.shape), vv], -1).reshape(-1, 2)])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    edge = np.stack([i * (n - 1) + j, nh + i * n + j + 1, (i + 1) * (n - 1) + j, nh + i * n + j], 1)
    code = (inside[i, j] * 1 + inside[i, j + 1] * 2 + inside[i + 1, j + 1] * 4 + inside[i + 1, j] * 8)
    centre_in = (s[i, j] + s[i, j + 1] + s[i + 1, j + 1] + s[i + 1, j]) <= 0.0
    nxt = np.full(len(point), -1, dtype=np.int64)
    for c in range(1, 15):
        for which in ((None,) if c not in _MS_SADDLES else (False, True)):
            sel = code == c if which is None else (code == c) & (centre_in == which)
            segs = _MS_SEGMENTS[c] if which is None else _MS_SADDLES[c][int(which)]
            for a, b in segs:
                nxt[edge[sel, a]] = edge[sel, b]
    loops = []
    seen = np.zeros(len(point), dtype=bool)
    for e0 in np.flatnonzero(nxt >= 0):
        if seen[e0]:
            continue
        chain, e = [], e0
        while not seen[e]:
            seen[e] = True
            chain.append(e)
            e = nxt[e]
        pts = point[chain]
        keep = np.linalg.norm(pts - np.roll(pts, 1, axis=0), axis=1) > 1e-7 * h
        if keep.sum() >= 3:
            loops.append(pts[keep])
    return loops


def _signed_area(loop: np.ndarray) -> float:
    x, y = loop[:, 0], loop[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _arc_length(points: np.ndarray, closed: bool = False) -> np.ndarray:
    pts = np.concatenate([points, points[:1]]) if closed else points
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])


def smooth_labels(labels: np.ndarray, points: np.ndarray, min_length: float) -> np.ndarray:
    """Removes label flicker along a closed contour: runs shorter than ``min_length``.

    The shortest run under ``min_length`` (arc length from the midpoint before its first point to
    the midpoint after its last) takes its neighbours' label when both have the same one, else its
    first half joins the run before and its second half the run after; repeated until every run is
    at least ``min_length`` long or one run is left.

    Args:
        labels: ``(K,) int`` label of each contour point.
        points: ``(K, 2)`` the closed contour.
        min_length: UV length.

    Returns:
        ``(K,) int64`` smoothed labels.
    """
    lab = np.asarray(labels, dtype=np.int64).copy()
    k = len(lab)
    seg = np.linalg.norm(np.roll(points, -1, axis=0) - points, axis=1)   # point i -> i + 1
    share = 0.5 * (seg + np.roll(seg, 1))                                 # arc length of point i
    for _ in range(k):
        change = np.flatnonzero(lab != np.roll(lab, 1))                   # first points of runs
        if len(change) < 2:
            break
        ends = np.roll(change, -1)
        sizes = (ends - change) % k
        lengths = np.array([share[(a + np.arange(m)) % k].sum() for a, m in zip(change, sizes)])
        r = int(np.argmin(lengths))
        if lengths[r] >= min_length:
            break
        a, m = change[r], sizes[r]
        idx = (a + np.arange(m)) % k
        before, after = lab[(a - 1) % k], lab[ends[r] % k]
        if before == after or len(change) == 2:
            lab[idx] = before
        else:
            lab[idx[: (m + 1) // 2]] = before
            lab[idx[(m + 1) // 2:]] = after
    return lab


@dataclass
class _Run:
    """A labelled stretch of one contour between two corners (``closed``: the whole contour)."""

    loop: int
    label: int
    points: np.ndarray  # (K, 2): start corner, contour points, end corner
    closed: bool = False
    partner: int = -1   # index of the welded run of the other panel


def _runs(loop: int, points: np.ndarray, labels: np.ndarray) -> list[_Run]:
    """Splits a closed contour into runs of one label; a corner is the midpoint between two points."""
    k = len(points)
    change = np.flatnonzero(labels != np.roll(labels, 1))
    if len(change) == 0:
        return [_Run(loop, int(labels[0]), points, closed=True)]
    corner = {int(a): 0.5 * (points[a] + points[(a - 1) % k]) for a in change}
    runs = []
    for a, b in zip(change, np.roll(change, -1)):
        idx = (a + np.arange((b - a) % k or k)) % k
        runs.append(_Run(loop, int(labels[a]), np.concatenate([[corner[int(a)]], points[idx], [corner[int(b)]]])))
    return runs


def _curve_at(points: np.ndarray, t: np.ndarray) -> np.ndarray:
    s = _arc_length(points)
    s = s / s[-1] if s[-1] > 0 else np.linspace(0.0, 1.0, len(points))
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def _pair_seams(runs: list[list[_Run]], seam_labels: Sequence[int], max_distance: float) -> None:
    """Pairs each seam run of the front with the back run of that label nearest to it.

    Two runs pair when their mean distance, at equal fractions of their arc lengths and in the same
    direction (both contours run counter-clockwise; the back is drawn as seen from the front), is at
    most ``max_distance``; closest pairs first, each run in at most one pair. Sets ``partner``.
    """
    t = np.linspace(0.0, 1.0, 17)
    cands = []
    for lab in seam_labels:
        fr = [i for i, r in enumerate(runs[0]) if r.label == lab and not r.closed]
        bk = [i for i, r in enumerate(runs[1]) if r.label == lab and not r.closed]
        for i in fr:
            a = _curve_at(runs[0][i].points, t)
            for j in bk:
                d = float(np.linalg.norm(a - _curve_at(runs[1][j].points, t), axis=1).mean())
                if d <= max_distance:
                    cands.append((d, i, j))
    for _, i, j in sorted(cands):
        if runs[0][i].partner < 0 and runs[1][j].partner < 0:
            runs[0][i].partner, runs[1][j].partner = j, i


class _Corners:
    """Union-find over run ends ``(panel, run, 0 start / 1 end)``, keeping at most one corner of
    each panel in a class (two would pinch the panel into one vertex)."""

    def __init__(self, runs: list[list[_Run]]) -> None:
        self.parent: dict = {}
        self.members: dict = {}
        for p, rs in enumerate(runs):
            for r, run in enumerate(rs):
                if run.closed:
                    continue
                for end in (0, 1):
                    key = (p, r, end)
                    self.parent[key] = key
                    self.members[key] = {p: self.corner(runs, p, r, end)}

    @staticmethod
    def corner(runs, p, r, end) -> tuple[int, int]:
        """``(loop, run whose start it is)``: names the contour corner of a run end."""
        rs = runs[p]
        if end == 0:
            return rs[r].loop, r
        same = [i for i, x in enumerate(rs) if x.loop == rs[r].loop]
        return rs[r].loop, same[(same.index(r) + 1) % len(same)]

    def find(self, key):
        while self.parent[key] != key:
            self.parent[key] = self.parent[self.parent[key]]
            key = self.parent[key]
        return key

    def union(self, a, b) -> bool:
        ra, rb = self.find(a), self.find(b)
        if ra == rb:
            return True
        ma, mb = self.members[ra], self.members[rb]
        if any(p in ma and ma[p] != c for p, c in mb.items()):
            return False
        self.parent[rb] = ra
        ma.update(mb)
        return True


def _resample(points: np.ndarray, h: float, min_intervals: int = 1) -> np.ndarray:
    """``points`` resampled at about ``h`` (at least ``min_intervals`` intervals), both ends kept."""
    from dmap.synth.sewing import resample_polyline

    return resample_polyline(points, max(min_intervals, int(np.ceil(_arc_length(points)[-1] / h - 1e-9))))


def _hole_marker(loop: np.ndarray) -> np.ndarray:
    """A point strictly inside the closed polyline ``loop``: the centroid of its largest triangle."""
    import triangle

    ring = np.arange(len(loop))
    tri = triangle.triangulate({"vertices": loop, "segments": np.stack([ring, (ring + 1) % len(loop)], 1)}, "pQ")
    v, t = np.asarray(tri["vertices"]), np.asarray(tri["triangles"])
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    k = int(np.argmax(area))
    return (a[k] + b[k] + c[k]) / 3.0


def _triangulate(outline: np.ndarray, holes: list[np.ndarray], max_area: float) -> tuple[np.ndarray, np.ndarray]:
    """Quality triangulation of one outline (and its holes) that keeps the boundary points exactly.

    Returns:
        ``(uv, faces)``: the boundary points first (outline, then holes, in order), then the added
        interior points; faces counter-clockwise in UV.

    Raises:
        ValueError: the boundary crosses itself (triangle had to add points on it).
    """
    import triangle

    rings = [outline, *holes]
    boundary = np.concatenate(rings)
    segs, base = [], 0
    for ring in rings:
        idx = base + np.arange(len(ring))
        segs.append(np.stack([idx, np.roll(idx, -1)], 1))
        base += len(ring)
    segs = np.concatenate(segs)
    data = {"vertices": boundary, "segments": segs}
    if holes:
        data["holes"] = np.stack([_hole_marker(hole) for hole in holes])
    tri = triangle.triangulate(data, f"pq30a{max_area:.12f}YQ")
    uv = np.asarray(tri["vertices"], dtype=np.float64)
    faces = np.asarray(tri.get("triangles", np.zeros((0, 3))), dtype=np.int64)
    n = len(boundary)
    if len(faces) == 0 or len(uv) < n or not np.array_equal(uv[:n], boundary):
        raise ValueError("triangle changed the outline")
    a, b, c = uv[faces[:, 0]], uv[faces[:, 1]], uv[faces[:, 2]]
    cw = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) < 0
    faces[cw] = faces[cw][:, ::-1]
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    if not np.array_equal(uniq[count == 1], np.unique(np.sort(segs, axis=1), axis=0)):
        raise ValueError("the outline crosses itself or touches a hole")
    return uv, faces


def outline_mesh(node_sdf: np.ndarray, label_of: Callable[[np.ndarray, int], np.ndarray],
                 seam_labels: Sequence[int], edge_length: float, max_seam_distance: float | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Meshes and sews both panels from their outlines (the ``outline`` method, module docstring).

    Args:
        node_sdf: ``(2, G + 1, G + 1)`` SDF of the front and the back at ``grid_nodes(G)``.
        label_of: ``label_of(uv (N, 2), panel)`` -> ``(N,) int`` boundary labels of panel 0 (front)
            or 1 (back) at those points.
        seam_labels: labels that are sewn front to back.
        edge_length: target edge length in UV units.
        max_seam_distance: largest mean UV distance of a front and a back seam run that are sewn;
            default four grid cells.

    Returns:
        ``(panel_uv (P, 2), panel_side (P,), faces (F, 3), vertex_of_panel (P,), boundary_label
        (P,))`` in the layout of :class:`RestGarmentMesh`, faces counter-clockwise seen from outside;
        a boundary vertex has its run's label (a corner the label of the run that starts there, the
        points of an open gap that of the run before it), an interior one -1.

    Raises:
        ValueError: a panel has no outline, or its outline cannot be triangulated, or the sewn mesh
            is not edge-manifold.
    """
    node_sdf = np.asarray(node_sdf, dtype=np.float64)
    if node_sdf.ndim != 3 or node_sdf.shape[0] != 2:
        raise ValueError(f"outline_mesh: node_sdf must be (2, G+1, G+1), got {node_sdf.shape}")
    h = float(edge_length)
    if not (h > 0 and np.isfinite(h)):
        raise ValueError(f"outline_mesh: edge_length={edge_length!r} must be a positive UV length")
    cell = 2.0 / (node_sdf.shape[1] - 1)
    min_area = 4.0 * max(cell, h) ** 2
    max_dist = 4.0 * cell if max_seam_distance is None else float(max_seam_distance)
    # 1. contours per panel: outlines and holes above min_area, each hole with its outline
    loops: list[list[np.ndarray]] = []
    hole_of: list[list[int]] = []       # per loop: -1 for an outline, else the outline's loop index
    runs: list[list[_Run]] = []
    for p in (0, 1):
        contours = zero_level_contours(node_sdf[p])
        areas = [_signed_area(c) for c in contours]
        outer = [c for c, a in zip(contours, areas) if a >= min_area]
        if not outer:
            raise ValueError(f"the {'front' if p == 0 else 'back'} panel has no outline of at least "
                             f"{min_area:.4g} UV^2")
        holes = [c for c, a in zip(contours, areas) if a <= -min_area]
        parent = [-1] * len(outer)
        for hole in holes:
            owner = [k for k, o in enumerate(outer) if polygon_sdf(hole[:1], PanelShape((o,)))[0] < 0]
            if owner:
                parent.append(owner[-1])
                outer.append(hole)
        loops.append(outer)
        hole_of.append(parent)
        # 2. labels along the contours, flicker removed, split into runs
        prs = []
        labs = np.asarray(label_of(np.concatenate(outer), p)).reshape(-1)
        start = 0
        for k, c in enumerate(outer):
            lab = smooth_labels(labs[start:start + len(c)], c, 2.0 * cell)
            start += len(c)
            prs.extend(_runs(k, c, lab))
        runs.append(prs)
    # 3. seams: pair the runs, then the corners (run ends) of paired runs and of each contour
    _pair_seams(runs, seam_labels, max_dist)
    corners = _Corners(runs)
    for i, r in enumerate(runs[0]):
        if r.partner >= 0:
            for end in (0, 1):
                corners.union((0, i, end), (1, r.partner, end))
    for p in (0, 1):
        for i, r in enumerate(runs[p]):
            if not r.closed:
                nxt = corners.corner(runs, p, i, 1)[1]
                corners.union((p, i, 1), (p, nxt, 0))
    classes: dict = {}
    for key in corners.parent:
        p, r, end = key
        classes.setdefault(corners.find(key), []).append(runs[p][r].points[-1 if end else 0])
    corner_pos = {c: np.mean(pts, axis=0) for c, pts in classes.items()}
    corner_key = {c: k for k, c in enumerate(classes)}
    next_key = len(corner_key)
    # 4. resampled runs: a sewn pair shares one curve (the mean of both), with shared keys
    shared: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for i, r in enumerate(runs[0]):
        if r.partner < 0:
            continue
        b = runs[1][r.partner]
        m = 4 * max(len(r.points), len(b.points))
        t = np.linspace(0.0, 1.0, m)
        curve = 0.5 * (_curve_at(r.points, t) + _curve_at(b.points, t))
        curve[0] = corner_pos[corners.find((0, i, 0))]
        curve[-1] = corner_pos[corners.find((0, i, 1))]
        pts = _resample(curve, h)
        shared[i] = (pts, next_key + np.arange(len(pts) - 2))
        next_key += len(pts) - 2
    uv_parts, side_parts, face_parts, key_parts, label_parts = [], [], [], [], []
    offset = 0
    max_area = _AREA_FACTOR * np.sqrt(3.0) / 4.0 * h * h
    for p in (0, 1):
        rings, ring_keys, ring_labels = [], [], []
        for k in range(len(loops[p])):
            pts_l, key_l, lab_l = [], [], []
            mine = [i for i, r in enumerate(runs[p]) if r.loop == k]
            for i in mine:
                r = runs[p][i]
                if r.closed:
                    ring = _resample(np.concatenate([r.points, r.points[:1]]), h, 3)
                    pts_l.append(ring[:-1])
                    key_l.append(next_key + np.arange(len(ring) - 1))
                    next_key += len(ring) - 1
                    lab_l.append(np.full(len(ring) - 1, r.label))
                    continue
                c0, c1 = corners.find((p, i, 0)), corners.find((p, i, 1))
                if r.partner >= 0:
                    j = i if p == 0 else r.partner
                    pts, keys = shared[j]
                    inner = pts[1:-1]
                else:
                    raw = r.points.copy()
                    raw[0], raw[-1] = corner_pos[c0], corner_pos[c1]
                    inner = _resample(raw, h)[1:-1]
                    keys = next_key + np.arange(len(inner))
                    next_key += len(inner)
                pts_l += [corner_pos[c0][None], inner]
                key_l += [np.array([corner_key[c0]]), keys]
                lab_l.append(np.full(len(inner) + 1, r.label))
                nxt = corners.corner(runs, p, i, 1)[1]
                cn = corners.find((p, nxt, 0))
                if cn != c1:  # the next run starts at another corner (sewn elsewhere): an open gap
                    gap = _resample(np.stack([corner_pos[c1], corner_pos[cn]]), h)[:-1]
                    pts_l.append(gap)
                    key_l += [np.array([corner_key[c1]]), next_key + np.arange(len(gap) - 1)]
                    next_key += len(gap) - 1
                    lab_l.append(np.full(len(gap), r.label))
            ring = np.concatenate(pts_l)
            if np.any(np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1) < 1e-9):
                raise ValueError("two outline points coincide")
            rings.append(ring)
            ring_keys.append(np.concatenate(key_l))
            ring_labels.append(np.concatenate(lab_l))
        # 5. triangulate each outline with its holes
        side = 1 if p == 0 else -1
        for k, parent in enumerate(hole_of[p]):
            if parent >= 0:
                continue
            members = [k] + [q for q, par in enumerate(hole_of[p]) if par == k]
            uv, faces = _triangulate(rings[k], [rings[q] for q in members[1:]], max_area)
            nb = sum(len(rings[q]) for q in members)
            keys = np.concatenate([*(ring_keys[q] for q in members),
                                   next_key + np.arange(len(uv) - nb)])
            next_key += len(uv) - nb
            labels = np.concatenate([*(ring_labels[q] for q in members), np.full(len(uv) - nb, -1)])
            uv_parts.append(uv)
            side_parts.append(np.full(len(uv), side, dtype=np.int64))
            face_parts.append((faces if side > 0 else faces[:, ::-1]) + offset)
            key_parts.append(keys)
            label_parts.append(labels)
            offset += len(uv)
    # 6. weld by key; split edges that both panels have between the same two seam points
    from dmap.synth.sewing import _split_doubled_edges

    panel_uv, panel_side = np.concatenate(uv_parts), np.concatenate(side_parts)
    faces, keys = np.concatenate(face_parts), np.concatenate(key_parts)
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    vop = np.argsort(np.argsort(first))[inverse.reshape(-1)].astype(np.int64)
    n_before = len(panel_uv)
    panel_uv, panel_side, faces, vop, nv = _split_doubled_edges(panel_uv, panel_side, faces, vop, len(first))
    boundary_label = np.concatenate([np.concatenate(label_parts), np.full(len(panel_uv) - n_before, -1)])
    mf = vop[faces]
    if np.any((mf[:, 0] == mf[:, 1]) | (mf[:, 1] == mf[:, 2]) | (mf[:, 2] == mf[:, 0])):
        raise ValueError("sewing collapsed a face")
    und = np.sort(np.concatenate([mf[:, [0, 1]], mf[:, [1, 2]], mf[:, [2, 0]]]), axis=1)
    if np.unique(und, axis=0, return_counts=True)[1].max() > 2:
        raise ValueError("the sewn mesh is not edge-manifold")
    return (panel_uv, np.asarray(panel_side, dtype=np.int64), np.ascontiguousarray(faces, dtype=np.int64),
            vop, boundary_label.astype(np.int64))


def split_pinched_vertices(faces: np.ndarray, vertex_of_panel: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Gives every fan of faces around a pinched (bow-tie) mesh vertex its own vertex.

    Faces around a mesh vertex form fans: faces joined through the edges at that vertex. A vertex
    with two or more fans is where two parts of the surface touch at one point (``mesh_quality``'s
    ``nonmanifold_vertices``); each fan after the first gets a new mesh vertex (and new panel
    vertices where a panel vertex is in several fans), at the same place. Nothing moves.

    Args:
        faces: ``(F, 3)`` faces over panel vertices.
        vertex_of_panel: ``(P,)`` mesh vertex of each panel vertex.

    Returns:
        ``(faces (F, 3), vertex_of_panel (P',), panel_source (P',), vertex_source (V',))``: the new
        faces and welding, and for each new panel and mesh vertex the old one it copies (unchanged
        arrays, ``arange`` sources, when nothing is pinched).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(faces, dtype=np.int64)
    vop = np.asarray(vertex_of_panel, dtype=np.int64)
    nv = int(vop.max()) + 1 if len(vop) else 0
    mf = vop[faces]
    # corners (f, k) as nodes 3 f + k; the two corners at each end of a shared edge are joined
    f = np.repeat(np.arange(len(faces)), 3)
    k = np.tile(np.arange(3), len(faces))
    a, b = mf[f, k], mf[f, (k + 1) % 3]
    ca, cb = 3 * f + k, 3 * f + (k + 1) % 3
    lo, hi = np.where(a < b, ca, cb), np.where(a < b, cb, ca)
    order = np.lexsort((np.maximum(a, b), np.minimum(a, b)))
    key = np.stack([np.minimum(a, b), np.maximum(a, b)], 1)[order]
    same = np.flatnonzero(np.all(key[1:] == key[:-1], axis=1))
    i, j = order[same], order[same + 1]
    rows, cols = np.r_[lo[i], hi[i]], np.r_[lo[j], hi[j]]
    n = 3 * len(faces)
    _, fan = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False)
    corner_vertex = mf.reshape(-1)
    fans, first = np.unique(fan, return_index=True)
    fan_vertex = corner_vertex[first]
    if len(fans) == len(np.unique(corner_vertex)):
        return faces, vop, np.arange(len(vop)), np.arange(nv)
    # the first fan of each vertex keeps it; the others get new mesh vertices
    rank = np.lexsort((fans, fan_vertex))
    keep = np.zeros(len(fans), dtype=bool)
    keep[rank[np.r_[True, fan_vertex[rank][1:] != fan_vertex[rank][:-1]]]] = True
    fan_id = np.where(keep, fan_vertex, 0)
    fan_id[~keep] = nv + np.arange(int((~keep).sum()))
    vertex_source = np.r_[np.arange(nv), fan_vertex[~keep]]
    new_vertex = fan_id[np.searchsorted(fans, fan)]
    # panel vertices: one per (old panel vertex, new mesh vertex)
    pairs = np.stack([faces.reshape(-1), new_vertex], 1)
    uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
    unused = np.setdiff1d(np.arange(len(vop)), faces.reshape(-1))
    panel_source = np.r_[uniq[:, 0], unused]
    vertex_of_panel = np.r_[uniq[:, 1], vop[unused]]
    return inverse.reshape(-1, 3).astype(np.int64), vertex_of_panel.astype(np.int64), panel_source, vertex_source


def _lift(model: ISPModel, z: torch.Tensor, category, panel_uv: np.ndarray, panel_side: np.ndarray,
          vertex_of_panel: np.ndarray, anchor: np.ndarray | None) -> np.ndarray:
    """Welded rest positions ``(V, 3) float32``: the atlas at each panel vertex (plus ``anchor``),
    averaged over the panel vertices of a mesh vertex."""
    device = model.position_mean.device
    uv_t = torch.as_tensor(panel_uv, dtype=torch.float32, device=device)
    side_t = torch.as_tensor(panel_side, dtype=torch.float32, device=device)
    pos = model.atlas(uv_t, side_t, z, category).cpu().numpy().astype(np.float64)
    if anchor is not None:
        pos = pos + np.asarray(anchor, np.float64).reshape(1, 3)
    nv = int(vertex_of_panel.max()) + 1
    acc = np.zeros((nv, 3))
    cnt = np.zeros(nv)
    np.add.at(acc, vertex_of_panel, pos)
    np.add.at(cnt, vertex_of_panel, 1.0)
    return (acc / cnt[:, None]).astype(np.float32)


def _panel_labels(model: ISPModel, z: torch.Tensor, category, uv: np.ndarray, panel: np.ndarray) -> np.ndarray:
    """``argmax l`` of panel ``panel`` (``(N,)`` 0 front, 1 back) at the UV points ``uv (N, 2)``."""
    device = model.position_mean.device
    _, logits = model.pattern(torch.as_tensor(uv, dtype=torch.float32, device=device), z, category)
    col = torch.as_tensor(np.asarray(panel, dtype=np.int64), device=device)
    return logits[torch.arange(len(col), device=device), col].argmax(-1).cpu().numpy()


def _grid_panels(node_sdf: np.ndarray, g: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(panel_uv, panel_side, faces)`` of both panels clipped from the grid (steps 1-3)."""
    uvs, sides, faces = [], [], []
    offset = 0
    for p, side in ((0, 1), (1, -1)):
        uv, f = clip_grid_mesh(node_sdf[p])
        if len(f) == 0:
            raise ValueError(f"rest_garment_from_latent: the {'front' if side > 0 else 'back'} "
                             f"panel is empty on a {g}x{g} grid")
        if side < 0:
            f = f[:, ::-1]
        uvs.append(uv)
        sides.append(np.full(len(uv), side, dtype=np.int64))
        faces.append(f + offset)
        offset += len(uv)
    return (np.concatenate(uvs), np.concatenate(sides),
            np.ascontiguousarray(np.concatenate(faces)).astype(np.int64))


@torch.no_grad()
def rest_garment_from_latent(model: ISPModel, z: torch.Tensor, category: str | int | None = None,
                             grid_resolution: int = 64, max_weld_distance: float | None = None,
                             seam_labels: Sequence[int] | None = None,
                             anchor: np.ndarray | None = None,
                             cut: np.ndarray | None = None,
                             meshing: str = "grid",
                             edge_length: float | None = None) -> RestGarmentMesh:
    """Rest-state garment mesh ``G_bar`` of a latent code: meshed, sewn, lifted by the atlas.

    Args:
        model: trained ISP.
        z: latent ``(D,)``.
        category: garment category (required for multi-category models).
        grid_resolution: grid cells per side ``G`` (cell size ``2 / G`` UV units): the mesh grid of
            the ``grid`` method, the grid on which the ``outline`` method traces the outline.
        max_weld_distance: ``grid``: UV distance limit for welding, default two grid cells;
            ``outline``: largest mean distance of a sewn front and back seam run, default four.
        seam_labels: label ids to sew; default ``model.config.seam_label_ids``.
        anchor: ``(3,)`` metres added to every rest position. For a model with
            ``config.rest_anchor == "joint"`` pass the rest body's anchor joint
            (``dmap.isp.anchor.rest_anchor_point``) to place the garment on that body; ``None``
            leaves the positions in the model's frame (relative to the anchor for such a model).
        cut: ``(2, G + 1, G + 1)`` values at the grid nodes (front, back; rows along ``v``) of a
            region to cut out of the pattern, positive inside it and in the SDF's UV units: the
            panels are meshed from ``max(s, cut)``, i.e. where both the ISP and ``cut`` put fabric
            (``grid_nodes(G)`` gives the nodes' UV points).
        meshing: ``grid`` (the regular grid clipped by the SDF, the authors' way) or ``outline``
            (the traced outline re-meshed by ``triangle``, seams sharing their points). When the
            outline method fails on a latent, the grid method meshes it and a warning is logged
            (``RestGarmentMesh.meshing`` says which one did).
        edge_length: ``outline``: target edge length in UV units; default one grid cell.

    Returns:
        The mesh (see :class:`RestGarmentMesh`).

    Raises:
        ValueError: a panel of ``z`` is empty on the grid, ``cut`` has the wrong shape, or an
            unknown ``meshing``.
    """
    method = str(meshing)
    if method not in MESHING_METHODS:
        raise ValueError(f"rest_garment_from_latent: meshing={meshing!r} is not one of {', '.join(MESHING_METHODS)}")
    model.eval()
    device = model.position_mean.device
    z = torch.as_tensor(z, dtype=torch.float32, device=device)
    g = grid_resolution
    nodes = torch.as_tensor(grid_nodes(g).reshape(-1, 2), dtype=torch.float32, device=device)
    node_sdf, _ = model.pattern(nodes, z, category)
    node_sdf = node_sdf.cpu().numpy().astype(np.float64)
    if cut is not None:
        cut = np.asarray(cut, np.float64)
        if cut.shape != (2, g + 1, g + 1):
            raise ValueError(f"rest_garment_from_latent: cut must be (2, {g + 1}, {g + 1}), got {cut.shape}")
        node_sdf = np.maximum(node_sdf, cut.reshape(2, -1).T)
    node_sdf = node_sdf.T.reshape(2, g + 1, g + 1)
    seams = model.config.seam_label_ids if seam_labels is None else tuple(seam_labels)
    if method == "outline":
        try:
            panel_uv, panel_side, faces_all, vop, boundary_label = outline_mesh(
                node_sdf, lambda uv, p: _panel_labels(model, z, category, uv, np.full(len(uv), p)), seams,
                2.0 / g if edge_length is None else edge_length, max_weld_distance)
        except (ValueError, RuntimeError) as exc:
            _log.warning("rest_garment_from_latent: the outline method failed (%s); meshing on the %dx%d grid "
                         "instead", exc, g, g)
            method = "grid"
        else:
            vertices = _lift(model, z, category, panel_uv, panel_side, vop, anchor)
            return RestGarmentMesh(panel_uv=panel_uv.astype(np.float32), panel_side=panel_side, faces=faces_all,
                                   vertex_of_panel=vop, vertices=vertices, boundary_label=boundary_label,
                                   meshing=method)
    panel_uv, panel_side, faces_all = _grid_panels(node_sdf, g)
    labels = _panel_labels(model, z, category, panel_uv, (panel_side < 0).astype(np.int64))
    boundary = boundary_vertex_mask(faces_all, len(panel_uv))
    boundary_label = np.where(boundary, labels, -1).astype(np.int64)
    vop = sew_panels(panel_uv, panel_side, boundary_label, seams,
                     2.0 * (2.0 / g) if max_weld_distance is None else max_weld_distance)
    vertices = _lift(model, z, category, panel_uv, panel_side, vop, anchor)
    return RestGarmentMesh(panel_uv=panel_uv.astype(np.float32), panel_side=panel_side,
                           faces=faces_all, vertex_of_panel=vop, vertices=vertices,
                           boundary_label=boundary_label, meshing=method)
