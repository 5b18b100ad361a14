"""Classical segmentation: OpenCV's GrabCut from a box or from a rough mask.

GrabCut (Rother et al. 2004, ``cv2.grabCut``) models the colours of the foreground and the
background with two Gaussian mixtures and cuts the image between them with a graph cut. It needs
a start: a **box** (everything outside is background, inside is probably foreground) or a **mask**
(its pixels are probably foreground, a band around it probably background, the rest background;
pixels deep inside it, an erosion by ``sure_fraction`` of its size, are taken as foreground for
certain). With both, the mask is also cut to the box. It knows nothing of garments: the box or the
mask says what to cut out (the garment, or the whole person for the body fit).

The cut runs on a reduction of the photo (longer side ``work_side`` pixels; a few tenths of a
second at 512) and the mask is scaled back. Of the pieces it finds, those smaller than
``min_piece`` of the largest are dropped (specks of the background with the garment's colour).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dmap.errors import InputError

__all__ = ["grabcut", "box_of_mask"]


def _box(box: Sequence[float], size: tuple[int, int], what: str) -> tuple[int, int, int, int]:
    """A box ``(x0, y0, x1, y1)`` clipped to the image, in whole pixels (one-line error when empty)."""
    if len(box) != 4:
        raise InputError(f"{what} must be [x0, y0, x1, y1] (photo pixels), got {list(box)}")
    h, w = size
    x0, y0, x1, y1 = (float(v) for v in box)
    c0, r0 = max(0, int(np.floor(min(x0, x1)))), max(0, int(np.floor(min(y0, y1))))
    c1, r1 = min(w, int(np.ceil(max(x0, x1)))), min(h, int(np.ceil(max(y0, y1))))
    if c1 - c0 < 4 or r1 - r0 < 4:
        raise InputError(f"{what} {list(box)} covers less than 4 x 4 pixels of the {w} x {h} photo; give "
                         "[x0, y0, x1, y1] in its pixels (column, row of the corners)")
    return c0, r0, c1, r1


def grabcut(image: np.ndarray, box: Sequence[float] | None = None, mask: np.ndarray | None = None,
            iterations: int = 5, work_side: int = 512, sure_fraction: float = 0.15,
            min_piece: float = 0.1, what: str = "box") -> np.ndarray:
    """Cut the foreground out of an image with GrabCut.

    Args:
        image: ``(3, H, W)`` float RGB in [0, 1].
        box: ``(x0, y0, x1, y1)`` in pixels (continuous: column, row of the corners), or ``None``.
        mask: ``(H, W)`` bool rough foreground, or ``None``. At least one of ``box`` and ``mask``.
        iterations: GrabCut iterations.
        work_side: longer side of the reduction the cut runs on.
        sure_fraction: with a mask, pixels farther inside it than this fraction of its box's
            smaller side are certain foreground.
        min_piece: pieces smaller than this fraction of the largest are dropped.
        what: the name of the box in messages (a config key).

    Returns:
        ``(H, W)`` bool foreground.

    Raises:
        InputError: neither box nor mask, a box outside the image, a mask of the wrong size, or an
            empty result.
    """
    import cv2

    h, w = image.shape[1:]
    if box is None and mask is None:
        raise InputError(f"GrabCut needs a {what} or a mask to start from")
    scale = min(1.0, work_side / max(h, w))
    sh, sw = max(1, round(h * scale)), max(1, round(w * scale))
    rgb = (np.clip(np.moveaxis(np.asarray(image), 0, -1), 0, 1) * 255).astype(np.uint8)
    bgr = np.ascontiguousarray(cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_AREA)[..., ::-1])
    labels = np.full((sh, sw), cv2.GC_BGD, np.uint8)
    rect = None
    if mask is not None:
        m = np.asarray(mask, bool)
        if m.shape != (h, w):
            raise InputError(f"the GrabCut start mask is {m.shape[1]} x {m.shape[0]} but the photo is {w} x {h}")
        if not m.any():
            raise InputError("the GrabCut start mask is empty")
        small = cv2.resize(m.astype(np.uint8), (sw, sh), interpolation=cv2.INTER_NEAREST).astype(bool)
        rows, cols = np.nonzero(small)
        extent = max(1, min(np.ptp(rows) + 1, np.ptp(cols) + 1))
        band = max(2, int(round(0.1 * extent)))
        grown = cv2.dilate(small.astype(np.uint8), np.ones((2 * band + 1,) * 2, np.uint8)).astype(bool)
        deep = max(1, int(round(sure_fraction * extent)))
        core = cv2.erode(small.astype(np.uint8), np.ones((2 * deep + 1,) * 2, np.uint8)).astype(bool)
        labels[grown] = cv2.GC_PR_BGD
        labels[small] = cv2.GC_PR_FGD
        labels[core] = cv2.GC_FGD
    if box is not None:
        c0, r0, c1, r1 = _box(box, (h, w), what)
        c0, r0 = int(np.floor(c0 * scale)), int(np.floor(r0 * scale))
        c1, r1 = max(c0 + 1, int(np.ceil(c1 * scale))), max(r0 + 1, int(np.ceil(r1 * scale)))
        if mask is not None:
            inside = np.zeros((sh, sw), bool)
            inside[r0:r1, c0:c1] = True
            labels[~inside] = cv2.GC_BGD
        rect = (c0, r0, c1 - c0, r1 - r0)
        if (c1 - c0) * (r1 - r0) >= 0.98 * sh * sw and mask is None:
            raise InputError(f"the {what} covers the whole photo, so GrabCut has no background to learn from; "
                             "draw it around the person or garment")
    if mask is not None and not np.isin(labels, (cv2.GC_BGD, cv2.GC_PR_BGD)).any():
        raise InputError("GrabCut has no background to learn from; give a mask smaller than the photo")
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    mode = cv2.GC_INIT_WITH_MASK if mask is not None else cv2.GC_INIT_WITH_RECT
    cv2.grabCut(bgr, labels, rect, bgd, fgd, int(iterations), mode)
    fg = (labels == cv2.GC_FGD) | (labels == cv2.GC_PR_FGD)
    fg = _keep_large_pieces(fg, min_piece)
    if not fg.any():
        raise InputError(f"GrabCut found nothing in the {what}; draw it tighter around the garment or give a mask")
    full = cv2.resize(fg.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR) >= 0.5
    return full


def _keep_large_pieces(mask: np.ndarray, min_piece: float) -> np.ndarray:
    """The mask without connected pieces smaller than ``min_piece`` of its largest one."""
    import cv2

    count, label_image, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if count <= 2:
        return mask
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = np.flatnonzero(areas >= min_piece * areas.max()) + 1
    return np.isin(label_image, keep)


def box_of_mask(mask: np.ndarray, pad: float = 0.05) -> tuple[float, float, float, float]:
    """The box ``(x0, y0, x1, y1)`` of a mask's pixels grown by ``pad`` of its size on each side
    (what a user would draw around it), clipped to the image."""
    rows, cols = np.nonzero(np.asarray(mask, bool))
    if len(rows) == 0:
        raise InputError("box_of_mask: the mask is empty")
    h, w = np.asarray(mask).shape
    x0, x1, y0, y1 = cols.min(), cols.max() + 1.0, rows.min(), rows.max() + 1.0
    dx, dy = pad * (x1 - x0), pad * (y1 - y0)
    return max(0.0, x0 - dx), max(0.0, y0 - dy), min(float(w), x1 + dx), min(float(h), y1 + dy)

