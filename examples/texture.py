"""Texture editing on the sewing-pattern panels: the pictures of ``docs/texture.md``.

Run::

    python examples/texture.py [--out docs/images] [--run OUT/SHIRT] [--tile-run OUT/TROUSERS]

Without ``--run`` / ``--tile-run`` it reconstructs the shirt and the trousers of the test fixture
with the oracle pipeline (a few seconds, into a temporary folder); with them it uses those
``dmap-reconstruct`` run folders. It writes, each under 150 KB:

* ``texture_layout.png``: the empty panel canvas of the shirt (``dmap.apps.texture.layout``);
* ``texture_painted.png``: that canvas painted here in code (stripes every 8 cm across both panels,
  a star on the front, "dmap" on the back), and the garment textured with it, rendered front and
  back (the back as seen from behind: the word reads the right way round);
* ``texture_tiled.png``: a 10 cm plaid tile, the trousers' texture with ``tile_cm=10``, and the
  textured trousers rendered.

It prints the seconds of each step on this machine.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "fixtures" / "synth"
MAX_BYTES = 150_000


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(REPO / "docs" / "images"), help="folder of the pictures")
    p.add_argument("--run", default=None, help="a dmap-reconstruct run folder to paint (default: the fixture shirt)")
    p.add_argument("--tile-run", default=None, help="a run folder to tile (default: the fixture trousers)")
    p.add_argument("--px-per-cm", type=float, default=10.0)
    return p


def fixture_run(category: str, folder: Path) -> Path:
    """A run folder of the fixture's ``category`` sample, reconstructed by the oracle pipeline."""
    from dmap.io import load_context, write_reconstruction
    from dmap.testing import oracle_pipeline

    result = oracle_pipeline().run(load_context(FIXTURE / category / "000000.npz"))
    return write_reconstruction(result, folder / category)


def panel_masks(run, canvas) -> list[np.ndarray]:
    """``(H, W)`` bool per panel: inside its outlines on the canvas (from ``pattern.json``)."""
    import cv2

    masks = []
    for panel in run.pattern["panels"]:
        mask = np.zeros((canvas.height, canvas.width), np.uint8)
        for outline in panel["outlines"]:
            uv = np.asarray(outline["uv"], np.float64)
            px = canvas.pixels(uv, np.full(len(uv), panel["side"]))
            cv2.fillPoly(mask, [np.round(px - 0.5).astype(np.int32)], 1)
        masks.append(mask > 0)
    return masks


def paint(run, lay) -> np.ndarray:
    """The layout painted as a user might, over its guides: stripes every 8 cm (at the same height on
    both panels, so they meet at the side seams), a star on the front, a word on the back."""
    import cv2

    canvas, img = lay.canvas, lay.image.copy()
    ppc = canvas.px_per_cm
    _, cm = canvas.fabric_cm()
    band = np.floor(cm[..., 1] / 8.0).astype(int) % 2 == 0
    front, back = panel_masks(run, canvas)
    panels = front | back
    img[panels & band] = (178, 210, 236)
    img[panels & ~band] = (250, 246, 238)
    centre = [np.argwhere(m).mean(axis=0)[::-1] for m in (front, back)]  # (x, y) of each panel's middle
    r_out, r_in = 12 * ppc, 5 * ppc
    angles = np.pi / 2 + np.arange(10) * np.pi / 5
    radii = np.where(np.arange(10) % 2 == 0, r_out, r_in)
    star = np.stack([centre[0][0] + radii * np.cos(angles), centre[0][1] - radii * np.sin(angles)], 1)
    cv2.fillPoly(img, [np.round(star).astype(np.int32)], (214, 39, 40), cv2.LINE_AA)
    text, scale, thick = "dmap", 0.4 * ppc, int(0.8 * ppc)
    (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, scale, thick)
    cv2.putText(img, text, (int(centre[1][0] - w / 2), int(centre[1][1] + h / 2)), cv2.FONT_HERSHEY_DUPLEX,
                scale, (31, 119, 180), thick, cv2.LINE_AA)
    return img


