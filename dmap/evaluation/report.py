"""The report of an evaluation: the per-sample records of the chosen samples merged into tables and plots.

Written into the results folder, each file atomically (``docs/evaluation.md`` lists the columns):

* ``samples.csv``: one row per chosen sample, its status, metrics, descriptors and timings;
* ``results.json``: ``title``, ``config``, ``run_key``, ``counts``, ``summary`` (per-category
  medians, the shape ``dmap.evaluate.summarise`` gives), ``statistics`` (per category and metric:
  median, mean, quartiles, a 95% bootstrap interval of the median), ``samples`` (the scored ones,
  ``{category, index, seconds, <metric>: value}``) and ``not_scored``;
* ``results.md``: the medians per category, then per category every metric's median with its
  interval, mean and interquartile range, then the samples that were not scored;
* ``plots/``: box plots of each metric per category, and the error against the garment's
  looseness and against the view angle and the pose.

Everything but the timings in ``samples.csv`` and ``results.json`` depends on the records alone, so
one worker and several give the same tables; the bootstrap draws are seeded.
"""

from __future__ import annotations

import csv
import io
import json
import zlib
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from dmap.evaluation.scoring import DESCRIPTORS, METRICS
from dmap.evaluation.store import write_atomic, write_json

REPORT_FORMAT = "dmap.evaluate-report/1"
"""``format`` of ``results.json``."""

BOOTSTRAP_RESAMPLES = 2000
"""Resamples of the bootstrap interval of the median (percentile method)."""

LABELS = {"chamfer_cm": "CD (cm)", "chamfer_points_cm": "CD pts (cm)", "iou": "IoU (%)",
          "iou_fine": "IoU fine (%)", "normal_consistency": "NC"}
"""How the tables name each metric."""

_SCALE = {"iou": 100.0, "iou_fine": 100.0}
_DIGITS = {"normal_consistency": 3}

CSV_COLUMNS = ("category", "index", "status", *METRICS, *DESCRIPTORS, "seconds", "score_seconds", "source", "error")
"""The columns of ``samples.csv``."""


@dataclass(frozen=True)
class Row:
    """One chosen sample in the report.

    Attributes:
        category: its category.
        index: its index.
        source: its file.
        status: ``ok``, ``unreadable``, ``failed`` or ``missing`` (no record of the run key yet).
        record: its record, ``None`` when missing.
    """

    category: str
    index: int
    source: str
    status: str
    record: dict | None


def collect(folder: Any, refs: Sequence[Any], run_key: str) -> list[Row]:
    """The report's rows: the record of each chosen sample (``refs``) in ``folder``.

    A record of another run key, or of another version of the sample's file, counts as missing.
    """
    rows = []
    for ref in refs:
        record = folder.read_record(ref.name)
        if record is not None and (record.get("run_key") != run_key or record.get("sample_sha256") != ref.digest()):
            record = None
        status = "missing" if record is None else record["status"]
        rows.append(Row(ref.category, int(ref.index), str(ref.path), status, record))
    return rows


def prior_rows(rows: Sequence[Row]) -> list[Row] | None:
    """The rows as the garment prior's garment scored them (each record's ``prior``: the run without
    refinement, read from the same reconstructions), or ``None`` when a scored record has none (a run
    without a garment refiner, or records made before the prior was scored)."""
    from dataclasses import replace

    scored = [r for r in rows if r.status == "ok"]
    if not scored or any("prior" not in r.record for r in scored):
        return None
    return [replace(r, record={**r.record, "metrics": r.record["prior"]["metrics"],
                               "seconds": r.record["prior"]["seconds"]}) if r.status == "ok" else r for r in rows]


def groups(rows: Sequence[Row]) -> dict[str, list[Row]]:
    """Rows per category (in ``dmap.types.CATEGORIES`` order, others after) and ``all``."""
    from dmap.types import CATEGORIES

    cats = [c for c in CATEGORIES if any(r.category == c for r in rows)]
    cats += sorted({r.category for r in rows} - set(cats))
    out = {c: [r for r in rows if r.category == c] for c in cats}
    out["all"] = list(rows)
    return out


def statistics(values: Sequence[float], seed: int) -> dict[str, Any]:
    """Median, mean, quartiles and the 95% percentile-bootstrap interval of the median.

    Args:
        values: one metric over the scored samples of a group.
        seed: seeds the bootstrap draws (the same values and seed give the same interval).

    Returns:
        ``{"n", "median", "mean", "q25", "q75", "ci95"}``; ``ci95`` is ``[low, high]``, or ``None``
        for fewer than two values; every statistic ``None`` for no value.
    """
    import warnings

    from scipy.stats import bootstrap

    x = np.asarray(values, np.float64)
    if len(x) == 0:
        return {"n": 0, "median": None, "mean": None, "q25": None, "q75": None, "ci95": None}
    ci = None
    if len(x) >= 2:
        if np.all(x == x[0]):
            ci = [float(x[0]), float(x[0])]
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = bootstrap((x,), np.median, n_resamples=BOOTSTRAP_RESAMPLES, confidence_level=0.95,
                                method="percentile", rng=np.random.default_rng(seed))
            ci = [float(res.confidence_interval.low), float(res.confidence_interval.high)]
    q25, q75 = np.percentile(x, [25, 75])
    return {"n": int(len(x)), "median": float(np.median(x)), "mean": float(x.mean()), "q25": float(q25),
            "q75": float(q75), "ci95": ci}


