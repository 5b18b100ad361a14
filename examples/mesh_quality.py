"""Is the reconstructed rest garment fit for a cloth simulator? Mesh quality of G_rest per category.

Run::

    python examples/mesh_quality.py [--data data/synth] [--split val] [--per-category 2] \\
        [--json out.json] -- garment_prior=disp experiment=disp_from_skinned [KEY=VALUE ...]

Everything after ``--`` is a ``dmap-reconstruct`` override, as for ``dmap-evaluate``; the estimators
are whatever those configs choose (ground-truth oracles on synthetic samples by default). For each
chosen sample the pipeline runs and ``dmap.physics.mesh_quality`` measures the welded rest mesh
G_rest of the prior (the posed mesh shares its topology) and, beside it, the true garment's mesh.
Per category it prints the medians of face count, components, non-manifold edges and vertices,
misoriented edges, degenerate and sliver faces (smallest angle under 5 degrees) and the 1st
percentile of the smallest face angle, and the largest value over the samples where any is worse.
With ``--score`` it also scores each reconstruction as ``dmap-evaluate`` does (``dmap.evaluate.score``:
CD, CD pts, IoU, NC, seconds per sample) and prints that table too, so one run gives both.

The two meshings of G_rest side by side (``garment_prior.meshing``, ``dmap.isp.meshing``)::

    python examples/mesh_quality.py --score -- experiment=ground_truth_mapping garment_prior.meshing=grid
    python examples/mesh_quality.py --score -- experiment=ground_truth_mapping garment_prior.meshing=outline
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Sequence

REPO = Path(__file__).resolve().parents[1]
KEYS = ("faces", "components", "nonmanifold_edges", "nonmanifold_vertices", "misoriented_edges",
        "degenerate_faces", "sliver_faces", "min_angle_p1_deg", "min_angle_deg")
WORST_IS_SMALLEST = {"min_angle_p1_deg", "min_angle_deg"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(REPO / "data" / "synth"))
    p.add_argument("--split", default="val", choices=["train", "val", "test", "all"])
    p.add_argument("--categories", nargs="*", default=None)
    p.add_argument("--per-category", type=int, default=2)
    p.add_argument("--json", default=None)
    p.add_argument("--score", action="store_true", help="also score the reconstructions (dmap.evaluate.score)")
    return p


def welded_quality(mesh) -> dict[str, float]:
    from dmap.physics import mesh_quality

    return mesh_quality(mesh.vertices, mesh.mesh_faces)


def summarise(rows: Sequence[dict]) -> dict:
    out = {}
    for cat in dict.fromkeys(r["category"] for r in rows):
        group = [r for r in rows if r["category"] == cat]
        out[cat] = {"n": len(group)}
        for which in ("reconstruction", "truth"):
            values = {k: [r[which][k] for r in group] for k in KEYS}
            out[cat][which] = {
                "median": {k: statistics.median(v) for k, v in values.items()},
                "worst": {k: (min(v) if k in WORST_IS_SMALLEST else max(v)) for k, v in values.items()},
            }
    return out


def markdown(summary: dict) -> str:
    head = ("| category | n | mesh | faces | components | non-manifold edges / vertices | misoriented edges "
            "| degenerate | slivers (< 5 deg) | smallest angle, 1st pct / min (deg) |")
    lines = [head, "|" + "---|" * 10]
    for cat, s in summary.items():
        for which in ("reconstruction", "truth"):
            m, w = s[which]["median"], s[which]["worst"]
            lines.append(
                f"| {cat} | {s['n']} | {'G_rest' if which == 'reconstruction' else 'truth'} | {m['faces']:.0f} "
                f"| {m['components']:.0f} (max {w['components']:.0f}) "
                f"| {m['nonmanifold_edges']:.0f} / {m['nonmanifold_vertices']:.0f} "
                f"(max {w['nonmanifold_edges']:.0f} / {w['nonmanifold_vertices']:.0f}) "
                f"| {m['misoriented_edges']:.0f} (max {w['misoriented_edges']:.0f}) "
                f"| {m['degenerate_faces']:.0f} (max {w['degenerate_faces']:.0f}) "
                f"| {m['sliver_faces']:.0f} (max {w['sliver_faces']:.0f}) "
                f"| {m['min_angle_p1_deg']:.1f} / {m['min_angle_deg']:.2f} (worst {w['min_angle_deg']:.2f}) |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict:
    import time

    from dmap.cli.config import compose, require_values, store_configs
    from dmap.evaluate import SampleResult, choose_samples, markdown_table, score
    from dmap.evaluate import summarise as summarise_scores
    from dmap.pipeline import Pipeline
    from dmap.registry import STAGES

    argv = list(sys.argv[1:] if argv is None else argv)
    overrides = argv[argv.index("--") + 1:] if "--" in argv else []
    args = build_parser().parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    registry = store_configs()
    cfg = compose("reconstruct", overrides, registry)
    require_values(cfg, list(STAGES))
    pipeline = Pipeline.from_config(cfg, registry)
    rows, scored = [], []
    for sample in choose_samples(args.data, args.split, args.per_category, args.categories):
        t0 = time.perf_counter()
        result = pipeline.run(sample.to_context(int(cfg.seed)))
        seconds = time.perf_counter() - t0
        row = {"category": sample.category, "index": sample.index,
               "reconstruction": welded_quality(result.rest.mesh),
               "truth": welded_quality(sample.garment_mesh(sample.rest_vertices))}
        if args.score:
            row["metrics"] = score(result.garment.mesh, sample)
            row["seconds"] = seconds
            scored.append(SampleResult(sample.category, sample.index, row["metrics"], seconds))
        rows.append(row)
        r = row["reconstruction"]
        print(f"{sample.category}/{sample.index:06d}: faces {r['faces']:.0f}, components {r['components']:.0f}, "
              f"bow ties {r['nonmanifold_vertices']:.0f}, misoriented {r['misoriented_edges']:.0f}, "
              f"slivers {r['sliver_faces']:.0f}, smallest angle {r['min_angle_deg']:.2f} deg"
              + "".join(f", {k} {v:.4f}" for k, v in row.get("metrics", {}).items()), file=sys.stderr)
    summary = {"overrides": overrides, "data": str(args.data), "split": args.split,
               "per_category": summarise(rows), "samples": rows}
    print(markdown(summary["per_category"]))
    if scored:
        summary["accuracy"] = summarise_scores(scored)
        print()
        print(markdown_table(summary["accuracy"], "Accuracy (dmap.evaluate.score): " + " ".join(overrides)))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    from dmap.cli.common import run_guarded

    run_guarded(main)
