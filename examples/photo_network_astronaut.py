"""The photo network alone on scikit-image's astronaut photograph (needs the ``examples`` extra).

Run ``python examples/photo_network_astronaut.py OUT.jpg [WEIGHTS]``: prints the predicted category
with its probabilities, the garment and person pixel counts and how many keypoints pass the
confidence threshold, and writes the figure of ``docs/photo_models.md`` (left: garment blue, the
rest of the person red, keypoints yellow; right: N_F inside the person).
"""

from __future__ import annotations

import sys

import cv2
import numpy as np
import torch


def main(argv: list[str]) -> None:
    from skimage import data

    from dmap.photo.predict import PhotoPredictor, predict_image

    torch.set_num_threads(1)
    out = argv[0]
    image = data.astronaut().astype(np.float32).transpose(2, 0, 1) / 255.0
    r = predict_image(PhotoPredictor(argv[1] if len(argv) > 1 else "builtin://weights/photo-v1/photo_net"), image)
    print("category", r.category, np.round(r.category_probs, 3), "garment px", int(r.garment_mask.sum()),
          "person px", int(r.person_mask.sum()))
    print("keypoints conf>0.3:", int((r.keypoints[:, 2] > 0.3).sum()))
    vis = (image.transpose(1, 2, 0) * 255).astype(np.uint8)
    rest = r.person_mask & ~r.garment_mask
    vis[r.garment_mask] = (0.5 * vis[r.garment_mask] + [0, 0, 127]).astype(np.uint8)
    vis[rest] = (0.5 * vis[rest] + [127, 0, 0]).astype(np.uint8)
    for x, y, c in r.keypoints:
        if c > 0.3:
            cv2.circle(vis, (int(x), int(y)), 4, (255, 255, 0), -1)
    normals = ((r.normals.transpose(1, 2, 0) * 0.5 + 0.5) * 255 * r.person_mask[..., None]).astype(np.uint8)
    cv2.imwrite(out, np.concatenate([vis, normals], 1)[:, :, ::-1])


if __name__ == "__main__":
    main(sys.argv[1:])
