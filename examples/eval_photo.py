"""Accuracy of the photo network per category on held-out synthetic RGB renders (issue 21).

Run ``python examples/eval_photo.py [--split val|test] [--weights builtin://weights/photo-v1/photo_net]
[--randomised] [--onnx] [--json out.json]``. Each held-out drape is seen at its own view, as its
shaded render (the image the pipeline is given; no ground truth is passed to the network); with
``--randomised`` the renders first get the training randomisation (new backgrounds, colours, light,
blur, noise, JPEG, a small zoom, shift and flip; seeded, so the numbers repeat). ``--onnx`` measures
the network's ONNX export run by onnxruntime instead of torch. Prints the Markdown table of
``docs/photo_models.md``: garment IoU, category accuracy, N_F angular error inside the true garment
mask, 2D keypoint error and PCK@0.05 of the image size. The photo view cache is built on first use
(``dmap-train task=photo``'s).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(REPO / "data" / "synth"))
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--weights", default="builtin://weights/photo-v1/photo_net")
    p.add_argument("--cache-root", default=str(REPO / ".cache" / "views"))
    p.add_argument("--randomised", action="store_true", help="apply the training randomisation (seeded)")
    p.add_argument("--onnx", action="store_true", help="run the ONNX export with onnxruntime")
    p.add_argument("--limit", type=int, default=None, help="at most this many views, evenly spread")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", default=None, help="also write the results here")
    a = p.parse_args(argv)

    import torch

    from dmap.errors import DmapError
    from dmap.photo.data import AppearanceAugmentation, PhotoDataset
    from dmap.photo.evaluate import evaluate, format_table
    from dmap.photo.predict import PhotoPredictor
    from dmap.train.photo import PhotoTrainSettings, prepare_photo_views

    torch.set_num_threads(a.threads)
    try:
        if a.onnx:
            from dmap.photo.export import OnnxPhotoPredictor, onnx_from_photo_weights

            predictor = OnnxPhotoPredictor(onnx_from_photo_weights(a.weights), threads=a.threads)
        else:
            predictor = PhotoPredictor(a.weights)
        settings = PhotoTrainSettings(cache_root=a.cache_root, progress=False)
        settings.views.resolution = predictor.image_size  # the renders at the network's size
        cache = prepare_photo_views(a.data, settings, log=lambda line: print(line, file=sys.stderr))
        aug = AppearanceAugmentation() if a.randomised else None
        data = PhotoDataset(cache, split=a.split, first_view_only=True, augmentation=aug, seed=1234)
        results = evaluate(predictor, data, limit=a.limit)
    except DmapError as exc:
        print(f"eval_photo: error: {exc}", file=sys.stderr)
        return 1
    runtime = "onnxruntime" if a.onnx else "torch"
    title = (f"{a.split} split, {'randomised' if a.randomised else 'plain'} renders, {a.weights} ({runtime}), "
             f"{results['all']['images']} views")
    print(format_table(results, f"### {title}"))
    if a.json:
        Path(a.json).write_text(json.dumps({"title": title, **results}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
