"""Milliseconds per pass of the photo network (torch, one thread) on this machine.

Run ``python benchmarks/photo_network.py [WEIGHTS]``: the network alone on a 128 x 128 input, one
framed pass on a 512 x 512 photo (crop, network, map back), and the segmenter's two passes (whole
photo, then the garment framed). A synthetic shirt render scaled to 512 px stands in for the photo.
The figures of ``docs/photo_models.md`` ("Time") come from it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]


def _ms(fn, repeats: int) -> float:
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return 1000 * (time.perf_counter() - t) / repeats


def main(argv: list[str]) -> None:
    from dmap.photo.predict import PhotoPredictor, garment_box, predict_framed, predict_image
    from dmap.synth.dataset import load_sample

    torch.set_num_threads(1)
    sample = load_sample(REPO / "data" / "synth" / "shirt" / "000003.npz")
    image = cv2.resize(sample.renders["rgb"].transpose(1, 2, 0), (512, 512)).transpose(2, 0, 1).copy()
    predictor = PhotoPredictor(argv[0] if argv else "builtin://weights/photo-v1/photo_net")
    box = garment_box(predict_image(predictor, image).garment_mask)  # also warms up
    x = np.random.default_rng(0).random((1, 3, 128, 128), dtype=np.float32)

    def fresh(fn):  # the predictor remembers its last inputs; time real passes
        return lambda: (predictor._recent.clear(), fn())

    n = 10
    net = _ms(fresh(lambda: predictor.predict_batch(x)), n)
    framed = _ms(fresh(lambda: predict_framed(predictor, image, box)), n)
    segmenter = _ms(fresh(lambda: predict_image(predictor, image)), n)
    print(f"torch, 1 thread: network alone {net:.0f} ms; one framed pass on a 512 px photo {framed:.0f} ms; "
          f"segmenter with refinement (two passes) {segmenter:.0f} ms")


if __name__ == "__main__":
    main(sys.argv[1:])
