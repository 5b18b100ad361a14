"""How the value of a partial-UV-map cell is read from its pixels, measured with the true mapping.

Run::

    python examples/uv_cell_rule.py [--data data/synth] [--split val] [--per-category 3] \\
        [--sigmas 0.25 0.35 0.5 1.0] [--json out.json]

For each chosen sample, U~ is assembled from the sample's ground-truth mapping images (both views)
with ``rule="mean"`` and with ``rule="linear"`` at each width ``sigma_cells``
(``dmap.geometry.backproject``). Per category it prints the median and 95th percentile of the
distance (cm) between U~ and the true UV map over the cells that are observed and inside the true
panel mask, and the silhouette IoU of the garment read at the *true* pattern's vertices from U~
where observed and the true map elsewhere (``posed_mesh_from_uv_map``, linear boundary): what the
cell rule alone costs the rendered silhouette. Takes about a minute for 12 garments.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(REPO / "data" / "synth"))
    p.add_argument("--split", default="val", choices=["train", "val", "test", "all"])
    p.add_argument("--per-category", type=int, default=3)
    p.add_argument("--resolution", type=int, default=64, help="R of the UV maps")
    p.add_argument("--sigmas", type=float, nargs="+", default=[0.25, 0.35, 0.5, 1.0])
    p.add_argument("--json", default=None)
    return p


def main(argv: Sequence[str] | None = None) -> dict:
    from dmap.evaluate import choose_samples, score
    from dmap.geometry.backproject import assemble_partial_uv_map
    from dmap.geometry.garment import posed_mesh_from_uv_map
    from dmap.types import CATEGORIES

    args = build_parser().parse_args(argv)
    R = args.resolution
    samples = choose_samples(args.data, args.split, args.per_category)
    variants = [("mean", None)] + [("linear", float(s)) for s in args.sigmas]
    rows = []
    for s in samples:
        o = s.observations
        U, M = s.uv_map(R)
        rest = s.garment_mesh(s.rest_vertices)
        views = (o.garment_coords[0], o.garment_depth[0], o.garment_mask[0],
                 o.garment_coords[1], o.garment_depth[1], o.garment_mask[1])
        for rule, sigma in variants:
            extra = {} if sigma is None else {"sigma_cells": sigma}
            Ut, Mt = assemble_partial_uv_map(s.camera, *views, R, rule=rule, **extra)
            mixed = np.where(Mt[:, None], Ut, U)
            err = np.linalg.norm((mixed - U).transpose(0, 2, 3, 1)[Mt & M], axis=1) * 100.0
            mesh = posed_mesh_from_uv_map(rest, mixed, M | Mt, boundary="linear")
            iou = score(mesh, s)["iou"]
            rows.append({"sample": f"{s.category}/{s.index:06d}", "category": s.category,
                         "rule": rule if sigma is None else f"linear {sigma:g}",
                         "error_p50_cm": float(np.median(err)), "error_p95_cm": float(np.percentile(err, 95)),
                         "iou": float(iou)})
        print(f"{s.category}/{s.index:06d}: " + ", ".join(
            f"{r['rule']} {r['error_p50_cm']:.2f}/{r['error_p95_cm']:.2f} cm IoU {100 * r['iou']:.2f}"
            for r in rows[-len(variants):]), file=sys.stderr, flush=True)

    cats = [c for c in CATEGORIES if any(r["category"] == c for r in rows)]
    lines = [f"U~ cell rule, true mapping, `{args.split}` split, {len(samples)} garments, R = {R}: "
             "median per category of the U~ error (median / 95th percentile over cells, cm) and of "
             "the silhouette IoU (%) of U~ read on the true pattern.", "",
             "| rule | " + " | ".join(cats) + " |", "|---|" + "---|" * len(cats)]
    summary = {}
    for name in dict.fromkeys(r["rule"] for r in rows):
        cells = []
        for c in cats:
            sel = [r for r in rows if r["rule"] == name and r["category"] == c]
            med = {k: float(np.median([r[k] for r in sel])) for k in ("error_p50_cm", "error_p95_cm", "iou")}
            summary.setdefault(name, {})[c] = med
            cells.append(f"{med['error_p50_cm']:.2f} / {med['error_p95_cm']:.2f} cm, {100 * med['iou']:.2f}%")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(table)
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": summary, "samples": rows}, indent=1))
    return summary


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
