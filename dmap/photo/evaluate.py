"""Metrics of the photo estimators on held-out synthetic renders, per category.

``evaluate`` runs a predictor over the views of a photo view cache (by default each drape's own
view of the chosen split: the shaded render the pipeline is given) and reports, per category and
over all of them:

* ``garment_iou``: IoU of the predicted and the true garment mask;
* ``category_acc``: accuracy of the image-level category;
* ``normal_mean_deg``, ``normal_median_deg``: angle between predicted and true N_F over the pixels of
  the *true* garment mask (pooled over the images);
* ``kp_error_px``: mean distance of the keypoints that lie in the image (pixels of the input);
* ``pck``: fraction of those within ``pck_fraction`` (0.05) of the image size (6.4 px at 128).

The numbers are computed from :class:`~dmap.photo.predict.PhotoOutputs`, so any predictor with a
``predict_batch(images) -> PhotoOutputs`` is measured the same way (the torch network, an ONNX
export of it). ``format_table`` prints the Markdown table of ``docs/photo_models.md``.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from dmap.types import CATEGORIES

METRICS = ("garment_iou", "category_acc", "normal_mean_deg", "normal_median_deg", "kp_error_px", "pck")


class _Accumulator:
    def __init__(self) -> None:
        self.iou: list[float] = []
        self.correct: list[float] = []
        self.angles: list[np.ndarray] = []
        self.kp_err: list[np.ndarray] = []
        self.n = 0

    def result(self, pck_px: float) -> dict[str, float]:
        ang = np.concatenate(self.angles) if self.angles else np.zeros(0)
        err = np.concatenate(self.kp_err) if self.kp_err else np.zeros(0)
        r = lambda v: round(float(v), 4)  # noqa: E731
        return {"images": self.n, "garment_iou": r(np.mean(self.iou)) if self.iou else float("nan"),
                "category_acc": r(np.mean(self.correct)) if self.correct else float("nan"),
                "normal_mean_deg": r(ang.mean()) if len(ang) else float("nan"),
                "normal_median_deg": r(np.median(ang)) if len(ang) else float("nan"),
                "kp_error_px": r(err.mean()) if len(err) else float("nan"),
                "pck": r((err <= pck_px).mean()) if len(err) else float("nan")}


def score(metrics: dict[str, float]) -> float:
    """One number to pick the best checkpoint by (higher is better): the mean of garment IoU,
    category accuracy, PCK and ``1 - median normal error / 90 deg``."""
    return float(np.mean([metrics["garment_iou"], metrics["category_acc"], metrics["pck"],
                          1.0 - metrics["normal_median_deg"] / 90.0]))


def evaluate(predictor: Any, dataset: Any, batch_size: int = 16, pck_fraction: float = 0.05,
             limit: int | None = None, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Measure ``predictor`` on the items of ``dataset``.

    Args:
        predictor: has ``predict_batch((B, 3, H, W) float32) -> PhotoOutputs``
            (:class:`~dmap.photo.predict.PhotoPredictor`).
        dataset: a :class:`~dmap.photo.data.PhotoDataset` (usually ``augmentation=None``,
            ``first_view_only=True``, one split).
        batch_size: images per forward pass.
        pck_fraction: PCK threshold as a fraction of the larger image side.
        limit: measure only this many items, evenly spread over the dataset.
        progress: called with ``(done, total)`` after each batch.

    Returns:
        ``{"all": metrics, "per_category": {category: metrics}, "pck_px": threshold}``.
    """
    idx = np.arange(len(dataset))
    if limit is not None and limit < len(idx):
        idx = np.unique(np.linspace(0, len(idx) - 1, limit).round().astype(int))
    acc = {c: _Accumulator() for c in CATEGORIES}
    pck_px = None
    for start in range(0, len(idx), batch_size):
        items = [dataset[int(i)] for i in idx[start:start + batch_size]]
        images = np.stack([it["image"] for it in items])
        out = predictor.predict_batch(images)
        H, W = images.shape[-2:]
        pck_px = pck_fraction * max(H, W)
        pred_mask = out.garment_mask
        pred_cat = out.category_probs.argmax(axis=1)
        for b, it in enumerate(items):
            a = acc[CATEGORIES[it["category"]]]
            a.n += 1
            true = it["labels"] == 2
            union = np.logical_or(true, pred_mask[b]).sum()
            a.iou.append(float(np.logical_and(true, pred_mask[b]).sum() / union) if union else 1.0)
            a.correct.append(float(pred_cat[b] == it["category"]))
            if true.any():
                cos = np.clip((out.normals[b][:, true] * it["normals"][:, true]).sum(axis=0), -1, 1)
                a.angles.append(np.degrees(np.arccos(cos)).astype(np.float32))
            kp = it["keypoints"]
            inside = kp[:, 2] > 0
            if inside.any():
                a.kp_err.append(np.linalg.norm(out.keypoints[b, inside, :2] - kp[inside, :2], axis=1))
        if progress:
            progress(min(start + batch_size, len(idx)), len(idx))
    total = _Accumulator()
    for a in acc.values():
        total.iou += a.iou
        total.correct += a.correct
        total.angles += a.angles
        total.kp_err += a.kp_err
        total.n += a.n
    pck_px = pck_px or pck_fraction * 128
    return {"all": total.result(pck_px),
            "per_category": {c: a.result(pck_px) for c, a in acc.items() if a.n},
            "pck_px": pck_px}


def format_table(results: dict[str, Any], title: str = "") -> str:
    """A Markdown table of :func:`evaluate`'s results (one row per category, then all)."""
    head = ("| category | images | garment IoU | category acc. | N_F mean (deg) | N_F median (deg) | "
            f"keypoint error (px) | PCK@{results.get('pck_px', 6.4):.1f}px |")
    lines = ([f"{title}", ""] if title else []) + [head, "|" + " --- |" * 8]
    rows = list(results["per_category"].items()) + [("all", results["all"])]
    for name, m in rows:
        lines.append(f"| {name} | {m['images']} | {m['garment_iou']:.3f} | {m['category_acc']:.3f} | "
                     f"{m['normal_mean_deg']:.1f} | {m['normal_median_deg']:.1f} | {m['kp_error_px']:.2f} | "
                     f"{m['pck']:.3f} |")
    return "\n".join(lines)
