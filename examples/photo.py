"""The photo front end on a real photograph, and the body fit measured on synthetic samples.

    python examples/photo.py astronaut              # docs/images/photo_astronaut.png
    python examples/photo.py astronaut --full --out DIR   # and the whole reconstruction into DIR
    python examples/photo.py body-fit --per-category 8   # the table of docs/photo.md

``astronaut`` needs scikit-image (its sample data ships the photo: ``pip install scikit-image``).
It segments the suit and the person with GrabCut from hand-drawn boxes, frames the suit into the
networks' frame, fits anny to the keypoints of ``examples/astronaut_keypoints.json`` (marked by
hand on that photo) and the person silhouette, and draws the fitted body over the photo.
``--full`` then runs ``dmap-reconstruct`` on the photo with those boxes and keypoints
(``experiment=from_rgb``: the photo network's N_F, the keypoint fit, the shipped networks, the prior
and the refinement) into ``--out`` and copies its overlay and summary into ``docs/images``.

``body-fit`` fits the bodies of the validation split of ``data/synth`` from keypoints projected
from the true body (with ``--noise`` pixels of Gaussian noise) and the true person silhouette,
and prints the root-aligned vertex errors per category (``dmap.frontend.evaluate``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
KEYPOINTS = REPO / "examples" / "astronaut_keypoints.json"
GARMENT_BOX = [10, 185, 370, 512]
"""Around the orange suit (the garment: a shirt), in the photo's pixels."""
PERSON_BOX = [5, 20, 370, 512]
"""Around the whole person (hair to the bottom edge), without the helmet she holds."""


def astronaut_photo():
    """The photo as dmap's input (``PhotoInput``), through the same checks as a photo file."""
    try:
        import skimage.data
    except ImportError:
        sys.exit("examples/photo.py astronaut needs scikit-image (pip install scikit-image), whose sample data "
                 "holds the photo")
    from dmap.frontend.images import image_from_array
    from dmap.frontend.types import PhotoInput

    loaded = image_from_array(skimage.data.astronaut(), "astronaut")
    return PhotoInput(image=loaded.image, name="astronaut", original_size=loaded.original_size, scale=loaded.scale)


def _tile(rgb: np.ndarray, side: int = 256) -> np.ndarray:
    import cv2

    img = np.asarray(rgb)
    if img.dtype != np.uint8:
        img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
    return cv2.resize(np.ascontiguousarray(img), (side, side), interpolation=cv2.INTER_AREA)