def plaid(size: int = 120) -> np.ndarray:
    """A plaid tile, ``(size, size, 3)`` uint8: two crossing bands of each of two colours on cream."""
    t = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(t, t)
    img = np.full((size, size, 3), (236, 226, 200), np.float64)
    for centre, width, colour in ((0.25, 0.16, (40, 70, 120)), (0.7, 0.06, (170, 40, 40))):
        for coord in (u, v):
            img[np.abs(coord - centre) < width / 2] = 0.5 * img[np.abs(coord - centre) < width / 2] + \
                0.5 * np.array(colour)
    img[(np.abs(u - 0.02) < 0.02) | (np.abs(v - 0.02) < 0.02)] = (30, 30, 30)  # a dark line marks each 10 cm
    return img.astype(np.uint8)


def _fit(img: np.ndarray, height: int) -> np.ndarray:
    import cv2

    width = max(1, round(img.shape[1] * height / img.shape[0]))
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)


def _title(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    out = np.concatenate([np.full((26, img.shape[1], 3), 255, np.uint8), img], axis=0)
    cv2.putText(out, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def _row(images: Sequence[np.ndarray], titles: Sequence[str], height: int) -> np.ndarray:
    gap = np.full((height + 26, 8, 3), 255, np.uint8)
    parts = []
    for img, title in zip(images, titles):
        parts += [_title(_fit(img, height), title), gap]
    return np.concatenate(parts[:-1], axis=1)


def save(path: Path, rgb: np.ndarray) -> int:
    """Write ``rgb`` as PNG, shrinking it until the file is under :data:`MAX_BYTES`; returns its size."""
    import cv2

    img = rgb
    while True:
        ok, data = cv2.imencode(".png", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if not ok:
            raise OSError(f"cannot encode {path}")
        if len(data) < MAX_BYTES or img.shape[1] < 300:
            path.write_bytes(data.tobytes())
            return len(data)
        img = _fit(img, int(img.shape[0] * 0.85))


def main(argv: Sequence[str] | None = None) -> dict:
    from dmap.apps import texture

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = texture.CanvasSettings(px_per_cm=args.px_per_cm)
    times: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        shirt = Path(args.run) if args.run else fixture_run("shirt", Path(tmp))
        trousers = Path(args.tile_run) if args.tile_run else fixture_run("trousers", Path(tmp))
        times["reconstruct (fixture, oracle)"] = time.perf_counter() - t

        t = time.perf_counter()
        lay = texture.layout(shirt, settings)
        times["layout"] = time.perf_counter() - t
        painted = paint(texture.load_run(shirt), lay)
        t = time.perf_counter()
        textured = texture.apply(shirt, image=painted, settings=settings)
        times["apply (image)"] = time.perf_counter() - t
        t = time.perf_counter()
        texture.write_textured(textured, Path(tmp) / "shirt_textured")
        times["write OBJ+MTL+PNG+GLB"] = time.perf_counter() - t
        t = time.perf_counter()
        views = texture.render_preview(textured, size=360)
        times["render front+back"] = time.perf_counter() - t

        t = time.perf_counter()
        tiled = texture.apply(trousers, tile=plaid(), tile_cm=10.0, settings=settings)
        times["apply (tile)"] = time.perf_counter() - t
        tiled_views = texture.render_preview(tiled, size=360)
        tiled_layout = texture.layout(trousers, settings)

    sizes = {}
    c = lay.canvas
    sizes["texture_layout.png"] = save(out / "texture_layout.png", _fit(lay.image, min(lay.image.shape[0], 420)))
    sizes["texture_painted.png"] = save(out / "texture_painted.png", _row(
        [painted, views], [f"painted canvas ({c.width} x {c.height} px, {c.px_per_cm:g} px/cm)",
                           "textured shirt: front | back (seen from behind)"], 300))
    outline = np.where(np.all(tiled_layout.image == 255, axis=-1, keepdims=True), 255, 0).astype(np.uint8)
    tiled_texture = np.where(outline == 255, (0.55 * tiled.texture + 0.45 * 255).astype(np.uint8), tiled.texture)
    sizes["texture_tiled.png"] = save(out / "texture_tiled.png", _row(
        [plaid(), tiled_texture, tiled_views],
        ["tile = 10 cm", "trousers' texture, tile_cm=10 (panels bright)", "textured trousers: front | back"], 260))
    for name, seconds in times.items():
        print(f"{name:32s} {seconds:6.2f} s")
    for name, size in sizes.items():
        print(f"wrote {out / name} ({size / 1000:.0f} KB)")
    return {"seconds": times, "bytes": sizes}


if __name__ == "__main__":
    main(sys.argv[1:])
