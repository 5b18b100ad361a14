"""Losses of the photo network and the decoding of its keypoint heatmaps.

``photo_losses`` takes the network's outputs and a batch of :class:`dmap.photo.data.PhotoDataset`
items and returns one term per head: cross-entropy of the label map, cross-entropy of the category,
``1 - cos`` of the normals on the person's pixels, the heatmap cross-entropy (a spatial softmax per
keypoint against a normalised Gaussian at the true position, for the keypoints inside the image)
and a binary cross-entropy of the in-image logits.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F


@dataclass
class LossWeights:
    """Weights of the terms (the total is their weighted sum).

    Attributes:
        labels: label-map cross-entropy.
        category: category cross-entropy.
        normals: ``1 - cos`` on the person.
        heatmaps: keypoint heatmap cross-entropy.
        in_image: keypoint in-image binary cross-entropy.
        heatmap_sigma: std of the target Gaussians, in heatmap pixels (stride 2).
    """

    labels: float = 1.0
    category: float = 0.5
    normals: float = 1.0
    heatmaps: float = 0.5
    in_image: float = 0.2
    heatmap_sigma: float = 1.5


def heatmap_scale(image_size: int, heatmap_size: int) -> float:
    """Image pixels per heatmap pixel."""
    return image_size / heatmap_size


def to_heatmap_coords(xy: torch.Tensor, scale: float) -> torch.Tensor:
    """dmap's image coordinates (pixel ``j`` spans ``[j, j + 1)``, ``docs/conventions.md``) -> heatmap
    cell indices (cell ``k`` has its centre at index ``k``)."""
    return xy / scale - 0.5


def gaussian_targets(keypoints: torch.Tensor, size: tuple[int, int], scale: float, sigma: float) -> torch.Tensor:
    """``(B, J, h, w)`` normalised Gaussians at ``keypoints`` ``(B, J, 3)`` (image pixels)."""
    h, w = size
    xy = to_heatmap_coords(keypoints[..., :2], scale)
    ys = torch.arange(h, dtype=xy.dtype, device=xy.device)
    xs = torch.arange(w, dtype=xy.dtype, device=xy.device)
    gx = torch.exp(-0.5 * ((xs[None, None] - xy[..., 0:1]) / sigma) ** 2)
    gy = torch.exp(-0.5 * ((ys[None, None] - xy[..., 1:2]) / sigma) ** 2)
    g = gy[..., :, None] * gx[..., None, :]
    return g / g.sum(dim=(-2, -1), keepdim=True).clamp_min(1e-12)


def photo_losses(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
                 weights: LossWeights) -> dict[str, torch.Tensor]:
    """The loss terms and their weighted ``total`` (scalars)."""
    labels = batch["labels"]
    terms: dict[str, torch.Tensor] = {}
    terms["labels"] = F.cross_entropy(out["labels"], labels)
    terms["category"] = F.cross_entropy(out["category"], batch["category"])
    person = (labels > 0).float()
    pred_n = F.normalize(out["normals"], dim=1, eps=1e-6)
    cos = (pred_n * batch["normals"]).sum(dim=1)
    terms["normals"] = ((1.0 - cos) * person).sum() / person.sum().clamp_min(1.0)
    kp = batch["keypoints"]
    inside = kp[..., 2] > 0
    hm = out["heatmaps"]
    B, J, h, w = hm.shape
    target = gaussian_targets(kp, (h, w), heatmap_scale(labels.shape[-1], w), weights.heatmap_sigma)
    logp = F.log_softmax(hm.reshape(B, J, h * w), dim=-1)
    ce = -(target.reshape(B, J, h * w) * logp).sum(dim=-1)
    terms["heatmaps"] = (ce * inside).sum() / inside.sum().clamp_min(1)
    terms["in_image"] = F.binary_cross_entropy_with_logits(out["in_image"], inside.float())
    total = sum(getattr(weights, k) * v for k, v in terms.items())
    terms["total"] = total
    return terms


def decode_heatmaps(heatmaps: torch.Tensor, image_size: tuple[int, int], window: int = 2) -> torch.Tensor:
    """Keypoints from heatmap logits: the argmax refined by a parabola through the log-probabilities
    of its neighbours (exact for a Gaussian peak), per axis.

    Args:
        heatmaps: ``(B, J, h, w)`` logits.
        image_size: ``(H, W)`` of the network's input.
        window: half size of the window around the argmax whose probability mass is the confidence.

    Returns:
        ``(B, J, 3)``: column, row (dmap's pixel coordinates of the input, ``docs/conventions.md``) and the peak's probability mass
        within the window (in [0, 1]).
    """
    B, J, h, w = heatmaps.shape
    logp = F.log_softmax(heatmaps.reshape(B, J, h * w).float(), dim=-1).reshape(B, J, h, w)
    p = logp.exp()
    idx = p.reshape(B, J, -1).argmax(dim=-1)
    cy, cx = idx // w, idx % w

    def offset(center: torch.Tensor, size: int, pick) -> torch.Tensor:
        lo, hi = (center - 1).clamp(0, size - 1), (center + 1).clamp(0, size - 1)
        l0, lm, lp = pick(center), pick(lo), pick(hi)
        curv = lm + lp - 2 * l0
        step = torch.where(curv < -1e-6, 0.5 * (lm - lp) / curv.clamp(max=-1e-6), torch.zeros_like(l0))
        inner = (center > 0) & (center < size - 1)
        return torch.where(inner, step.clamp(-1, 1), torch.zeros_like(step))

    flat = logp.reshape(B, J, -1)
    at = lambda y, x: flat.gather(-1, (y * w + x)[..., None])[..., 0]  # noqa: E731
    x = cx.float() + offset(cx, w, lambda c: at(cy, c))
    y = cy.float() + offset(cy, h, lambda c: at(c, cx))
    ys = torch.arange(h, device=p.device)
    xs = torch.arange(w, device=p.device)
    wy = ((ys[None, None] - cy[..., None]).abs() <= window).to(p.dtype)
    wx = ((xs[None, None] - cx[..., None]).abs() <= window).to(p.dtype)
    mass = (p * wy[..., :, None] * wx[..., None, :]).sum(dim=(-2, -1))
    sy, sx = image_size[0] / h, image_size[1] / w
    return torch.stack([(x + 0.5) * sx, (y + 0.5) * sy, mass.clamp(0, 1)], dim=-1)
