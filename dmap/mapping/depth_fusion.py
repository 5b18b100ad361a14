"""Garment depth refined by the normals: a screened Poisson fusion of D^g with N (not in the paper).

The mapping network's garment depth ``D^g`` sits at the right distance from the body but its relief
is coarse (``examples/mapping_error_budget.py``: almost all of the learned mapping's Chamfer error
is its depth). The normal maps hold that relief exactly at the front (N_F is an observation) and
approximately at the back (N_B is the back-normal model's). For each view this module solves, over
the garment pixels ``p``,

    min_D  sum_{p~q} w_pq (D_q - D_p - g_pq)^2  +  screen * sum_p (D_p - D^g_p)^2

where ``p~q`` are horizontally or vertically neighbouring garment pixels and ``g_pq`` is the depth
step the normals predict between them (the mean of both pixels' slopes times the metres per
pixel). With the frames of ``docs/conventions.md`` (pixel ``x`` = column, ``y`` = row downwards,
camera-frame normals with ``n_z > 0`` towards the camera in both views, the back view mirrored)
a surface's depth ``D`` has slopes ``dD/dx = s * n_x / n_z`` and ``dD/dy = -s * n_y / n_z`` in
either view, ``s`` the metres per pixel. The screening term keeps the network's depth at scales above
about ``1 / sqrt(screen)`` pixels; below it the normals decide.

An edge is left out (``w_pq = 0``) where the normals do not describe a continuous surface: a
pixel at a grazing angle (``n_z < min_nz``), or a depth step of the network's own depth that
differs from the normals' by more than ``max_jump`` (an occlusion boundary, e.g. an arm over the
torso or one trouser leg behind the other). Pieces of the mask cut off from the rest by such edges
keep the network's depth offset and take the normals' relief.
"""

from __future__ import annotations

import numpy as np

from dmap.mapping.settings import NormalFusionSettings

__all__ = ["NormalFusionSettings", "fuse_depth_with_normals"]


def _slopes(normals: np.ndarray, mask: np.ndarray, min_nz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-pixel ``dD/dx / s``, ``dD/dy / s`` and whether the pixel gives a slope."""
    nx, ny, nz = (np.asarray(normals[k], np.float64) for k in range(3))
    ok = mask & np.isfinite(nx) & np.isfinite(ny) & np.isfinite(nz) & (nz >= min_nz)
    safe = np.where(ok, nz, 1.0)
    return np.where(ok, nx / safe, 0.0), np.where(ok, -ny / safe, 0.0), ok


def fuse_depth_with_normals(depth: np.ndarray, normals: np.ndarray, mask: np.ndarray, pixel_size: np.ndarray | float,
                            settings: NormalFusionSettings) -> np.ndarray:
    """The depth of one view with the normals' relief (see the module docstring).

    Args:
        depth: ``(H, W)`` the network's garment depth in metres (read inside ``mask``).
        normals: ``(3, H, W)`` camera-frame unit normals of the same view.
        mask: ``(H, W)`` bool garment pixels.
        pixel_size: metres per pixel, a scalar or ``(H, W)`` (a pinhole camera's, at ``depth``).
        settings: the fusion's weights.

    Returns:
        ``(H, W)`` float32 depth: fused inside ``mask``, ``depth`` unchanged outside it.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import spsolve

    d0 = np.asarray(depth, np.float64)
    mask = np.asarray(mask, bool) & np.isfinite(d0)
    out = np.asarray(depth, np.float32).copy()
    n = int(mask.sum())
    if n == 0:
        return out
    s = np.broadcast_to(np.asarray(pixel_size, np.float64), d0.shape)
    gx, gy, ok = _slopes(np.asarray(normals), mask, settings.min_nz)
    index = np.full(d0.shape, -1, np.int64)
    index[mask] = np.arange(n)
    rows, cols, vals, rhs = [], [], [], []
    count = 0  # equations so far
    # the edges: (p, q) with q one pixel right of / below p, both garment pixels giving a slope
    for axis, g in ((1, gx), (0, gy)):
        a = (slice(None), slice(None, -1)) if axis == 1 else (slice(None, -1), slice(None))
        b = (slice(None), slice(1, None)) if axis == 1 else (slice(1, None), slice(None))
        step = 0.5 * (g[a] * s[a] + g[b] * s[b])
        link = ok[a] & ok[b] & (np.abs((d0[b] - d0[a]) - step) <= settings.max_jump)
        p, q, t = index[a][link], index[b][link], step[link]
        e = count + np.arange(len(p))
        rows += [e, e]
        cols += [q, p]
        vals += [np.ones(len(p)), -np.ones(len(p))]
        rhs.append(t)
        count += len(p)
    w = np.sqrt(settings.screen)
    rows.append(count + np.arange(n))
    cols.append(np.arange(n))
    vals.append(np.full(n, w))
    rhs.append(w * d0[mask])
    count += n
    A = coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                   shape=(count, n)).tocsr()
    b = np.concatenate(rhs)
    solution = spsolve((A.T @ A).tocsc(), A.T @ b)
    if not np.isfinite(solution).all():
        return out
    out[mask] = solution.astype(np.float32)
    return out