def table_statistics(rows: Sequence[Row], seed: int = 0) -> dict[str, dict]:
    """Per group (category, ``all``): the counts per status and :func:`statistics` of each metric."""
    out = {}
    for name, rs in groups(rows).items():
        scored = [r.record for r in rs if r.status == "ok"]
        entry: dict[str, Any] = {"chosen": len(rs), **{s: sum(r.status == s for r in rs)
                                                       for s in ("ok", "unreadable", "failed", "missing")}}
        for metric in METRICS:
            values = [rec["metrics"][metric] for rec in scored if metric in rec["metrics"]]
            entry[metric] = statistics(values, zlib.crc32(f"{seed}/{name}/{metric}".encode()))
        out[name] = entry
    return out


def _fmt(metric: str, value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value * _SCALE.get(metric, 1.0):.{_DIGITS.get(metric, 2)}f}"


def markdown(rows: Sequence[Row], stats: Mapping[str, dict], title: str, about: str) -> str:
    """``results.md``: the medians per category, the spread per category, the samples not scored."""
    head = "| category | n | " + " | ".join(LABELS[m] for m in METRICS) + " |"
    lines = [f"## {title}", "", about, "", head, "|---" * (len(METRICS) + 2) + "|"]
    for name, entry in stats.items():
        lines.append(f"| {name} | {entry['ok']} | " + " | ".join(_fmt(m, entry[m]["median"]) for m in METRICS) + " |")
    lines += ["", "Medians over the scored samples. Below, per category: the median with its 95% bootstrap interval "
              f"(percentile method, {BOOTSTRAP_RESAMPLES} seeded resamples), the mean and the interquartile range "
              "(25th to 75th percentile)."]
    for name, entry in stats.items():
        lines += ["", f"### {name} ({entry['ok']} of {entry['chosen']} scored)", "",
                  "| metric | median | 95% interval of the median | mean | IQR |", "|---|---|---|---|---|"]
        for m in METRICS:
            s = entry[m]
            ci = "–" if s["ci95"] is None else f"{_fmt(m, s['ci95'][0])} – {_fmt(m, s['ci95'][1])}"
            iqr = "–" if s["q25"] is None else f"{_fmt(m, s['q25'])} – {_fmt(m, s['q75'])}"
            lines.append(f"| {LABELS[m]} | {_fmt(m, s['median'])} | {ci} | {_fmt(m, s['mean'])} | {iqr} |")
    unscored = [r for r in rows if r.status != "ok"]
    if unscored:
        lines += ["", "### Not scored", "", "| sample | status | reason |", "|---|---|---|"]
        for r in unscored:
            reason = (r.record or {}).get("error") or "no result yet (a shard has not finished)"
            lines.append(f"| {r.category}/{r.index:06d} | {r.status} | {reason.replace('|', '/')} |")
    return "\n".join(lines) + "\n"


