"""Synthetic-world throughput: seconds per phase and samples per hour per core.

Two modes:

- ``python benchmarks/synth_throughput.py generate --per-category 1`` makes fresh samples in this
  process (one core) and times pattern + sewing, drape, render and save separately;
- ``python benchmarks/synth_throughput.py dataset data/synth`` summarises the timings that
  ``dmap-synth`` recorded in every sample of a dataset (``info.seconds``) and times rendering on load.

Reports the median per category and overall, and samples per hour per core.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np


def _report(rows: list[dict]) -> None:
    by_cat: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_cat[r["category"]].append(r)
    keys = [k for k in ("pattern", "drape", "render", "save", "total") if any(k in r for r in rows)]
    print("| category | n | vertices | " + " | ".join(f"{k} (s)" for k in keys) + " | samples/h/core |")
    print("|---|---|---|" + "---|" * len(keys) + "---|")
    for cat, rs in sorted(by_cat.items()) + [("all", rows)]:
        med = {k: (statistics.median(r[k] for r in rs if k in r) if any(k in r for r in rs) else float("nan"))
               for k in keys}
        verts = int(statistics.median(r["vertices"] for r in rs))
        print(f"| {cat} | {len(rs)} | {verts} | " + " | ".join(f"{med[k]:.2f}" for k in keys)
              + f" | {3600.0 / med['total']:.0f} |")


def from_dataset(root: str, max_render: int) -> None:
    from dmap.synth.dataset import SyntheticDataset

    ds = SyntheticDataset(root)
    rows = []
    for i, (cat, idx, path) in enumerate(ds.items):
        s = ds[i]
        sec = s.info.get("seconds", {})
        row = {"category": cat, "vertices": s.info.get("num_vertices", len(s.posed_vertices)),
               "pattern": sec.get("pattern", np.nan), "drape": sec.get("drape", np.nan)}
        if i % max(1, len(ds) // max(1, max_render)) == 0:  # time rendering on a spread of samples
            t0 = time.perf_counter()
            _ = s.renders
            row["render"] = time.perf_counter() - t0
        row["total"] = row["pattern"] + row["drape"] + row.get("render", 0.0)
        rows.append(row)
    print(f"{len(rows)} samples in {root} (timings recorded by dmap-synth; workers share the cores)")
    _report(rows)


def generate(per_category: int, body_resolution: str) -> None:
    import torch

    from dmap.synth.generate import SynthConfig, generate_sample, sample_path
    from dmap.types import CATEGORIES

    torch.set_num_threads(1)
    cfg = SynthConfig(body_resolution=body_resolution)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for cat in CATEGORIES:
            for idx in range(per_category):
                t0 = time.perf_counter()
                s = generate_sample(cat, idx, cfg)
                t1 = time.perf_counter()
                _ = s.renders
                t2 = time.perf_counter()
                s.save(sample_path(tmp, cat, idx))
                t3 = time.perf_counter()
                rows.append({"category": cat, "vertices": len(s.posed_vertices), "pattern": s.info["seconds"]["pattern"],
                             "drape": s.info["seconds"]["drape"], "render": t2 - t1, "save": t3 - t2, "total": t3 - t0})
    print(f"fresh samples, one process, torch threads 1, body {body_resolution}")
    _report(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="mode", required=True)
    g = sub.add_parser("generate")
    g.add_argument("--per-category", type=int, default=1)
    g.add_argument("--body-resolution", default="full")
    d = sub.add_parser("dataset")
    d.add_argument("root")
    d.add_argument("--max-render", type=int, default=20, help="about this many samples are rendered for timing")
    args = parser.parse_args()
    if args.mode == "generate":
        generate(args.per_category, args.body_resolution)
    else:
        from_dataset(args.root, args.max_render)


if __name__ == "__main__":
    main()
