"""UV position maps (paper Eq. uv_map / uv_mask) and their network layout.

Layout (``docs/conventions.md``): a UV map ``U`` has shape ``(2, 3, R, R)`` (panel 0 = front, side
+1; panel 1 = back, side -1; 3 = world ``(x, y, z)`` in metres). Cell ``(i, j)`` has its centre at
``u = -1 + (j + 0.5) * 2 / R``, ``v = 1 - (i + 0.5) * 2 / R`` (row 0 is the top). Empty cells hold
the sentinel ``(-1, -1, -1)`` and 0 in the mask ``M`` of shape ``(2, R, R)``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmap._checks import is_torch

SENTINEL = -1.0
"""Value of every channel of an empty UV-map cell (the paper's empty set symbol)."""


def cell_centers(resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """UV coordinates of the cell centres of one panel.

    Args:
        resolution: ``R``.

    Returns:
        ``u (R,)`` per column ``j`` and ``v (R,)`` per row ``i``.
    """
    k = (np.arange(resolution) + 0.5) * 2.0 / resolution
    return -1.0 + k, 1.0 - k


def uv_to_cell(uv: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous cell coordinates of UV points (cell ``(i, j)``'s centre is at ``(i, j)``).

    Args:
        uv: ``(N, 2)`` ``(u, v)`` in ``[-1, 1]^2``.
        resolution: ``R``.

    Returns:
        ``row (N,)`` and ``col (N,)`` as floats; ``floor(x + 0.5)`` gives the containing cell.
    """
    col = (uv[:, 0] + 1.0) * resolution / 2.0 - 0.5
    row = (1.0 - uv[:, 1]) * resolution / 2.0 - 0.5
    return row, col


def side_to_panel(side: np.ndarray) -> np.ndarray:
    """Panel index of a side sign: ``> 0`` -> 0 (front), ``< 0`` -> 1 (back), 0 -> -1 (none)."""
    side = np.asarray(side)
    return np.where(side > 0, 0, np.where(side < 0, 1, -1)).astype(np.int64)


def rasterize_uv_map(
    panel_uv: np.ndarray,
    panel_side: np.ndarray,
    faces: np.ndarray,
    panel_positions: np.ndarray,
    resolution: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Rasterise a sewn garment into its UV position map ``U`` and panel mask ``M``.

    A cell is inside when its centre lies inside (or on the edge of) a face of that panel; its
    value is the barycentric interpolation of the face's 3D corner positions at the centre.
    Degenerate (zero-area in UV) faces are skipped. Vectorised over faces and candidate cells.

    Args:
        panel_uv: ``(P, 2)`` panel-vertex UV coordinates in ``[-1, 1]^2``.
        panel_side: ``(P,)`` +1 front / -1 back per panel vertex.
        faces: ``(F, 3)`` panel-vertex indices; every face lies in one panel (side of corner 0 is
            used).
        panel_positions: ``(P, 3)`` 3D position of every panel vertex (e.g.
            ``vertices[vertex_of_panel]``).
        resolution: ``R``.

    Returns:
        ``uv_map (2, 3, R, R) float32`` (sentinel -1 outside) and ``mask (2, R, R) bool``.
    """
    uv = np.asarray(panel_uv, dtype=np.float64)
    side = np.asarray(panel_side)
    faces = np.asarray(faces, dtype=np.int64)
    pos = np.asarray(panel_positions, dtype=np.float64)
    R = int(resolution)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"panel_uv must have shape (P, 2), got {uv.shape}")
    if pos.shape != (len(uv), 3):
        raise ValueError(f"panel_positions must have shape {(len(uv), 3)}, got {pos.shape}")
    if side.shape != (len(uv),):
        raise ValueError(f"panel_side must have shape {(len(uv),)}, got {side.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"faces must have shape (F, 3), got {faces.shape}")
    if R <= 0:
        raise ValueError(f"resolution must be positive, got {R}")

    uv_map = np.full((2, 3, R, R), SENTINEL, dtype=np.float32)
    mask = np.zeros((2, R, R), dtype=bool)
    if len(faces) == 0:
        return uv_map, mask

    panel = side_to_panel(side[faces[:, 0]])
    # Triangle corners in continuous cell coordinates (col = x, row = y).
    row, col = uv_to_cell(uv, R)
    cx, cy = col[faces], row[faces]  # (F, 3)
    area2 = (cx[:, 1] - cx[:, 0]) * (cy[:, 2] - cy[:, 0]) - (cx[:, 2] - cx[:, 0]) * (cy[:, 1] - cy[:, 0])
    keep = (np.abs(area2) > 1e-12) & (panel >= 0)
    j0 = np.clip(np.ceil(cx.min(1) - 1e-9), 0, R - 1).astype(np.int64)
    j1 = np.clip(np.floor(cx.max(1) + 1e-9), 0, R - 1).astype(np.int64)
    i0 = np.clip(np.ceil(cy.min(1) - 1e-9), 0, R - 1).astype(np.int64)
    i1 = np.clip(np.floor(cy.max(1) + 1e-9), 0, R - 1).astype(np.int64)
    nj, ni = j1 - j0 + 1, i1 - i0 + 1
    keep &= (cx.max(1) >= -1e-9) & (cx.min(1) <= R - 1 + 1e-9) & (cy.max(1) >= -1e-9) & (cy.min(1) <= R - 1 + 1e-9)
    keep &= (nj > 0) & (ni > 0)
    fid = np.nonzero(keep)[0]
    if len(fid) == 0:
        return uv_map, mask
    count = (nj * ni)[fid]
    f = np.repeat(fid, count)
    start = np.repeat(np.cumsum(count) - count, count)
    k = np.arange(len(f)) - start
    jj = j0[f] + k % nj[f]
    ii = i0[f] + k // nj[f]

    # Barycentric coordinates of the cell centres (jj, ii) in their candidate faces.
    x0, y0 = cx[f, 0], cy[f, 0]
    e1x, e1y = cx[f, 1] - x0, cy[f, 1] - y0
    e2x, e2y = cx[f, 2] - x0, cy[f, 2] - y0
    px, py = jj - x0, ii - y0
    a = area2[f]
    b1 = (px * e2y - py * e2x) / a
    b2 = (e1x * py - e1y * px) / a
    b0 = 1.0 - b1 - b2
    eps = 1e-9
    inside = (b0 >= -eps) & (b1 >= -eps) & (b2 >= -eps)
    f, ii, jj = f[inside], ii[inside], jj[inside]
    w = np.stack([b0[inside], b1[inside], b2[inside]], -1)
    values = np.einsum("nk,nkc->nc", w, pos[faces[f]])
    p = panel[f]
    uv_map[p, :, ii, jj] = values.astype(np.float32)
    mask[p, ii, jj] = True
    return uv_map, mask


def fill_nearest(uv_map: np.ndarray, valid: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Fill the cells of ``target`` that are not ``valid`` from the nearest valid cell.

    Distances are in cells of the same panel; a panel with no valid cell borrows from the other
    panel at the same ``(u, v)`` (front and back share their side seams there). Valid cells inside
    ``target`` keep their own value; everything outside ``target`` becomes the sentinel.

    Args:
        uv_map: ``(2, 3, R, R)`` positions (values outside ``valid`` are ignored).
        valid: ``(2, R, R)`` bool, the cells to copy from.
        target: ``(2, R, R)`` bool, the cells the result must fill.

    Returns:
        ``(2, 3, R, R)`` float32.

    Raises:
        ValueError: no valid cell at all.
    """
    from scipy.spatial import cKDTree

    uv_map = np.asarray(uv_map, dtype=np.float32)
    valid = np.asarray(valid, dtype=bool)
    target = np.asarray(target, dtype=bool)
    if not valid.any():
        raise ValueError("fill_nearest: the UV map has no valid cell to fill from")
    R = valid.shape[-1]
    out = np.full((2, 3, R, R), SENTINEL, np.float32)
    ii, jj = np.mgrid[0:R, 0:R]
    for p in range(2):
        tgt = target[p]
        if not tgt.any():
            continue
        src_panel = p if valid[p].any() else 1 - p
        src = valid[src_panel]
        _, idx = cKDTree(np.stack([ii[src], jj[src]], axis=1)).query(np.stack([ii[tgt], jj[tgt]], axis=1))
        out[p][:, tgt] = uv_map[src_panel][:, src][:, idx]
        keep = valid[p] & tgt
        out[p][:, keep] = uv_map[p][:, keep]
    return out


def rasterize_garment(mesh: Any, positions: Any, resolution: int, region: Any = None) -> np.ndarray:
    """UV map of a garment mesh's topology with other vertex positions, optionally filled on a region.

    Args:
        mesh: ``dmap.types.GarmentMeshData`` (its pattern: ``panel_uv``, ``panel_side``, ``faces``,
            ``vertex_of_panel``).
        positions: ``(V, 3)`` a position per welded vertex (e.g. the mesh skinned to a body).
        resolution: ``R``.
        region: ``(2, R, R)`` bool: the cells the result must fill (cells the pattern's faces do
            not cover take the nearest covered cell, :func:`fill_nearest`); ``None`` keeps the
            rasterised cells alone.

    Returns:
        ``(2, 3, R, R)`` float32 (sentinel outside the filled cells).

    Raises:
        ValueError: the pattern covers no cell.
    """
    uv_map, mask = rasterize_uv_map(np.asarray(mesh.panel_uv), np.asarray(mesh.panel_side), np.asarray(mesh.faces),
                                    np.asarray(positions, np.float64)[np.asarray(mesh.vertex_of_panel)],
                                    int(resolution))
    if not mask.any():
        raise ValueError("rasterize_garment: the garment's pattern covers no UV cell; use a finer pattern "
                         "mesh or a lower resolution")
    if region is None:
        return uv_map
    return fill_nearest(uv_map, mask, np.asarray(region, bool))


def blend_observations(guess: np.ndarray, observed_uv: np.ndarray, observed: np.ndarray,
                       region: np.ndarray, smoothing: int = 200) -> np.ndarray:
    """Move a complete guess onto the observed cells, smoothly (observations win where they exist).

    The residual ``observed_uv - guess`` is known on the observed cells; inside each panel that
    has observations it is extended over ``region`` by nearest-neighbour filling
    (:func:`fill_nearest`) and then relaxed by ``smoothing`` Jacobi iterations of the 4-neighbour
    mean with the observed cells held fixed (towards the harmonic extension, so the correction has
    no seams where the nearest observed cell changes). A panel without observations takes the
    other panel's extended residual at the same ``(u, v)`` (front and back meet at their side
    seams there). The result is ``guess + residual`` inside ``region``, exactly ``observed_uv`` on
    the observed cells and the sentinel elsewhere.

    Args:
        guess: ``(2, 3, R, R)`` positions, valid on every cell of ``region``.
        observed_uv: ``(2, 3, R, R)`` observed positions (read on ``observed`` only).
        observed: ``(2, R, R)`` bool, the observed cells (those outside ``region`` are ignored).
        region: ``(2, R, R)`` bool, the cells of the result.
        smoothing: Jacobi iterations (0: the nearest-neighbour extension alone).

    Returns:
        ``(2, 3, R, R)`` float32.
    """
    guess = np.asarray(guess, np.float32)
    region = np.asarray(region, bool)
    observed = np.asarray(observed, bool) & region
    if not observed.any():
        return np.where(region[:, None], guess, SENTINEL).astype(np.float32)
    diff = np.asarray(observed_uv, np.float32) - guess
    seen = observed.any(axis=(1, 2))  # (2,) panels with observations
    residual = fill_nearest(np.where(observed[:, None], diff, 0.0), observed, region & seen[:, None, None])
    residual = np.where((region & seen[:, None, None])[:, None], residual, 0.0)
    free = region & ~observed & seen[:, None, None]  # (2, R, R)
    if smoothing > 0 and free.any():
        wpad = np.pad(region.astype(np.float32), ((0, 0), (1, 1), (1, 1)))
        count = wpad[:, :-2, 1:-1] + wpad[:, 2:, 1:-1] + wpad[:, 1:-1, :-2] + wpad[:, 1:-1, 2:]
        update = (free & (count > 0))[:, None]
        count = np.maximum(count, 1.0)[:, None]
        for _ in range(int(smoothing)):
            p = np.pad(residual, ((0, 0), (0, 0), (1, 1), (1, 1)))  # zero outside region already
            total = p[..., :-2, 1:-1] + p[..., 2:, 1:-1] + p[..., 1:-1, :-2] + p[..., 1:-1, 2:]
            residual = np.where(update, total / count, residual)
    if not seen.all():
        residual = fill_nearest(residual, region & seen[:, None, None], region)
    out = np.where(region[:, None], guess + residual, SENTINEL)
    out = np.where(observed[:, None], np.asarray(observed_uv, np.float32), out)
    return out.astype(np.float32)


def _mask_of(uv_map: np.ndarray) -> np.ndarray:
    return ~np.all(uv_map == SENTINEL, axis=1)


def sample_uv_map(
    uv_map: Any,
    uv: np.ndarray,
    side: np.ndarray,
    mask: np.ndarray | None = None,
):
    """Sample a UV map at UV points, bilinearly where possible (e.g. pattern vertices).

    Cell values live at cell centres. Inside the grid of centres the value is the bilinear mix of
    the four surrounding cells; near the border the coordinates are clamped to the outer centres.
    Where the bilinear footprint (the cells with non-zero weight) touches an empty cell, the point
    takes the value of the nearest valid cell of its panel instead (mask-aware fallback).

    Args:
        uv_map: ``(2, 3, R, R)`` numpy array or torch tensor (differentiable w.r.t. the map).
        uv: ``(N, 2)`` UV points.
        side: ``(N,)`` side sign per point (> 0 front panel, < 0 back panel).
        mask: ``(2, R, R)`` bool; by default, cells not equal to the sentinel.

    Returns:
        ``(N, 3)`` positions, same kind (numpy/torch) and dtype as ``uv_map``.

    Raises:
        ValueError: a point has side 0, or its panel has no valid cell.
    """
    m_np = uv_map.detach().cpu().numpy() if is_torch(uv_map) else np.asarray(uv_map)
    if m_np.ndim != 4 or m_np.shape[:2] != (2, 3) or m_np.shape[2] != m_np.shape[3]:
        raise ValueError(f"uv_map must have shape (2, 3, R, R), got {tuple(m_np.shape)}")
    R = m_np.shape[-1]
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    panel = side_to_panel(np.asarray(side).reshape(-1))
    if len(panel) != len(uv):
        raise ValueError(f"side has {len(panel)} entries for {len(uv)} uv points")
    if (panel < 0).any():
        raise ValueError("side must be non-zero (> 0 front, < 0 back) for every point")
    valid = _mask_of(m_np) if mask is None else np.asarray(mask, dtype=bool)
    if valid.shape != (2, R, R):
        raise ValueError(f"mask must have shape {(2, R, R)}, got {valid.shape}")

    row, col = uv_to_cell(uv, R)
    row = np.clip(row, 0.0, R - 1.0)
    col = np.clip(col, 0.0, R - 1.0)
    r0 = np.clip(np.floor(row).astype(np.int64), 0, max(R - 2, 0))
    c0 = np.clip(np.floor(col).astype(np.int64), 0, max(R - 2, 0))
    r1, c1 = np.minimum(r0 + 1, R - 1), np.minimum(c0 + 1, R - 1)
    fr, fc = row - r0, col - c0
    rows = np.stack([r0, r0, r1, r1], -1)
    cols = np.stack([c0, c1, c0, c1], -1)
    w = np.stack([(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc], -1)
    ok = valid[panel[:, None], rows, cols] | (w <= 1e-12)
    bad = ~ok.all(1)
    if bad.any():
        from scipy.spatial import cKDTree

        for p in (0, 1):
            sel = bad & (panel == p)
            if not sel.any():
                continue
            vi, vj = np.nonzero(valid[p])
            if len(vi) == 0:
                raise ValueError(f"panel {p} of the UV map has no valid cell to sample")
            _, nn = cKDTree(np.stack([vi, vj], -1)).query(np.stack([row[sel], col[sel]], -1))
            rows[sel] = vi[nn][:, None]
            cols[sel] = vj[nn][:, None]
            w[sel] = np.array([1.0, 0.0, 0.0, 0.0])

    if is_torch(uv_map):
        import torch

        pt = torch.as_tensor(panel, device=uv_map.device)
        rt = torch.as_tensor(rows, device=uv_map.device)
        ct = torch.as_tensor(cols, device=uv_map.device)
        vals = uv_map.permute(0, 2, 3, 1)[pt[:, None], rt, ct]  # (N, 4, 3)
        wt = torch.as_tensor(w, dtype=uv_map.dtype, device=uv_map.device)
        return (wt[..., None] * vals).sum(1)
    vals = m_np.transpose(0, 2, 3, 1)[panel[:, None], rows, cols]  # (N, 4, 3)
    return (w[..., None] * vals).sum(1).astype(m_np.dtype)


def to_network_layout(uv_map: Any, mask: Any):
    """Put front and back panels side by side for the prior's network: ``[U ; M]``.

    Normalisation of positions (per category) is not done here (see ``dmap.isp``).

    Args:
        uv_map: ``(..., 2, 3, R, R)`` numpy array or torch tensor.
        mask: ``(..., 2, R, R)`` bool/0-1 mask.

    Returns:
        ``(..., 4, R, 2R)``: channels 0-2 the positions, channel 3 the mask as 0/1 float; the front
        panel in columns ``[0, R)``, the back panel in ``[R, 2R)``.
    """
    if uv_map.shape[-4:-2] != (2, 3) or tuple(mask.shape[-3:]) != (2,) + tuple(uv_map.shape[-2:]):
        raise ValueError(f"expected uv_map (..., 2, 3, R, R) and mask (..., 2, R, R), got "
                         f"{tuple(uv_map.shape)} and {tuple(mask.shape)}")
    if is_torch(uv_map):
        import torch

        m = torch.as_tensor(mask, device=uv_map.device).to(uv_map.dtype).unsqueeze(-3)
        x = torch.cat([uv_map, m], dim=-3)  # (..., 2, 4, R, R)
        return torch.cat([x[..., 0, :, :, :], x[..., 1, :, :, :]], dim=-1)
    m = np.asarray(mask).astype(uv_map.dtype)[..., None, :, :]
    x = np.concatenate([uv_map, m], axis=-3)
    return np.concatenate([x[..., 0, :, :, :], x[..., 1, :, :, :]], axis=-1)


def from_network_layout(x: Any, threshold: float = 0.5):
    """Inverse of :func:`to_network_layout`.

    Args:
        x: ``(..., 4, R, 2R)`` numpy array or torch tensor.
        threshold: mask channel values above it are inside.

    Returns:
        ``uv_map (..., 2, 3, R, R)`` with the sentinel written where the mask is 0, and
        ``mask (..., 2, R, R) bool``.
    """
    if x.shape[-3] != 4 or x.shape[-1] != 2 * x.shape[-2]:
        raise ValueError(f"expected (..., 4, R, 2R), got {tuple(x.shape)}")
    R = x.shape[-2]
    if is_torch(x):
        import torch

        panels = torch.stack([x[..., :R], x[..., R:]], dim=-4)  # (..., 2, 4, R, R)
        mask = panels[..., 3, :, :] > threshold
        uv_map = torch.where(mask.unsqueeze(-3), panels[..., :3, :, :],
                             torch.full_like(panels[..., :3, :, :], SENTINEL))
        return uv_map, mask
    panels = np.stack([x[..., :R], x[..., R:]], axis=-4)
    mask = panels[..., 3, :, :] > threshold
    uv_map = np.where(mask[..., None, :, :], panels[..., :3, :, :], SENTINEL).astype(x.dtype)
    return uv_map, mask


__all__ = [
    "SENTINEL",
    "blend_observations",
    "cell_centers",
    "fill_nearest",
    "from_network_layout",
    "rasterize_garment",
    "rasterize_uv_map",
    "sample_uv_map",
    "side_to_panel",
    "to_network_layout",
    "uv_to_cell",
]
