"""How much the normal fusion of the garment depth helps, view by view, at several screening weights.

Run::

    python examples/depth_fusion_study.py [--data data/synth] [--split val] [--per-category 0] \\
        [--screens 0.002 0.005 0.02 0.1] [--true-back-normals] [--json out.json]

Each chosen sample goes through the default pipeline's stages up to the mapping (ground-truth
front normals and body, the shipped back-normal and mapping networks, the option off), then the
network's garment depth of each view is fused with that view's normals
(``dmap.mapping.depth_fusion``) at each ``screen``; the mean |D^g - D^g_true| in cm over the
pixels of both the predicted and the true garment mask is printed for the network's depth and
every fused one, per sample and then per category and view (mean, and on how many samples the
fusion is better). ``--true-back-normals`` fuses the back view with the true N_B instead of the
network's (what a perfect back-normal model would let the fusion do).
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
    p.add_argument("--split", default="val", choices=["train", "val", "test"])
    p.add_argument("--per-category", type=int, default=0, help="0: every sample of the split")
    p.add_argument("--screens", type=float, nargs="+", default=[0.002, 0.005, 0.02, 0.1])
    p.add_argument("--true-back-normals", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", default=None)
    return p


def summary(rows: list[dict], screens: Sequence[float]) -> list[str]:
    lines = []
    for view in ("front", "back"):
        for cat in sorted({r["category"] for r in rows}) + ["all"]:
            sel = [r for r in rows if cat in (r["category"], "all")]
            net = float(np.mean([r[f"{view}_network"] for r in sel]))
            parts = [f"{sc:g}: {np.mean([r[f'{view}_{sc:g}'] for r in sel]):.3f} "
                     f"({sum(r[f'{view}_{sc:g}'] < r[f'{view}_network'] for r in sel)}/{len(sel)})" for sc in screens]
            lines.append(f"{view:5s} {cat:10s} n={len(sel):3d} network {net:.3f} | " + "  ".join(parts))
    return lines


def main(argv: Sequence[str] | None = None) -> list[dict]:
    import torch

    from dmap.cli.config import compose
    from dmap.evaluation.samples import choose_samples
    from dmap.mapping.depth_fusion import fuse_depth_with_normals
    from dmap.mapping.settings import NormalFusionSettings
    from dmap.pipeline import Pipeline

    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    pipe = Pipeline.from_config(compose("reconstruct", ["experiment=no_refine"]))
    rows = []
    for sample in choose_samples(args.data, args.split, args.per_category):
        ctx = sample.to_context(0)
        framing, normals, body = pipe.front_end(ctx)
        category = framing.input.category or framing.segmentation.category
        normals = pipe.stages["back_normal_model"].predict(normals, body, category, ctx)
        mapping = pipe.stages["mapping_model"].predict(normals, body, category, ctx)
        truth = sample.renders
        row = {"category": sample.category, "index": sample.index}
        for view in ("front", "back"):
            n = normals.front if view == "front" else (truth["normals_back"] if args.true_back_normals else normals.back)
            mask = getattr(mapping, f"mask_{view}")
            scored = mask & truth[f"garment_mask_{view}"]
            d_true, d = truth[f"garment_depth_{view}"], getattr(mapping, f"depth_{view}")
            row[f"{view}_network"] = float(np.abs(d - d_true)[scored].mean() * 100)
            for sc in args.screens:
                fused = fuse_depth_with_normals(d, n, mask, body.camera.pixel_size,
                                                NormalFusionSettings(enabled=True, screen=sc))
                row[f"{view}_{sc:g}"] = float(np.abs(fused - d_true)[scored].mean() * 100)
        rows.append(row)
        print(f"{sample.category}/{sample.index:06d}: " + ", ".join(f"{k}={v:.3f}" for k, v in row.items()
                                                                   if isinstance(v, float)), flush=True)
    print("\n".join(summary(rows, args.screens)))
    if args.json:
        Path(args.json).write_text(json.dumps({"split": args.split, "screens": args.screens,
                                               "true_back_normals": args.true_back_normals, "rows": rows}, indent=1))
    return rows


if __name__ == "__main__":
    try:
        main()
    except Exception as exc:
        from dmap.errors import DmapError

        if isinstance(exc, DmapError):
            sys.exit(f"depth_fusion_study: {exc}")
        raise
