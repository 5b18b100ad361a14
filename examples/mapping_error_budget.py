"""Where the learned mapping loses accuracy: its pattern coordinates or its garment depth.

Run::

    python examples/mapping_error_budget.py [--data data/synth] [--split val] [--per-category 3] \\
        [--json out.json] [-- reconstruction overrides, default experiment=no_refine]

Each chosen sample is reconstructed four times with the same pipeline (the defaults of
``dmap-reconstruct`` plus the overrides; ``experiment=no_refine`` unless others are given, so the
prior's garment is what is scored), the mapping stage's output changed between them:

* **learned**: the shipped mapping network as it is (what the pipeline runs);
* **true C**: the network's masks and garment depths D^g, the true pattern coordinates
  C = (u, v, side) wherever the true garment covers the pixel;
* **true D^g**: the network's masks and C, the true garment depths there;
* **true C and D^g**: both true, still on the network's masks.

The gap between *learned* and *true C* is what better pattern coordinates can buy, the gap to
*true D^g* what better depths can buy, the last row what the masks leave. The back normals stay the
learned ones in every row (the mapping network's input). Prints one line per sample and mode, the
medians and means per category and mode; ``--json`` writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]
MODES = ("learned", "true C", "true D^g", "true C and D^g")
METRICS = ("chamfer_cm", "chamfer_points_cm", "iou", "normal_consistency")


class MixedMapping:
    """A mapping stage that runs the learned model and swaps in the truth for some of its outputs."""

    def __init__(self, learned: Any, truth: Any, coords: bool, depth: bool) -> None:
        self.learned, self.truth, self.coords, self.depth = learned, truth, coords, depth

    def predict(self, normals: Any, body: Any, category: Any, ctx: Any) -> Any:
        out = self.learned.predict(normals, body, category, ctx)
        if not (self.coords or self.depth):
            return out
        t = self.truth.predict(normals, body, category, ctx)
        changes = {}
        for view in ("front", "back"):
            both = getattr(out, f"mask_{view}") & getattr(t, f"mask_{view}")
            if self.coords:
                changes[f"coords_{view}"] = np.where(both[None], getattr(t, f"coords_{view}"),
                                                     getattr(out, f"coords_{view}")).astype(np.float32)
            if self.depth:
                changes[f"depth_{view}"] = np.where(both, getattr(t, f"depth_{view}"),
                                                    getattr(out, f"depth_{view}")).astype(np.float32)
        return replace(out, **changes)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(REPO / "data" / "synth"))
    p.add_argument("--split", default="val", choices=["train", "val", "test"])
    p.add_argument("--per-category", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    p.add_argument("overrides", nargs="*", help="reconstruction overrides (default: experiment=no_refine)")
    return p


def pipelines(overrides: Sequence[str]) -> dict[str, Any]:
    """The four pipelines of :data:`MODES`, sharing every stage but the mapping."""
    from dmap.cli.config import compose
    from dmap.pipeline import Pipeline

    base = Pipeline.from_config(compose("reconstruct", list(overrides)))
    oracle = Pipeline.from_config(compose("reconstruct", [*overrides, "mapping_model=oracle"]))
    learned, truth = base.stages["mapping_model"], oracle.stages["mapping_model"]
    flags = {"learned": (False, False), "true C": (True, False), "true D^g": (False, True),
             "true C and D^g": (True, True)}
    return {m: Pipeline({**base.stages, "mapping_model": MixedMapping(learned, truth, *flags[m])}, base.settings)
            for m in MODES}


def summary(rows: list[dict]) -> dict[str, dict[str, dict[str, float]]]:
    """``{category or 'all': {mode: {metric: median, metric + ' mean': mean, 'n': count}}}``."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for cat in sorted({r["category"] for r in rows}) + ["all"]:
        out[cat] = {}
        for mode in MODES:
            sel = [r for r in rows if r["mode"] == mode and cat in (r["category"], "all")]
            if not sel:
                continue
            row: dict[str, float] = {"n": len(sel)}
            for m in METRICS:
                values = [r[m] for r in sel if m in r]
                if values:
                    row[m] = float(statistics.median(values))
                    row[m + " mean"] = float(np.mean(values))
            out[cat][mode] = row
    return out


def markdown(table: dict[str, dict[str, dict[str, float]]]) -> str:
    lines = ["| category | mapping | n | CD (cm) | CD mean | CD pts (cm) | IoU (%) | NC | NC mean |",
             "|---|---|---|---|---|---|---|---|---|"]
    for cat, modes in table.items():
        for mode, r in modes.items():
            lines.append(f"| {cat} | {mode} | {r['n']} | {r['chamfer_cm']:.3f} | {r['chamfer_cm mean']:.3f} | "
                         f"{r.get('chamfer_points_cm', float('nan')):.3f} | {100 * r['iou']:.2f} | "
                         f"{r['normal_consistency']:.3f} | {r['normal_consistency mean']:.3f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict:
    import torch

    from dmap.evaluation.samples import choose_samples
    from dmap.evaluation.scoring import score

    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    overrides = args.overrides or ["experiment=no_refine"]
    runs = pipelines(overrides)
    rows = []
    for sample in choose_samples(args.data, args.split, args.per_category):
        for mode, pipe in runs.items():
            result = pipe.run(sample.to_context(args.seed))
            metrics = score(result.garment.mesh, sample)
            rows.append({"category": sample.category, "index": sample.index, "mode": mode,
                         **{m: float(metrics[m]) for m in METRICS if m in metrics}})
            print(f"{sample.category}/{sample.index:06d} {mode:>15}: "
                  + ", ".join(f"{m}={metrics[m]:.4f}" for m in METRICS if m in metrics), flush=True)
    table = summary(rows)
    print(markdown(table))
    if args.json:
        Path(args.json).write_text(json.dumps({"overrides": overrides, "split": args.split, "rows": rows,
                                               "summary": table}, indent=2))
    return table


if __name__ == "__main__":
    try:
        main()
    except Exception as exc:  # one line, non-zero exit
        from dmap.errors import DmapError

        if isinstance(exc, DmapError):
            sys.exit(f"mapping_error_budget: {exc}")
        raise
