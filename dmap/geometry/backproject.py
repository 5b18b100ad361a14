"""Back-projection of the mapping outputs into the partial UV map (paper Sec. 4.2).

Every foreground pixel ``(x, y)`` of a view goes to 3D with its depth, ``(X, Y, Z) = P^{-1}(x, y, d)``
(Eq. bproj), and to UV space with its predicted coordinates ``C[x, y] = (u, v, sigma)`` (Eq. uv);
the 3D point is written to the cell of ``(u, v)`` on the panel given by the sign of ``sigma``,
giving the partial UV map ``U~`` and mask ``M~``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmap.geometry.uvmap import SENTINEL


def _is_torch(a: Any) -> bool:
    return type(a).__module__.startswith("torch")


def _to_numpy(a: Any) -> np.ndarray:
    return a.detach().cpu().numpy() if _is_torch(a) else np.asarray(a)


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
):
    """Assemble the partial UV map ``U~`` and mask ``M~`` from front and back observations.

    For every pixel in a view's mask with a non-zero side, the pixel centre ``(j + 0.5, i + 0.5)``
    is back-projected with its depth through ``camera.unproject`` and written to the UV cell that
    contains its ``(u, v)`` (cell ``(i, j)`` = ``floor((1 - v) R / 2)``, ``floor((u + 1) R / 2)``,
    clamped to the grid) on panel 0 if the side is ``> 0`` and panel 1 if ``< 0``; pixels with side
    exactly 0 are ignored. **Several pixels in one cell (from either view) are averaged**
    (scatter-mean of their 3D points). Cells without pixels hold the sentinel ``(-1, -1, -1)`` and
    0 in the mask.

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
    views = [("front", coords_front, depth_front, mask_front)]
    back = (coords_back, depth_back, mask_back)
    if any(a is not None for a in back):
        if any(a is None for a in back):
            raise ValueError("give all of coords_back, depth_back and mask_back, or none of them")
        views.append(("back", coords_back, depth_back, mask_back))

    use_torch = any(_is_torch(v[2]) for v in views)
    points, cells = [], []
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
    if use_torch:
        import torch

        pts = torch.cat(points)
        idx = torch.as_tensor(cell)
        sums = torch.zeros(n_cells, 3, dtype=pts.dtype).index_add(0, idx, pts)
        cnt = torch.as_tensor(np.maximum(count, 1), dtype=pts.dtype)[:, None]
        mean = sums / cnt
        out = torch.where(torch.as_tensor(filled)[:, None], mean, torch.full_like(mean, SENTINEL))
        uv = out.reshape(2, R, R, 3).permute(0, 3, 1, 2).to(torch.float32)
        return uv, torch.as_tensor(partial_mask)
    pts = np.concatenate(points)
    sums = np.stack([np.bincount(cell, weights=pts[:, k], minlength=n_cells) for k in range(3)], -1)
    mean = np.where(filled[:, None], sums / np.maximum(count, 1)[:, None], SENTINEL)
    uv = mean.reshape(2, R, R, 3).transpose(0, 3, 1, 2).astype(np.float32)
    return uv, partial_mask


__all__ = ["assemble_partial_uv_map"]
