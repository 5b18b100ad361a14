"""Evaluation of a reconstruction configuration over synthetic samples.

:func:`score` is the one scoring function: a garment against a sample's ground truth, by Chamfer
distance in cm (``dmap.metrics.chamfer_distance_cm``, 10k area-uniform samples per surface,
symmetric mean of L2 distances), silhouette IoU of the rendered reconstruction against the rendered
ground truth, and normal consistency. ``dmap-reconstruct`` (``summary.json``), ``dmap-evaluate``
and the scripts use it. For every sample of a dataset split the pipeline (built from the same
configs as ``dmap-reconstruct``) reconstructs the garment and :func:`score` compares it; per
category the median of each metric is reported, as in the paper's tables.
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

METRICS = ("chamfer_cm", "chamfer_points_cm", "iou", "normal_consistency")
"""The keys of :func:`score`."""


def score(garment: Any, truth: Any) -> dict[str, float]:
    """Metrics of a reconstructed garment against a synthetic sample's ground truth.

    Args:
        garment: the garment mesh (``dmap.types.GarmentMeshData``, world frame, metres; usually
            ``Reconstruction.garment.mesh``).
        truth: the sample (``dmap.synth.dataset.SyntheticSample``): its posed garment G, its
            camera and its rendered garment silhouettes.

    Returns:
        ``chamfer_cm`` (point-to-surface CD, cm), ``chamfer_points_cm`` (point-to-point CD with its
        sampling floor, for comparison with papers that report it), ``iou`` (silhouette IoU: one
        view when the camera's rays are parallel, where the mirrored back silhouette equals the
        front one, else the mean of both) and ``normal_consistency``.
    """
    import numpy as np

    from dmap.metrics import compare_meshes, mask_iou
    from dmap.render.observations import render_observations

    v = np.asarray(garment.vertices, np.float32)
    f = np.asarray(garment.mesh_faces, np.int64)
    faces = np.asarray(garment.faces)
    obs = render_observations(truth.camera, v, f, np.asarray(garment.panel_uv)[faces],
                              np.asarray(garment.panel_side)[faces[:, 0]].astype(np.int8), shade=False)
    gt_sil = truth.observations.garment_silhouette
    views = (0,) if truth.camera.parallel_rays else (0, 1)
    iou = float(np.mean([mask_iou(obs.garment_silhouette[i], gt_sil[i]) for i in views]))
    surface = compare_meshes((v, f), (truth.garment_vertices, truth.garment.mesh_faces))  # one sampling for all
    return {"chamfer_cm": surface["chamfer_cm"], "chamfer_points_cm": surface["chamfer_points_cm"],
            "iou": iou, "normal_consistency": surface["normal_consistency"]}


@dataclass(frozen=True)
class SampleResult:
    """Metrics of one sample."""

    category: str
    index: int
    metrics: dict
    seconds: float


def choose_samples(data: str | Path, split: str, per_category: int = 0,
                   categories: Sequence[str] | None = None) -> list[Any]:
    """The first ``per_category`` samples (0: all) of each category in ``split`` (``all``: every split).

    Raises:
        InputError: no sample matches.
    """
    from dmap.errors import InputError
    from dmap.synth.dataset import SyntheticDataset

    ds = SyntheticDataset(data, categories, None if split == "all" else split)
    chosen, count = [], {}
    for i, (cat, _, _) in enumerate(ds.items):
        if per_category and count.get(cat, 0) >= per_category:
            continue
        count[cat] = count.get(cat, 0) + 1
        chosen.append(i)
    if not chosen:
        raise InputError(f"no samples in {data} for split {split!r}; generate more with dmap-synth "
                         "or use --split all")
    return [ds[i] for i in chosen]


def observe_with_oracles(samples: Sequence[Any], resolution: int, use_back_view: bool = True) -> list[Any]:
    """The ``Observations`` (U~, M~, body, ...) of each synthetic sample with ground-truth estimators.

    The pipeline's own back-projection makes U~ and M~ at ``resolution``; the garment prior is the
    (cheap) oracle and its result is not returned (``dmap.testing.oracle_pipeline``).
    """
    from dmap.pipeline import PipelineSettings
    from dmap.testing import oracle_pipeline

    pipeline = oracle_pipeline(PipelineSettings(uv_resolution=resolution, use_back_view=use_back_view),
                               garment_prior={"name": "oracle", "uv_resolution": resolution})  # maps at R
    return [pipeline.run(sample.to_context()).observations for sample in samples]


def parse_settings(config_class: type, items: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings to typed keyword arguments of a config dataclass (script options).

    ``KEY`` is a setting's path, dotted into nested settings (``sampler.num_steps=7``); the result
    nests the same way (``{"sampler": {"num_steps": 7}}``), so ``config_class(**result)`` or
    :func:`apply_settings` takes it. A value is parsed by the field's type (bool accepts
    true/false/1/0, a choice its value, an optional field ``null``).

    Raises:
        ConfigError: a malformed item, an unknown key or a value of the wrong type.
    """
    from dmap._settings import leaf_settings, parse_value, type_name
    from dmap.errors import ConfigError

    leaves = leaf_settings(config_class)
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in leaves:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(leaves))}")
        kind = leaves[key][0]
        try:
            value = parse_value(kind, text)
        except ValueError as exc:
            raise ConfigError(f"--set {item!r}: {key} takes a {type_name(kind)} ({exc})") from None
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def apply_settings(config: Any, items: Sequence[str]) -> Any:
    """A copy of the config dataclass ``config`` with the ``KEY=VALUE`` changes of :func:`parse_settings`."""
    from dmap._settings import replace_nested

    return replace_nested(config, parse_settings(type(config), items))