def samples_csv(rows: Sequence[Row]) -> str:
    """``samples.csv``: one row per chosen sample (:data:`CSV_COLUMNS`; empty cells for what it lacks)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for r in rows:
        rec = r.record or {}
        row = {"category": r.category, "index": r.index, "status": r.status, "source": r.source,
               "error": rec.get("error"), "seconds": rec.get("seconds"), "score_seconds": rec.get("score_seconds")}
        row.update(rec.get("metrics") or {})
        row.update(rec.get("descriptors") or {})
        writer.writerow({k: ("" if row.get(k) is None else row[k]) for k in CSV_COLUMNS})
    return buf.getvalue()


def results_json(rows: Sequence[Row], stats: Mapping[str, dict], title: str, config: Mapping[str, Any],
                 run_key: str) -> dict:
    """``results.json`` (the keys ``examples/make_results.py`` has read since before run keys stay)."""
    from dmap.evaluate import SampleResult, summarise

    scored = [r for r in rows if r.status == "ok"]
    results = [SampleResult(r.category, r.index, r.record["metrics"], r.record["seconds"]) for r in scored]
    return {
        "format": REPORT_FORMAT, "title": title, "config": dict(config), "run_key": run_key,
        "counts": {k: stats["all"][k] for k in ("chosen", "ok", "unreadable", "failed", "missing")},
        "summary": summarise(results) if results else {},
        "statistics": {name: {m: entry[m] for m in METRICS} for name, entry in stats.items()},
        "samples": [{"category": r.category, "index": r.index, "seconds": r.record["seconds"], **r.record["metrics"]}
                    for r in scored],
        "not_scored": [{"category": r.category, "index": r.index, "status": r.status,
                        "error": (r.record or {}).get("error")} for r in rows if r.status != "ok"],
    }


def write_report(folder: Any, rows: Sequence[Row], title: str, about: str, config: Mapping[str, Any],
                 run_key: str, seed: int = 0, plots: bool = True) -> dict[str, dict]:
    """Write ``samples.csv``, ``results.json``, ``results.md`` and the plots into ``folder``.

    Returns:
        the statistics (:func:`table_statistics`).
    """
    stats = table_statistics(rows, seed)
    root = folder.root
    write_atomic(root / "samples.csv", samples_csv(rows))
    write_json(root / "results.json", results_json(rows, stats, title, config, run_key))
    write_atomic(root / "results.md", markdown(rows, stats, title, about))
    if plots:
        write_plots(root / "plots", rows)
    return stats


# ------------------------------------------------------------------------------------- plots
def write_plots(out: Any, rows: Sequence[Row]) -> list[str]:
    """The report's figures (PNG, matplotlib's Agg renderer, no global state touched).

    * ``metrics_by_category.png``: a box plot of each metric per category;
    * ``error_vs_looseness.png``: CD and fine IoU against the true garment's mean distance to the body;
    * ``error_vs_pose.png``: CD against the view angle and against the body's pose (marker: motion).

    Returns:
        the names of the files written (none without a scored sample).
    """
    scored = [r for r in rows if r.status == "ok"]
    if not scored:
        return []
    cats = [c for c in groups(rows) if c != "all"]
    written = []

    def save(fig: Any, name: str) -> None:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110, metadata={"Software": None})
        write_atomic(out / name, buf.getvalue())
        written.append(name)

    fig = _figure(len(METRICS), width=3.0)
    for ax, m in zip(fig.axes, METRICS):
        data = [[r.record["metrics"][m] * _SCALE.get(m, 1.0) for r in scored if r.category == c] for c in cats]
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(range(1, len(cats) + 1), [c.replace("_", "\n") for c in cats], fontsize=8)
        ax.set_title(LABELS[m], fontsize=10)
    save(fig, "metrics_by_category.png")

    fig = _figure(2, width=4.2)
    for ax, m in zip(fig.axes, ("chamfer_cm", "iou_fine")):
        _scatter(ax, scored, cats, "looseness_cm", m, by="category")
        ax.set_xlabel("looseness: mean distance of the true garment to the body (cm)", fontsize=8)
    save(fig, "error_vs_looseness.png")

    fig = _figure(2, width=4.2)
    _scatter(fig.axes[0], scored, cats, "view_deg", "chamfer_cm", by="motion", absolute=True)
    fig.axes[0].set_xlabel("|view angle| (degrees)", fontsize=8)
    _scatter(fig.axes[1], scored, cats, "pose_deg", "chamfer_cm", by="motion")
    fig.axes[1].set_xlabel("mean bone rotation from the A-pose (degrees)", fontsize=8)
    save(fig, "error_vs_pose.png")
    return written


def _figure(panels: int, width: float) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * panels, 3.4), layout="constrained")
    for i in range(panels):
        fig.add_subplot(1, panels, i + 1)
    return fig


def _scatter(ax: Any, scored: Sequence[Row], cats: Sequence[str], x_key: str, metric: str, by: str,
             absolute: bool = False) -> None:
    markers = "osD^vP*X"
    kinds = sorted({str((r.record["descriptors"] or {}).get("motion")) for r in scored}) if by == "motion" else list(cats)
    for i, kind in enumerate(kinds):
        pts = []
        for r in scored:
            d = r.record["descriptors"] or {}
            if (r.category if by == "category" else str(d.get("motion"))) != kind or d.get(x_key) is None:
                continue
            x = abs(d[x_key]) if absolute else d[x_key]
            pts.append((x, r.record["metrics"][metric] * _SCALE.get(metric, 1.0)))
        if pts:
            xs, ys = zip(*pts)
            ax.scatter(xs, ys, s=14, marker=markers[i % len(markers)], label=kind, alpha=0.8)
    ax.set_ylabel(LABELS[metric], fontsize=9)
    if ax.collections:
        ax.legend(fontsize=7, title=by, title_fontsize=7)
    else:
        ax.text(0.5, 0.5, f"no sample has {x_key}", ha="center", va="center", transform=ax.transAxes)


def read_results(folder: Any) -> dict:
    """The parsed ``results.json`` of a results folder (``str`` or ``Path`` accepted)."""
    from pathlib import Path

    return json.loads((Path(getattr(folder, "root", folder)) / "results.json").read_text())
