"""Seconds per photo of the front end: segmentation, framing, front normals and the anny body fit.

Run::

    python benchmarks/frontend.py [--per-category 2] [--side 512] [--threads 1] [--astronaut] [--json out.json]

The front end is every stage of ``dmap-reconstruct`` before the back normals: the shipped
estimators of ``experiment=from_rgb framer=person_box`` (the photo network's mask, category and
N_F, its keypoints and the keypoint fit of anny). The photos are RGB renders of validation drapes
of ``data/synth`` (the first ``--per-category`` of each category), resized to ``--side`` pixels
and written as PNG files, so each run goes through the photo loader as a user's file does; no
ground truth reaches the stages. ``--astronaut`` adds scikit-image's astronaut photograph with the
configuration of ``docs/photo.md`` (GrabCut boxes, hand-marked keypoints). One untimed photo first
loads the models (the astronaut's: a synthetic photo, so that its one timed run
is a fresh pass of the network). Prints seconds per stage (median, max) and the front end's total; record the
results in ``docs/benchmarks.md`` with the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FRONT_END = ("segmenter", "framer", "normal_estimator", "body_estimator")
ASTRONAUT = ["segmenter=grabcut", "segmenter.box=[10,185,370,512]", "segmenter.person_box=[5,20,370,512]",
             "segmenter.category=shirt", "body_estimator.keypoints.source=file",
             f"body_estimator.keypoints.file={REPO / 'examples' / 'astronaut_keypoints.json'}"]


def front_end(pipeline, ctx) -> dict[str, float]:
    """Seconds per front-end stage of ``pipeline`` on ``ctx`` (``Pipeline.front_end``, timed as ``run`` times it)."""
    from dmap.pipeline import stage_timer

    seconds: dict[str, float] = {}
    pipeline.front_end(ctx, stage_timer(seconds, None))
    seconds["total"] = sum(seconds[s] for s in FRONT_END)
    return seconds


def photos(folder: Path, per_category: int, side: int) -> list[Path]:
    """Validation renders of data/synth as PNG photos of ``side`` pixels."""
    import cv2
    import numpy as np

    from dmap.evaluate import choose_samples

    out = []
    for s in choose_samples(REPO / "data" / "synth", "val", per_category):
        rgb = np.moveaxis(np.asarray(s.renders["rgb"], np.float32), 0, -1)
        big = cv2.resize(rgb, (side, side), interpolation=cv2.INTER_CUBIC)
        path = folder / f"{s.category}_{s.index:06d}.png"
        cv2.imwrite(str(path), (np.clip(big, 0, 1) * 255).astype(np.uint8)[..., ::-1])
        out.append(path)
    return out


def measure(overrides: list[str], files: list[Path], threads: int, warm: Path | None = None) -> dict:
    import torch

    torch.set_num_threads(threads)
    from dmap.cli.config import compose, store_configs
    from dmap.io import load_context
    from dmap.pipeline import Pipeline

    registry = store_configs()
    cfg = compose("reconstruct", ["experiment=from_rgb", "framer=person_box", *overrides], registry)
    pipeline = Pipeline.from_config(cfg, registry)
    # loads the models; a photo of its own, since the photo network reuses its last pass on the same image
    front_end(pipeline, load_context(str(warm or files[0]), registry))
    runs = [front_end(pipeline, load_context(str(f), registry)) for f in files]
    return {k: {"median": statistics.median(r[k] for r in runs), "max": max(r[k] for r in runs)}
            for k in (*FRONT_END, "total")} | {"photos": len(runs)}


def _print(name: str, result: dict) -> None:
    cells = ", ".join(f"{k} {v['median']:.2f} (max {v['max']:.2f})" for k, v in result.items() if k != "photos")
    print(f"{name}, {result['photos']} photos, seconds (median, max): {cells}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--per-category", type=int, default=2)
    p.add_argument("--side", type=int, default=512)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--astronaut", action="store_true", help="also the astronaut photograph (needs scikit-image)")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        files = photos(Path(tmp), args.per_category, args.side)
        results["synthetic renders"] = measure([], files, args.threads)
        _print("synthetic renders", results["synthetic renders"])
        if args.astronaut:
            import cv2
            import skimage.data

            path = Path(tmp) / "astronaut.png"
            cv2.imwrite(str(path), skimage.data.astronaut()[..., ::-1])
            results["astronaut"] = measure(ASTRONAUT, [path], args.threads, warm=files[0])
            _print("astronaut", results["astronaut"])
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