def astronaut(args: argparse.Namespace) -> None:
    import cv2

    from dmap.frontend.overlay import BODY_RGB, mesh_overlay
    from dmap.registry import default_registry
    from dmap.types import RunContext
    from dmap_plugins.photo import GrabCutSegmenterConfig, KeypointFitConfig, PersonBoxFramerConfig

    photo = astronaut_photo()
    ctx = RunContext(photo)
    registry = default_registry()
    stages = {
        "segmenter": GrabCutSegmenterConfig(box=GARMENT_BOX, person_box=PERSON_BOX, category="shirt"),
        "framer": PersonBoxFramerConfig(),
        "body_estimator": KeypointFitConfig(keypoints={"source": "file", "file": str(KEYPOINTS)}),
    }
    built = {stage: registry.create(stage, registry.config(stage, cfg)) for stage, cfg in stages.items()}
    times = {}
    t0 = time.perf_counter()
    seg = built["segmenter"].segment(photo, ctx)
    times["segmenter"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    framing = built["framer"].frame(photo, seg, ctx)
    times["framer"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    body = built["body_estimator"].estimate(framing.input, framing.segmentation, ctx)
    times["body_estimator"] = time.perf_counter() - t0
    print("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in times.items()))

    # tile 1: the masks and the keypoints on the photo
    from dmap.frontend.keypoints import read_keypoints

    base = (np.moveaxis(photo.image, 0, -1) * 255).astype(np.uint8).copy()
    masks = base.copy()
    garment, person = seg.garment_mask, seg.person_mask
    masks[garment] = (0.5 * masks[garment] + [0, 0, 127]).astype(np.uint8)
    rest = person & ~garment
    masks[rest] = (0.5 * masks[rest] + [127, 0, 0]).astype(np.uint8)
    for x, y, c in read_keypoints(KEYPOINTS, photo.size):
        if c > 0:
            cv2.circle(masks, (int(round(x)), int(round(y))), 5, (255, 255, 0), -1)
    # tile 2: the fitted body over the photo, the suit outlined
    over = mesh_overlay(photo.image, body.camera, framing.to_source, [(body.vertices, body.faces, BODY_RGB)],
                        outline=garment)
    # tile 3: the framed image with S_F (the body's parts) over it
    framed = np.moveaxis(framing.input.image, 0, -1).copy()
    parts = body.part_seg_front
    hue = (parts * 12 % 180).astype(np.uint8)
    colours = cv2.cvtColor(np.stack([hue, np.full_like(hue, 200), np.full_like(hue, 255)], -1), cv2.COLOR_HSV2RGB)
    framed = np.where(parts[..., None] > 0, 0.5 * framed + 0.5 * colours / 255.0, framed)
    sheet = np.concatenate([_tile(masks), _tile(over), _tile(framed)], axis=1)
    out = REPO / "docs" / "images" / "photo_astronaut.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), sheet[..., ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out.relative_to(REPO)}; framed {framing.input.size} from a {framing.to_source[0, 0] * 128:.0f}-pixel "
          f"window; body fit {body.camera.extent:.2f} m across the frame")
    if args.full:
        full(args.out)


def reconstruct_command(photo_file: str, out: str) -> list[str]:
    """The dmap-reconstruct command line of the astronaut's whole reconstruction."""
    return ["dmap-reconstruct", f"input={photo_file}", "experiment=from_rgb", "framer=person_box", "segmenter=grabcut",
            f"segmenter.box=[{','.join(map(str, GARMENT_BOX))}]", f"segmenter.person_box=[{','.join(map(str, PERSON_BOX))}]",
            "segmenter.category=shirt", "body_estimator.keypoints.source=file",
            f"body_estimator.keypoints.file={KEYPOINTS}", f"output_dir={out}", "overwrite=true"]


def full(out: str) -> None:
    """The whole reconstruction by dmap-reconstruct (GrabCut, the photo network's N_F, the keypoint fit,
    the shipped networks, the prior and the refinement), then its overlay and summary into docs/images."""
    import subprocess
    import tempfile

    import cv2
    import skimage.data

    with tempfile.TemporaryDirectory() as tmp:
        photo_file = str(Path(tmp) / "astronaut.png")
        cv2.imwrite(photo_file, skimage.data.astronaut()[..., ::-1])
        command = reconstruct_command(photo_file, out)
        print(" ".join(command))
        subprocess.run([str(Path(sys.executable).parent / "dmap-reconstruct"), *command[1:]], check=True)
    for name, target in (("overlay.png", "photo_astronaut_reconstruction.jpg"), ("summary.png", "photo_astronaut_summary.jpg")):
        image = cv2.imread(str(Path(out) / name))
        cv2.imwrite(str(REPO / "docs" / "images" / target), image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    print(f"wrote {out}, docs/images/photo_astronaut_reconstruction.jpg and photo_astronaut_summary.jpg")


def body_fit(args: argparse.Namespace) -> None:
    import torch

    from dmap.frontend.evaluate import measure_body_fit
    from dmap.frontend.settings import KeypointFitSettings
    from dmap.synth.dataset import SyntheticDataset
    from dmap.types import CATEGORIES

    torch.set_num_threads(args.threads)
    settings = KeypointFitSettings(iterations=args.iterations)
    rows = []
    for category in CATEGORIES:
        data = SyntheticDataset(args.data, [category], split=args.split)
        picks = np.linspace(0, len(data) - 1, min(args.per_category, len(data))).round().astype(int)
        cases = measure_body_fit((data[int(i)] for i in picks), settings, args.noise, args.in_frame,
                                 log=lambda c: print(f"  {c}", flush=True), estimated=args.estimated,
                                 min_keypoints=2 if args.estimated else 4)
        rows.append((category, cases))
    given = ("the photo network's keypoints and masks" if args.estimated else
             f"{args.noise:g} px keypoint noise, " + ("keypoints inside the image only" if args.in_frame else "all 23 keypoints"))
    print(f"\n{args.split} split of {args.data}, {given}, {args.iterations} iterations")
    print("| category | samples | A-pose start (cm) | fit (cm) | start, size aligned (cm) | fit, size aligned (cm) "
          "| fit better | s / body |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    every = [c for _, cases in rows for c in cases]
    for name, cases in [*rows, ("all", every)]:
        mean = lambda key: float(np.mean([getattr(c, key) for c in cases]))  # noqa: E731
        better = sum(c.fit_cm < c.rest_cm for c in cases)
        print(f"| {name} | {len(cases)} | {mean('rest_cm'):.1f} | {mean('fit_cm'):.1f} | {mean('rest_scaled_cm'):.1f} "
              f"| {mean('fit_scaled_cm'):.1f} | {better}/{len(cases)} | {mean('seconds'):.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    a = sub.add_parser("astronaut", help="the front end on scikit-image's astronaut photo")
    a.add_argument("--full", action="store_true", help="also run the whole reconstruction (dmap-reconstruct)")
    a.add_argument("--out", default="astronaut_run", help="the reconstruction's run folder (with --full)")
    a.set_defaults(run=astronaut)
    b = sub.add_parser("body-fit", help="the body fit on synthetic samples")
    b.add_argument("--data", default=str(REPO / "data" / "synth"))
    b.add_argument("--split", default="val")
    b.add_argument("--per-category", type=int, default=8)
    b.add_argument("--noise", type=float, default=1.0, help="pixels of keypoint noise (128-pixel images)")
    b.add_argument("--iterations", type=int, default=120)
    b.add_argument("--in-frame", action="store_true", help="only the keypoints inside the image are known")
    b.add_argument("--estimated", action="store_true",
                   help="keypoints and masks from the photo network on the RGB render (experiment=from_rgb's)")
    b.add_argument("--threads", type=int, default=1)
    b.set_defaults(run=body_fit)
    args = parser.parse_args()
    args.run(args)


if __name__ == "__main__":
    main()
