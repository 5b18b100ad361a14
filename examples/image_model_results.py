"""Accuracy of the image models (back normals, mapping) per category on a held-out split.

Run ``python examples/image_model_results.py --split test [--back-normals DIR] [--mapping DIR]
[--steps N] [--no-mirror] [--out docs/images/image_models_test.json] [--record-in BUNDLE]``. Each held-out drape
is seen at its own view with ground-truth N_F and body (the paper's synthetic protocol); the
mapping model sees the back-normal model's N_B and back mask, as in the pipeline. Prints a Markdown table and writes the JSON.
Weights default to the shipped bundle; the view cache is built on first use (``dmap-train``'s).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dmap.export.bundle import SHIPPED

REPO = Path(__file__).resolve().parents[1]

LABELS = {
    "back_normal_mean_deg": "N_B mean (deg)", "back_normal_median_deg": "N_B median (deg)",
    "back_mask_iou": "back mask IoU (%)", "uv_error": "(u, v) error", "side_accuracy": "side acc. (%)",
    "depth_error_cm": "D^g error (cm)",
    "depth_offset_cm": "D^g offset (cm)",
    "depth_shape_error_cm": "D^g error less offset (cm)",
}
PERCENT = {"back_mask_iou", "side_accuracy"}


def table(result: dict, title: str) -> str:
    from dmap.mapping.evaluate import METRICS

    cats = list(result["per_category"])
    lines = [f"### {title}", "", "| category | views | " + " | ".join(LABELS[m] for m in METRICS) + " |",
             "| --- | --- | " + " | ".join("---" for _ in METRICS) + " |"]
    for c in cats:
        row = result["per_category"][c]
        vals = []
        for m in METRICS:
            v = row.get(m)
            vals.append("-" if v is None else (f"{100 * v:.1f}" if m in PERCENT else f"{v:.3f}" if m == "uv_error" else f"{v:.2f}"))
        lines.append(f"| {c} | {result['num_views'][c]} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(REPO / "data" / "synth"))
    p.add_argument("--split", default="val")
    p.add_argument("--back-normals", default=f"{SHIPPED['image_models']}/back_normals")
    p.add_argument("--mapping", default=f"{SHIPPED['image_models']}/mapping")
    p.add_argument("--cache-root", default=str(REPO / ".cache" / "views"))
    p.add_argument("--steps", type=int, default=None,
                   help="sampler steps of a diffusion model (default: dmap.mapping.settings.SamplingSettings')")
    p.add_argument("--no-mirror", action="store_true",
                   help="run each model once, without the average with the mirrored scene (the pipeline's "
                        "default; experiment=paper turns it off)")
    p.add_argument("--title", default=None)
    p.add_argument("--out", default=None, help="JSON file for the per-view and per-category numbers")
    p.add_argument("--record-in", default=None, metavar="BUNDLE",
                   help="write the per-category numbers into BUNDLE/manifest.json's metrics (a bundle "
                        "records its validation metrics; dmap-train task=image_bundle leaves them empty)")
    args = p.parse_args()

    from dmap.mapping import conditions as C
    from dmap.mapping.checkpoint import load_image_network
    from dmap.mapping.views import ViewDataset
    from dmap.mapping.evaluate import evaluate_views
    from dmap.mapping.settings import MappingSettings, SamplingSettings
    from dmap.train.image import ImageTrainSettings, prepare_views

    s = ImageTrainSettings(cache_root=args.cache_root)
    cache = prepare_views(args.data, s, log=lambda line: print(line, file=sys.stderr))
    data = ViewDataset(cache, "mapping", split=args.split, first_view_only=True)
    back = load_image_network(args.back_normals, "back_normal_model", C.BACK_NORMAL_COND_CHANNELS,
                              C.BACK_NORMAL_TARGET_CHANNELS)
    mapping = load_image_network(args.mapping, "mapping_model", C.MAPPING_COND_CHANNELS, C.MAPPING_TARGET_CHANNELS)
    sampling = SamplingSettings() if args.steps is None else SamplingSettings(num_steps=args.steps)
    mirror = not args.no_mirror
    result = evaluate_views(data, back, mapping, MappingSettings(sampling=sampling, mirror_average=mirror), sampling,
                            mirror_average=mirror)
    title = args.title or f"Image models on the {args.split} split ({args.back_normals}, {args.mapping})"
    print(table(result, title))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"title": title, "split": args.split, "mirror_average": mirror, **result},
                                             indent=1))
    if args.record_in:
        record_metrics(Path(args.record_in), args.split, result, mirror)


PROTOCOL = ("each held-out drape at its own view, ground-truth N_F and body; the mapping model sees the "
            "back-normal model's N_B (examples/image_model_results.py)")
"""How a bundle's recorded metrics were measured."""


def record_metrics(bundle: Path, split: str, result: dict, mirror: bool = True) -> None:
    """Set ``metrics`` of ``bundle/manifest.json`` to the per-category numbers of ``result`` (rounded)."""
    path = bundle / "manifest.json"
    manifest = json.loads(path.read_text())
    how = ("; each model averaged with its prediction of the mirrored scene" if mirror else
           "; each model run once (--no-mirror)")
    manifest["metrics"] = {"split": split, "protocol": PROTOCOL + how, "num_views": result["num_views"],
                           "per_category": {c: {k: round(v, 4) for k, v in row.items() if v is not None}
                                            for c, row in result["per_category"].items()}}
    path.write_text(json.dumps(manifest, indent=2))
    print(f"recorded the {split} metrics in {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
