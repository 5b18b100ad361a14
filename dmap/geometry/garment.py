"""Garment meshes from UV position maps (paper Sec. 4.3.2, last sentence).

"With the generated UV map U^, we update the vertices of G_rest to get the recovered mesh G": the
posed mesh keeps the rest mesh's topology and sewing pattern; every panel vertex reads the completed
map at its pattern point ``(u, v)`` on its panel, and the panel vertices that a seam welds into one
mesh vertex (one on the front panel, one on the back) are averaged.

Sampling is bilinear between cell centres. Where a pattern point's bilinear footprint touches an
empty cell (along the panel boundary, i.e. at hems, waistbands and seams) the default
``boundary="linear"`` fits an affine function of ``(u, v)`` to the valid cells of the 3 x 3 block
around the nearest valid cell (least squares, with a small ridge on the slopes so that one cell or a
line of cells still gives a constant or a 1D slope) and evaluates it at the point: a first-order
extrapolation. ``boundary="nearest"`` takes the nearest valid cell's value instead
(:func:`dmap.geometry.uvmap.sample_uv_map`); it pulls every boundary vertex inwards by up to about a
cell (about 1-2 cm of fabric at R = 64). On the four fixture garments at R = 64 the largest vertex
error of a mesh re-sampled from its own rasterised map drops from about 1.0-1.2 local cell sizes
(nearest) to well under one (linear).

Only NumPy and SciPy are needed (through :func:`dmap.geometry.uvmap.sample_uv_map`); torch tensors
are accepted and converted.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmap._checks import to_numpy
from dmap.errors import InputError
from dmap.geometry.uvmap import SENTINEL, sample_uv_map, side_to_panel, uv_to_cell
from dmap.types import GarmentMeshData

__all__ = ["keep_faces", "posed_mesh_from_uv_map", "panel_positions_from_uv_map"]

BOUNDARY_MODES = ("linear", "nearest")
_RIDGE = 1e-3  # ridge on the slopes of the boundary fit (cell units), see the module docstring


def _checked_map(uv_map: Any, uv_mask: Any | None) -> tuple[np.ndarray, np.ndarray]:
    """Validate a UV map and its mask.

    Args:
        uv_map: ``(2, 3, R, R)`` metres.
        uv_mask: ``(2, R, R)`` bool, or ``None`` (cells that are not the sentinel).

    Returns:
        ``(uv_map float64 with invalid cells zeroed, mask bool)``.
    """
    m = np.asarray(to_numpy(uv_map), dtype=np.float64)
    if m.ndim != 4 or m.shape[:2] != (2, 3) or m.shape[2] != m.shape[3]:
        raise InputError(f"posed_mesh_from_uv_map: uv_map must be (2, 3, R, R), got {tuple(m.shape)}")
    r = m.shape[-1]
    if uv_mask is None:
        mask = ~np.all(m == SENTINEL, axis=1)
    else:
        mask = np.asarray(to_numpy(uv_mask)).astype(bool)
        if mask.shape != (2, r, r):
            raise InputError(f"posed_mesh_from_uv_map: uv_mask must be (2, {r}, {r}), got {tuple(mask.shape)}")
    if not mask.any():
        raise InputError("posed_mesh_from_uv_map: the UV map is empty (no valid cell); "
                         "the garment prior produced no garment")
    bad = int((~np.isfinite(m).all(axis=1) & mask).sum())
    if bad:
        raise InputError(f"posed_mesh_from_uv_map: the UV map has {bad} NaN or infinite cells inside its "
                         "mask; the prior's sampler diverged")
    # Invalid cells may hold NaN; zero them so that a zero bilinear weight never meets a NaN.
    m = np.where(mask[:, None], m, 0.0)
    return m, mask


def panel_positions_from_uv_map(panel_uv: Any, panel_side: Any, uv_map: Any,
                                uv_mask: Any | None = None, boundary: str = "linear") -> np.ndarray:
    """Sample a UV map at pattern points (bilinear, nearest valid cell of the panel as fallback).

    Args:
        panel_uv: ``(P, 2)`` pattern coordinates in ``[-1, 1]^2``.
        panel_side: ``(P,)`` +1 front / -1 back.
        uv_map: ``(2, 3, R, R)`` metres (numpy or torch).
        uv_mask: ``(2, R, R)`` bool valid cells, or ``None`` (cells that are not the sentinel).
        boundary: ``"linear"`` or ``"nearest"``: how points whose bilinear footprint leaves the mask
            are sampled (module docstring).

    Returns:
        ``(P, 3) float64`` positions in metres.

    Raises:
        InputError: the map is malformed, empty, has NaN inside its mask, or a panel that has pattern
            points has no valid cell.
    """
    if boundary not in BOUNDARY_MODES:
        raise InputError(f"panel_positions_from_uv_map: boundary={boundary!r} is not one of "
                         f"{', '.join(BOUNDARY_MODES)}")
    m, mask = _checked_map(uv_map, uv_mask)
    uv = np.asarray(to_numpy(panel_uv), dtype=np.float64)
    side = np.asarray(to_numpy(panel_side)).reshape(-1)
    if uv.ndim != 2 or uv.shape[1] != 2 or side.shape != (len(uv),):
        raise InputError(f"panel_positions_from_uv_map: panel_uv must be (P, 2) and panel_side (P,), got "
                         f"{tuple(uv.shape)} and {tuple(side.shape)}")
    panel = side_to_panel(side)
    if (panel < 0).any():
        raise InputError("panel_positions_from_uv_map: panel_side must be +1 or -1 for every panel vertex")
    for p, name in ((0, "front"), (1, "back")):
        if (panel == p).any() and not mask[p].any():
            raise InputError(f"posed_mesh_from_uv_map: the {name} panel of the UV map is empty but the "
                             f"mesh has {int((panel == p).sum())} {name} panel vertices")
    if len(uv) == 0:
        return np.zeros((0, 3))
    out = sample_uv_map(m, uv, side, mask)
    if boundary == "linear":
        bad = _outside_footprint(uv, panel, mask)
        if bad.any():
            out[bad] = _boundary_fit(m, mask, uv[bad], panel[bad])
    return out


def _outside_footprint(uv: np.ndarray, panel: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Points whose bilinear footprint touches an empty cell (as in ``sample_uv_map``).

    Args:
        uv: ``(N, 2)``; panel: ``(N,)`` 0/1; mask: ``(2, R, R)``.

    Returns:
        ``(N,) bool``.
    """
    r = mask.shape[-1]
    row, col = uv_to_cell(uv, r)
    row, col = np.clip(row, 0.0, r - 1.0), np.clip(col, 0.0, r - 1.0)
    r0 = np.clip(np.floor(row).astype(np.int64), 0, max(r - 2, 0))
    c0 = np.clip(np.floor(col).astype(np.int64), 0, max(r - 2, 0))
    r1, c1 = np.minimum(r0 + 1, r - 1), np.minimum(c0 + 1, r - 1)
    fr, fc = row - r0, col - c0
    rows = np.stack([r0, r0, r1, r1], -1)
    cols = np.stack([c0, c1, c0, c1], -1)
    w = np.stack([(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc], -1)
    ok = mask[panel[:, None], rows, cols] | (w <= 1e-12)
    return ~ok.all(1)


def _boundary_fit(m: np.ndarray, mask: np.ndarray, uv: np.ndarray, panel: np.ndarray) -> np.ndarray:
    """First-order extrapolation from the valid cells around the nearest valid cell.

    Args:
        m: ``(2, 3, R, R)`` map (finite on ``mask``); mask: ``(2, R, R)``.
        uv: ``(N, 2)`` points; panel: ``(N,)`` 0/1 (each panel has a valid cell).

    Returns:
        ``(N, 3)`` positions.
    """
    from scipy.spatial import cKDTree

    r = mask.shape[-1]
    row, col = uv_to_cell(uv, r)
    i0 = np.zeros(len(uv), np.int64)
    j0 = np.zeros(len(uv), np.int64)
    for p in (0, 1):
        sel = panel == p
        if not sel.any():
            continue
        vi, vj = np.nonzero(mask[p])
        _, nn = cKDTree(np.stack([vi, vj], -1)).query(np.stack([row[sel], col[sel]], -1))
        i0[sel], j0[sel] = vi[nn], vj[nn]
    d = np.arange(-1, 2)
    di = np.repeat(d, 3)[None]                                   # (1, 9)
    dj = np.tile(d, 3)[None]
    ii, jj = i0[:, None] + di, j0[:, None] + dj                   # (N, 9)
    inside = (ii >= 0) & (ii < r) & (jj >= 0) & (jj < r)
    ii_c, jj_c = np.clip(ii, 0, r - 1), np.clip(jj, 0, r - 1)
    w = (inside & mask[panel[:, None], ii_c, jj_c]).astype(np.float64)   # (N, 9)
    y = m.transpose(0, 2, 3, 1)[panel[:, None], ii_c, jj_c]       # (N, 9, 3)
    a = np.stack([np.ones_like(w), di + 0.0 * w, dj + 0.0 * w], -1)   # (N, 9, 3): 1, d_row, d_col
    aw = a * w[..., None]
    normal = np.einsum("nki,nkj->nij", aw, a) + np.diag([0.0, _RIDGE, _RIDGE])
    rhs = np.einsum("nki,nkc->nic", aw, y)
    coef = np.linalg.solve(normal, rhs)                           # (N, 3, 3)
    off_r = np.clip(row - i0, -2.0, 2.0)
    off_c = np.clip(col - j0, -2.0, 2.0)
    basis = np.stack([np.ones_like(off_r), off_r, off_c], -1)     # (N, 3)
    return np.einsum("ni,nic->nc", basis, coef)


def posed_mesh_from_uv_map(rest_mesh: GarmentMeshData, uv_map: Any,
                           uv_mask: Any | None = None, boundary: str = "linear") -> GarmentMeshData:
    """The posed garment ``G``: the rest mesh's vertices moved onto a (completed) UV map.

    Each panel vertex ``(u, v, side)`` samples ``uv_map`` bilinearly at its pattern point (with a
    first-order extrapolation from the nearest valid cells, or their value, where the bilinear
    footprint leaves the mask: ``boundary``, see the module docstring); the
    samples of panel vertices welded into one mesh vertex (seams) are averaged. Topology, pattern and
    category are those of ``rest_mesh``.

    Args:
        rest_mesh: ``G_rest`` with ``P`` panel vertices and ``V`` mesh vertices.
        uv_map: ``U^``, ``(2, 3, R, R)`` metres, panel 0 front (numpy or torch).
        uv_mask: ``(2, R, R)`` bool valid cells, or ``None`` (cells that are not the sentinel).
        boundary: ``"linear"`` (default) or ``"nearest"``.

    Returns:
        The posed mesh; ``vertices (V, 3) float32``.

    Raises:
        InputError: the map is malformed, empty or has NaN/inf inside its mask, or a panel of the mesh
            has no valid cell in the map.
    """
    pos = panel_positions_from_uv_map(rest_mesh.panel_uv, rest_mesh.panel_side, uv_map, uv_mask, boundary)
    vop = np.asarray(to_numpy(rest_mesh.vertex_of_panel), dtype=np.int64)
    nv = int(np.asarray(to_numpy(rest_mesh.vertices)).shape[0])
    if len(vop) and (vop.min() < 0 or vop.max() >= nv):
        raise InputError(f"posed_mesh_from_uv_map: vertex_of_panel indexes outside [0, {nv})")
    acc = np.zeros((nv, 3))
    cnt = np.zeros(nv)
    np.add.at(acc, vop, pos)
    np.add.at(cnt, vop, 1.0)
    if (cnt == 0).any():
        raise InputError(f"posed_mesh_from_uv_map: {int((cnt == 0).sum())} mesh vertices have no panel vertex")
    vertices = (acc / cnt[:, None]).astype(np.float32)
    return GarmentMeshData(
        category=rest_mesh.category,
        vertices=vertices,
        panel_uv=to_numpy(rest_mesh.panel_uv),
        panel_side=to_numpy(rest_mesh.panel_side),
        faces=to_numpy(rest_mesh.faces),
        vertex_of_panel=vop,
    )


def keep_faces(mesh: GarmentMeshData, keep: Any) -> GarmentMeshData:
    """The mesh with only the faces ``keep`` selects, and the vertices they use.

    Panel vertices and welded vertices that no kept face uses are dropped and the rest renumbered
    in their old order (so a welded vertex keeps its panel vertices).

    Args:
        mesh: the garment mesh.
        keep: ``(F,)`` bool, one per face.

    Returns:
        A new :class:`GarmentMeshData` of the same category.

    Raises:
        InputError: ``keep`` has the wrong shape or keeps no face.
    """
    keep = np.asarray(to_numpy(keep)).astype(bool)
    faces = np.asarray(mesh.faces, np.int64)
    if keep.shape != (len(faces),):
        raise InputError(f"keep_faces: keep must be ({len(faces)},) bool, got {keep.shape}")
    if not keep.any():
        raise InputError("keep_faces: no face is kept")
    faces = faces[keep]
    used = np.zeros(len(mesh.panel_uv), bool)
    used[faces.ravel()] = True
    panel_index = np.cumsum(used) - 1
    vop = np.asarray(mesh.vertex_of_panel, np.int64)[used]
    welded_used = np.zeros(len(mesh.vertices), bool)
    welded_used[vop] = True
    welded_index = np.cumsum(welded_used) - 1
    return GarmentMeshData(category=mesh.category, vertices=np.asarray(mesh.vertices)[welded_used],
                           panel_uv=np.asarray(mesh.panel_uv)[used], panel_side=np.asarray(mesh.panel_side)[used],
                           faces=panel_index[faces], vertex_of_panel=welded_index[vop])