def evaluate_pipeline(pipeline: Any, samples: Sequence[Any], log: Callable[[str], None] | None = None,
                      seed: int = 0) -> list[SampleResult]:
    """Reconstruct every sample with ``pipeline`` (its ground truth in the run context, with ``seed``)
    and :func:`score` it against that ground truth."""
    out = []
    for sample in samples:
        t0 = time.perf_counter()
        result = pipeline.run(sample.to_context(seed))
        metrics = score(result.garment.mesh, sample)
        out.append(SampleResult(sample.category, sample.index, metrics, time.perf_counter() - t0))
        if log:
            log(f"{sample.category}/{sample.index:06d}: " + ", ".join(f"{k}={v:.4f}" for k, v in metrics.items()))
    return out


def summarise(results: Sequence[SampleResult]) -> dict[str, dict[str, float]]:
    """Per-category (and overall) medians of each metric, with the sample count."""
    groups: dict[str, list[SampleResult]] = {}
    for r in results:
        groups.setdefault(r.category, []).append(r)
    groups["all"] = list(results)
    table = {}
    for cat, rs in groups.items():
        row = {m: float(statistics.median(r.metrics[m] for r in rs)) for m in METRICS
               if all(m in r.metrics for r in rs)}
        row["n"] = len(rs)
        row["seconds"] = float(statistics.median(r.seconds for r in rs))
        table[cat] = row
    return table


def markdown_table(table: dict[str, dict[str, float]], title: str) -> str:
    """The summary as a Markdown table (CD point-to-surface and, if measured, point-to-point in cm, IoU in %, NC)."""
    points = all("chamfer_points_cm" in r for r in table.values())
    head = "| category | n | CD (cm) | " + ("CD pts (cm) | " if points else "") + "IoU (%) | NC | s/sample |"
    lines = [f"### {title}", "", head, "|---" * head.count(" | ") + "|---|"]
    order = [c for c in ("skirt", "trousers", "shirt", "open_shirt") if c in table] + ["all"]
    for cat in order:
        r = table[cat]
        pts = f"{r['chamfer_points_cm']:.2f} | " if points else ""
        lines.append(f"| {cat} | {r['n']} | {r['chamfer_cm']:.2f} | {pts}{100 * r['iou']:.2f} | "
                     f"{r['normal_consistency']:.3f} | {r['seconds']:.1f} |")
    return "\n".join(lines) + "\n"


def write_results(results: Sequence[SampleResult], out_dir: str | Path, title: str, config: dict) -> Path:
    """Write ``results.json`` (per sample + summary + config) and ``results.md`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table = summarise(results)
    payload = {
        "title": title,
        "config": config,
        "summary": table,
        "samples": [{"category": r.category, "index": r.index, "seconds": r.seconds, **r.metrics} for r in results],
    }
    (out / "results.json").write_text(json.dumps(payload, indent=2) + "\n")
    (out / "results.md").write_text(markdown_table(table, title))
    return out
