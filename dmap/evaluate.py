"""Evaluation of a reconstruction configuration over synthetic samples: the names scripts import.

:func:`score` (``dmap.evaluation.scoring``) is the one scoring function: a garment against a
sample's ground truth, by Chamfer distance in cm (``dmap.metrics.chamfer_distance_cm``, 10k
area-uniform samples per surface, symmetric mean of L2 distances), silhouette IoU of the rendered
reconstruction against the rendered ground truth (at the sample's resolution and at one where a
pixel is at most 2 mm), and normal consistency. ``dmap-reconstruct`` (``summary.json``),
``dmap-evaluate`` and the scripts use it. :func:`choose_samples` (``dmap.evaluation.samples``)
loads the samples of a dataset split. The rest of this module is the in-memory form the scripts
use: :func:`evaluate_pipeline` over loaded samples, :func:`summarise` into per-category medians
and :func:`markdown_table`. ``dmap-evaluate`` itself runs ``dmap.evaluation`` (per-sample records,
resumable, sharded; ``docs/evaluation.md``).
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from dmap.evaluation.samples import choose_refs, choose_samples  # noqa: F401  (the names scripts import)
from dmap.evaluation.scoring import FINE_PIXEL_M, METRICS, score  # noqa: F401


@dataclass(frozen=True)
class SampleResult:
    """Metrics of one sample."""

    category: str
    index: int
    metrics: dict
    seconds: float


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
    """The summary as a Markdown table (CD point-to-surface and, if measured, point-to-point in cm, IoU
    in % and, if measured, the fine IoU, NC)."""
    points = all("chamfer_points_cm" in r for r in table.values())
    fine = all("iou_fine" in r for r in table.values())
    head = ("| category | n | CD (cm) | " + ("CD pts (cm) | " if points else "") + "IoU (%) | "
            + ("IoU fine (%) | " if fine else "") + "NC | s/sample |")
    lines = [f"### {title}", "", head, "|---" * head.count(" | ") + "|---|"]
    order = [c for c in ("skirt", "trousers", "shirt", "open_shirt") if c in table] + ["all"]
    for cat in order:
        r = table[cat]
        pts = f"{r['chamfer_points_cm']:.2f} | " if points else ""
        iou_fine = f"{100 * r['iou_fine']:.2f} | " if fine else ""
        lines.append(f"| {cat} | {r['n']} | {r['chamfer_cm']:.2f} | {pts}{100 * r['iou']:.2f} | {iou_fine}"
                     f"{r['normal_consistency']:.3f} | {r['seconds']:.1f} |")
    return "\n".join(lines) + "\n"
