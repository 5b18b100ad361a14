"""Back-projection of the mapping outputs into the partial UV map (paper Sec. 4.2).

Every foreground pixel ``(x, y)`` of a view goes to 3D with its depth, ``(X, Y, Z) = P^{-1}(x, y, d)``
(Eq. bproj), and to UV space with its predicted coordinates ``C[x, y] = (u, v, sigma)`` (Eq. uv);
the 3D point is written to the cell of ``(u, v)`` on the panel given by the sign of ``sigma``,
giving the partial UV map ``U~`` and mask ``M~``.

Which value a cell gets from its pixels (``rule``, :data:`CELL_RULES`):

* ``"mean"`` (default): the mean of the 3D points of the cell's own pixels (the plain reading of
  the paper).
* ``"linear"``: the surface point at the **cell centre**, from a weighted least-squares plane
  ``X(u, v) = a + B (u - u_c, v - v_c)`` through the pixels of the cell and of its 8 neighbours on
  the same panel (Gaussian weights of the UV distance to the centre, ``sigma_cells``; a tiny ridge
  on ``B`` turns a lone pixel into its own value and a row of pixels into a line). ``a`` is the
  value. This is what a cell of a rasterised UV map means (``rasterize_uv_map`` and the prior's
  training maps hold the surface at cell centres): a cell that the garment only partly covers, at
  the panel boundary, is extrapolated to its centre instead of taking the mean of pixels that all
  lie on one side of it. With ground-truth mapping (12 validation garments, both views,
  ``sigma_cells`` 0.35) the error of U~ against the true map drops from a median of 0.21-0.23 cm
  per category to 0.03-0.07 cm (95th percentile 0.8-1.0 -> 0.2-0.4 cm), and the garment read from
  U~ on the true pattern gains 0.5-2.2% silhouette IoU (``examples/uv_cell_rule.py``). It is not
  the default because the ISP-fitted patterns are too large at observed boundaries, which the
  inward bias of the mean happens to offset: with them the end result loses 0.1-0.9% IoU
  (``docs/results.md``, ``docs/conventions.md``).

Only observed cells get a value: the rule never adds a cell to ``M~``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmap._checks import is_torch
from dmap.geometry.uvmap import SENTINEL

CELL_RULES = ("mean", "linear")
_SLOPE_RIDGE = 1e-6  # guards rank-deficient cells (one pixel, one row); small enough not to bias the centre


def _to_numpy(a: Any) -> np.ndarray:
    return a.detach().cpu().numpy() if is_torch(a) else np.asarray(a)


def _check_view_inputs(name: str, coords: Any, depth: Any, mask: Any) -> tuple[int, int]:
    c, d, m = _to_numpy(coords), _to_numpy(depth), _to_numpy(mask)
    if c.ndim != 3 or c.shape[0] != 3:
        raise ValueError(f"coords_{name} must have shape (3, H, W), got {c.shape}")
    H, W = c.shape[1:]
    if d.shape != (H, W):
        raise ValueError(f"depth_{name} must have shape {(H, W)}, got {d.shape}")
    if m.shape != (H, W):
        raise ValueError(f"mask_{name} must have shape {(H, W)}, got {m.shape}")
    if not np.isfinite(c).all():
        raise ValueError(f"coords_{name} contains NaN or inf; clean the mapping output first")
    if not np.isfinite(d).all():
        raise ValueError(f"depth_{name} contains NaN or inf; clean the mapping output first")
    return H, W


def assemble_partial_uv_map(
    camera,
    coords_front: Any,
    depth_front: Any,
    mask_front: Any,
    coords_back: Any = None,
    depth_back: Any = None,
    mask_back: Any = None,
    resolution: int = 64,
    rule: str = "mean",
    sigma_cells: float = 0.35,
):
    """Assemble the partial UV map ``U~`` and mask ``M~`` from front and back observations.

    For every pixel in a view's mask with a non-zero side, the pixel centre ``(j + 0.5, i + 0.5)``
    is back-projected with its depth through ``camera.unproject`` and written to the UV cell that
    contains its ``(u, v)`` (cell ``(i, j)`` = ``floor((1 - v) R / 2)``, ``floor((u + 1) R / 2)``,
    clamped to the grid) on panel 0 if the side is ``> 0`` and panel 1 if ``< 0``; pixels with side
    exactly 0 are ignored. A cell with at least one pixel (from either view) is observed; its value
    is given by ``rule`` (module docstring): by default the scatter-mean of its own pixels' 3D
    points, with ``rule="linear"`` the local plane through the pixels of the cell and its
    neighbours evaluated at the cell centre. Cells without pixels hold the sentinel ``(-1, -1, -1)`` and 0 in the
    mask.

    Inputs may be numpy arrays or torch tensors. With torch ``depth_*``, the result is a torch
    tensor differentiable with respect to depth (the cell assignment from ``coords`` is discrete).

    Args:
        camera: an ``OrthographicCamera`` or ``PerspectiveCamera`` whose image is ``(H, W)``.
        coords_front: ``(3, H, W)`` UV-coordinate image ``C_F`` = (u, v, side).
        depth_front: ``(H, W)`` garment depth ``D_F^g`` (metres, ``z_front - Z``).
        mask_front: ``(H, W)`` bool foreground.
        coords_back: ``(3, H, W)`` ``C_B`` of the (mirrored) back view, or None to use the front only.
        depth_back: ``(H, W)`` ``D_B^g`` (``Z - z_back``), or None.
        mask_back: ``(H, W)`` bool, or None.
        resolution: ``R`` of the UV map.
        rule: ``"mean"`` or ``"linear"`` (:data:`CELL_RULES`).
        sigma_cells: width (standard deviation, in cells) of the ``"linear"`` rule's weights.

    Returns:
        ``partial_uv (2, 3, R, R) float32`` and ``partial_mask (2, R, R) bool`` (torch tensors
        when any depth is a tensor, numpy arrays otherwise).

    Raises:
        ValueError: shapes disagree, NaN/inf in an input (the array is named), or no foreground pixel
            reaches the UV map (empty masks or all sides 0).
    """
    R = int(resolution)
    if R <= 0:
        raise ValueError(f"resolution must be positive, got {R}")
    if rule not in CELL_RULES:
        raise ValueError(f"rule={rule!r} is not one of {', '.join(CELL_RULES)}")
    if not sigma_cells > 0:
        raise ValueError(f"sigma_cells must be positive, got {sigma_cells}")
    views = [("front", coords_front, depth_front, mask_front)]
    back = (coords_back, depth_back, mask_back)
    if any(a is not None for a in back):
        if any(a is None for a in back):
            raise ValueError("give all of coords_back, depth_back and mask_back, or none of them")
        views.append(("back", coords_back, depth_back, mask_back))

    use_torch = any(is_torch(v[2]) for v in views)
    points, cells, uvs = [], [], []
    for name, coords, depth, mask in views:
        H, W = _check_view_inputs(name, coords, depth, mask)
        if (H, W) != (camera.height, camera.width):
            raise ValueError(f"{name} images are {H}x{W} but the camera renders "
                             f"{camera.height}x{camera.width}")
        c = _to_numpy(coords).astype(np.float64)
        m = _to_numpy(mask).astype(bool) & (c[2] != 0)
        ii, jj = np.nonzero(m)
        if len(ii) == 0:
            continue
        u, v, s = c[0, ii, jj], c[1, ii, jj], c[2, ii, jj]
        ci = np.clip(np.floor((1.0 - v) * R / 2.0), 0, R - 1).astype(np.int64)
        cj = np.clip(np.floor((u + 1.0) * R / 2.0), 0, R - 1).astype(np.int64)
        panel = np.where(s > 0, 0, 1)
        cells.append(panel * R * R + ci * R + cj)
        uvs.append(np.stack([u, v], -1))
        pix = np.stack([jj + 0.5, ii + 0.5], -1)
        if use_torch:
            import torch

            dt = torch.as_tensor(depth)
            d = dt[torch.as_tensor(ii), torch.as_tensor(jj)].to(torch.float64)
            points.append(camera.unproject(torch.as_tensor(pix, dtype=torch.float64), d, name))
        else:
            d = _to_numpy(depth).astype(np.float64)[ii, jj]
            points.append(camera.unproject(pix, d, name))
    if not cells:
        raise ValueError(
            "partial UV map is empty: no foreground pixel with a non-zero side in mask_front/"
            "mask_back; check the segmentation mask and the side channel of the UV-coordinate "
            "images (it must be > 0 for the front panel, < 0 for the back panel)")
    cell = np.concatenate(cells)
    n_cells = 2 * R * R
    count = np.bincount(cell, minlength=n_cells)
    filled = count > 0
    partial_mask = filled.reshape(2, R, R)
    # Either rule makes each cell a fixed weighted sum of pixel points, the weights depending on the
    # pixels' (u, v) only: one scatter for numpy and torch (differentiable in the points).
    pair_cell, pair_pixel, weight = _cell_weights(rule, np.concatenate(uvs), cell, count, filled, R, sigma_cells)
    if use_torch:
        import torch

        pts = torch.cat(points)
        w = torch.as_tensor(weight, dtype=pts.dtype)[:, None]
        value = torch.zeros(n_cells, 3, dtype=pts.dtype).index_add(
            0, torch.as_tensor(pair_cell), w * pts[torch.as_tensor(pair_pixel)])
        out = torch.where(torch.as_tensor(filled)[:, None], value, torch.full_like(value, SENTINEL))
        uv = out.reshape(2, R, R, 3).permute(0, 3, 1, 2).to(torch.float32)
        return uv, torch.as_tensor(partial_mask)
    pts = np.concatenate(points)[pair_pixel]
    value = np.stack([np.bincount(pair_cell, weights=weight * pts[:, k], minlength=n_cells) for k in range(3)], -1)
    value = np.where(filled[:, None], value, SENTINEL)
    uv = value.reshape(2, R, R, 3).transpose(0, 3, 1, 2).astype(np.float32)
    return uv, partial_mask


def _cell_weights(rule: str, uv: np.ndarray, cell: np.ndarray, count: np.ndarray, filled: np.ndarray,
                  R: int, sigma: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel-cell pairs and the weight of each pixel's point in its cell's value.

    ``"mean"``: each pixel in its own cell with weight ``1 / count``. ``"linear"``: each pixel with
    its own cell and the observed cells among its 8 neighbours (same panel); the weights are the
    row of the weighted least-squares solve that gives the plane's value at the cell centre
    (offsets in cells), so they sum to one per cell.

    Args:
        rule: :data:`CELL_RULES`; uv: ``(N, 2)`` pixel pattern coordinates; cell: ``(N,)`` flat
            cell index of each pixel; count: ``(2 R^2,)`` pixels per cell; filled: ``count > 0``;
            R: resolution; sigma: weight width (cells).

    Returns:
        ``pair_cell (K,)``, ``pair_pixel (K,)``, ``weight (K,) float64``.
    """
    if rule == "mean":
        return cell, np.arange(len(cell)), 1.0 / count[cell]
    panel, rem = np.divmod(cell, R * R)
    ci, cj = np.divmod(rem, R)
    d = np.arange(-1, 2)
    ni, nj = ci[:, None] + np.repeat(d, 3)[None], cj[:, None] + np.tile(d, 3)[None]   # (N, 9)
    inside = (ni >= 0) & (ni < R) & (nj >= 0) & (nj < R)
    flat = panel[:, None] * R * R + np.clip(ni, 0, R - 1) * R + np.clip(nj, 0, R - 1)
    ok = inside & filled[flat]
    pixel = np.broadcast_to(np.arange(len(cell))[:, None], ok.shape)[ok]
    pair_cell = flat[ok]
    # offsets from the centre (u_c, v_c) of row i, column j: u = -1 + (j + 0.5) 2 / R, v = 1 - (i + 0.5) 2 / R
    du = (uv[pixel, 0] + 1.0) * R / 2.0 - (nj[ok] + 0.5)
    dv = (uv[pixel, 1] - 1.0) * R / 2.0 + (ni[ok] + 0.5)
    w = np.exp(-(du ** 2 + dv ** 2) / (2.0 * sigma ** 2))
    a = np.stack([np.ones_like(du), du, dv], -1)                                     # (K, 3)
    outer = w[:, None, None] * a[:, :, None] * a[:, None, :]
    normal = np.stack([np.bincount(pair_cell, weights=outer[:, i, j], minlength=len(filled))
                       for i in range(3) for j in range(3)], -1).reshape(-1, 3, 3)
    total = normal[:, 0, 0].copy()
    normal += _SLOPE_RIDGE * total[:, None, None] * np.diag([0.0, 1.0, 1.0])
    normal[total == 0] = np.eye(3)                                                   # cells without pixels
    e0 = np.broadcast_to(np.eye(3)[:, :1], (len(normal), 3, 1))
    first_row = np.linalg.solve(normal, e0)[..., 0]                                  # N^-1 e_0 (N symmetric)
    return pair_cell, pixel, w * np.einsum("ki,ki->k", a, first_row[pair_cell])


__all__ = ["CELL_RULES", "assemble_partial_uv_map"]
