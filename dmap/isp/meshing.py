"""Pattern meshing from the ISP SDF, sewing by labels, and the rest garment ``G_bar``.

The authors' way: a regular UV grid clipped by each panel's SDF.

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
grid finer than the narrowest gap.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree

from dmap.isp.networks import ISPModel
from dmap.isp.sdf import grid_nodes

__all__ = [
    "RestGarmentMesh",
    "boundary_vertex_mask",
    "clip_grid_mesh",
    "rest_garment_from_latent",
    "sew_panels",
]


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
    """

    panel_uv: np.ndarray
    panel_side: np.ndarray
    faces: np.ndarray
    vertex_of_panel: np.ndarray
    vertices: np.ndarray
    boundary_label: np.ndarray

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


@torch.no_grad()
def rest_garment_from_latent(model: ISPModel, z: torch.Tensor, category: str | int | None = None,
                             grid_resolution: int = 64, max_weld_distance: float | None = None,
                             seam_labels: Sequence[int] | None = None,
                             anchor: np.ndarray | None = None,
                             cut: np.ndarray | None = None) -> RestGarmentMesh:
    """Rest-state garment mesh ``G_bar`` of a latent code: meshed, sewn, lifted by the atlas.

    Args:
        model: trained ISP.
        z: latent ``(D,)``.
        category: garment category (required for multi-category models).
        grid_resolution: grid cells per side ``G`` (cell size ``2 / G`` UV units).
        max_weld_distance: UV distance limit for welding; default two grid cells.
        seam_labels: label ids to sew; default ``model.config.seam_label_ids``.
        anchor: ``(3,)`` metres added to every rest position. For a model with
            ``config.rest_anchor == "joint"`` pass the rest body's anchor joint
            (``dmap.isp.anchor.rest_anchor_point``) to place the garment on that body; ``None``
            leaves the positions in the model's frame (relative to the anchor for such a model).
        cut: ``(2, G + 1, G + 1)`` values at the grid nodes (front, back; rows along ``v``) of a
            region to cut out of the pattern, positive inside it and in the SDF's UV units: the
            panels are meshed from ``max(s, cut)``, i.e. where both the ISP and ``cut`` put fabric
            (``grid_nodes(G)`` gives the nodes' UV points).

    Returns:
        The mesh (see :class:`RestGarmentMesh`).

    Raises:
        ValueError: a panel of ``z`` is empty on the grid, or ``cut`` has the wrong shape.
    """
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
    uvs, sides, faces = [], [], []
    offset = 0
    for p, side in ((0, 1), (1, -1)):
        uv, f = clip_grid_mesh(node_sdf[:, p].reshape(g + 1, g + 1))
        if len(f) == 0:
            raise ValueError(f"rest_garment_from_latent: the {'front' if side > 0 else 'back'} "
                             f"panel is empty on a {g}x{g} grid")
        if side < 0:
            f = f[:, ::-1]
        uvs.append(uv)
        sides.append(np.full(len(uv), side, dtype=np.int64))
        faces.append(f + offset)
        offset += len(uv)
    panel_uv = np.concatenate(uvs)
    panel_side = np.concatenate(sides)
    faces_all = np.ascontiguousarray(np.concatenate(faces)).astype(np.int64)
    uv_t = torch.as_tensor(panel_uv, dtype=torch.float32, device=device)
    _, logits = model.pattern(uv_t, z, category)
    col = torch.as_tensor((panel_side < 0).astype(np.int64), device=device)
    labels = logits[torch.arange(len(col), device=device), col].argmax(-1).cpu().numpy()
    boundary = boundary_vertex_mask(faces_all, len(panel_uv))
    boundary_label = np.where(boundary, labels, -1).astype(np.int64)
    seams = model.config.seam_label_ids if seam_labels is None else tuple(seam_labels)
    vop = sew_panels(panel_uv, panel_side, boundary_label, seams,
                     2.0 * (2.0 / g) if max_weld_distance is None else max_weld_distance)
    side_t = torch.as_tensor(panel_side, dtype=torch.float32, device=device)
    pos = model.atlas(uv_t, side_t, z, category).cpu().numpy().astype(np.float64)
    if anchor is not None:
        pos = pos + np.asarray(anchor, np.float64).reshape(1, 3)
    nv = int(vop.max()) + 1
    acc = np.zeros((nv, 3))
    cnt = np.zeros(nv)
    np.add.at(acc, vop, pos)
    np.add.at(cnt, vop, 1.0)
    vertices = (acc / cnt[:, None]).astype(np.float32)
    return RestGarmentMesh(panel_uv=panel_uv.astype(np.float32), panel_side=panel_side,
                           faces=faces_all, vertex_of_panel=vop, vertices=vertices,
                           boundary_label=boundary_label)
