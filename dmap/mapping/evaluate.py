"""Accuracy of the image models on held-out views (``docs/results.md``, image models).

Each held-out drape is seen at its own view (the one the reconstruction sees), with exact
observations (ground-truth N_F and body, the paper's synthetic protocol). The back-normal model runs
first; the mapping model then sees its N_B and back mask, as in the pipeline.

Metrics per view, then per category (mean over views):

* ``back_normal_mean_deg`` / ``back_normal_median_deg``: angle between predicted and true N_B on
  pixels inside both back masks;
* ``back_mask_iou``: IoU of the predicted back garment mask (the mapping's back pixels);
* ``uv_error``: ``|(u, v) - (u, v)_true|`` in pattern units on true garment pixels (front and back);
* ``side_accuracy``: fraction of those pixels assigned to the right panel;
* ``depth_error_cm``: ``|D^g - D^g_true|`` in cm on the same pixels;
* ``depth_offset_cm``: the part of it that is one offset per view: ``|mean(D^g - D^g_true)|`` of
  each view (front, back), averaged over the two, in cm;
* ``depth_shape_error_cm``: what is left, ``|D^g - D^g_true|`` after each view's mean offset is
  taken away, in cm (the error of the garment's relief, not of where it sits along the view axis).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from dmap.diffusion.denoiser import Denoiser
from dmap.mapping import conditions as C
from dmap.mapping.predict import body_order_projection, run_mirror_averaged
from dmap.mapping.settings import MappingSettings, SamplingSettings
from dmap.types import CATEGORIES

METRICS = ("back_normal_mean_deg", "back_normal_median_deg", "back_mask_iou", "uv_error", "side_accuracy",
           "depth_error_cm", "depth_offset_cm", "depth_shape_error_cm")


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 1.0


def evaluate_view(view: dict[str, np.ndarray], category: str, back_net: Denoiser | None,
                  mapping_net: Denoiser | None, mapping: MappingSettings | None = None,
                  sampling: SamplingSettings | None = None, mirror_average: bool = True) -> dict[str, float]:
    """Metrics of one stored view (``ViewDataset.raw``); ``None`` networks use the truth for that stage.

    ``mirror_average`` is the back-normal model's (``dmap.mapping.predict``); the mapping model's is
    ``mapping.mirror_average``. The garment depths are the network's (no fusion with the normals)."""
    mapping = mapping or MappingSettings()
    m_f, m_b = view["mask"]
    n_f, n_b = view["normals"]
    parts, bd = view["parts"], view["body_depth"] * np.float32(C.DEPTH_SCALE)
    ref = C.DepthReference(0.0, 0.0)
    out: dict[str, float] = {}
    if back_net is not None:
        cond, _ = C.back_normal_conditions(n_f, m_f, parts[0], bd[0], parts[1], bd[1], ref)
        nb_pred, mb_pred = C.decode_back_normals(run_mirror_averaged(
            back_net, cond, category, *C.LAYOUTS["back_normals"], sampling,
            mirror_average=mirror_average))
        both = mb_pred & m_b
        if both.any():
            cos = np.clip((nb_pred * n_b).sum(0)[both], -1.0, 1.0)
            ang = np.degrees(np.arccos(cos))
            out["back_normal_mean_deg"] = float(ang.mean())
            out["back_normal_median_deg"] = float(np.median(ang))
        out["back_mask_iou"] = _iou(mb_pred, m_b)
    else:
        nb_pred, mb_pred = n_b, m_b
    if mapping_net is not None:
        cond, _ = C.mapping_conditions(n_f, m_f, nb_pred, mb_pred, parts[0], bd[0], parts[1], bd[1], ref)
        project_for = (lambda c: body_order_projection(c, mapping.body_gap)) if mapping.body_order else None
        raw = run_mirror_averaged(mapping_net, cond, category, *C.LAYOUTS["mapping"], mapping.sampling, project_for,
                                  mapping.mirror_average)
        pred = C.decode_mapping(raw, m_f, mb_pred, ref)
        uv_err, side_ok, d_err, offsets, shape_err = [], [], [], [], []
        for k, view_name in enumerate(("front", "back")):
            true_m = view["mask"][k]
            pred_m = m_f if k == 0 else mb_pred
            sel = true_m & pred_m
            c_pred, c_true = pred[f"coords_{view_name}"], view["coords"][k]
            uv_err.append(np.linalg.norm(c_pred[:2] - c_true[:2], axis=0)[sel])
            side_ok.append((np.sign(c_pred[2]) == np.sign(c_true[2]))[sel])
            d_true = view["garment_depth"][k] * np.float32(C.DEPTH_SCALE)
            signed = (pred[f"depth_{view_name}"] - d_true)[sel] * 100.0
            d_err.append(np.abs(signed))
            if signed.size:
                offsets.append(abs(float(signed.mean())))
                shape_err.append(np.abs(signed - signed.mean()))
        out["uv_error"] = float(np.concatenate(uv_err).mean())
        out["side_accuracy"] = float(np.concatenate(side_ok).mean())
        out["depth_error_cm"] = float(np.concatenate(d_err).mean())
        if offsets:
            out["depth_offset_cm"] = float(np.mean(offsets))
            out["depth_shape_error_cm"] = float(np.concatenate(shape_err).mean())
    return out


def evaluate_views(dataset: Any, back_net: Denoiser | None, mapping_net: Denoiser | None,
                   mapping: MappingSettings | None = None, sampling: SamplingSettings | None = None,
                   progress: bool = True, mirror_average: bool = True,
                   log: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Per-view and per-category metrics over a :class:`dmap.mapping.views.ViewDataset`.

    Returns:
        ``{"per_view": [{name, category, metrics...}], "per_category": {category: {metric: mean}},
        "num_views": {category: n}}``.
    """
    from tqdm.auto import tqdm

    rows = []
    for i in tqdm(range(len(dataset)), disable=not progress, desc="image models"):
        cat = CATEGORIES[int(dataset.category[i])]
        m = evaluate_view(dataset.raw(i), cat, back_net, mapping_net, mapping, sampling, mirror_average)
        rows.append({"name": dataset.names[i], "category": cat, **m})
    per_cat, counts = {}, {}
    for cat in CATEGORIES:
        sel = [r for r in rows if r["category"] == cat]
        if not sel:
            continue
        counts[cat] = len(sel)
        per_cat[cat] = {k: float(np.mean([r[k] for r in sel if k in r])) for k in METRICS
                        if any(k in r for r in sel)}
    return {"per_view": rows, "per_category": per_cat, "num_views": counts}
