"""Draw a contact sheet of synthetic samples: one row per sample, one column per render.

Run ``python examples/contact_sheet.py <dataset folder> docs/images/contact_sheet.png [--per-category 1]``.
Columns: shaded RGB, front normals N_F, back normals N_B, front pattern coordinates C_F (u red,
v green, side blue), back C_B, body part segmentation S_F, body depth D_F^b, garment depth D_F^g,
the ground-truth UV position maps (front | back panel).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from dmap.synth.dataset import RenderSettings, SyntheticDataset

COLUMNS = ["rgb", "N_F", "N_B", "C_F", "C_B", "S_F", "D_F^b", "D_F^g", "U (front | back)"]


def _rgb(a: np.ndarray) -> np.ndarray:
    return (np.clip(a.transpose(1, 2, 0), 0, 1) * 255).astype(np.uint8)


def _normals(n: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = (n * 0.5 + 0.5) * mask
    return _rgb(out + (1 - mask) * 1.0)


def _coords(c: np.ndarray, mask: np.ndarray) -> np.ndarray:
    u, v, side = (c[0] + 1) / 2, (c[1] + 1) / 2, (c[2] > 0).astype(np.float32)
    return _rgb(np.stack([u, v, side]) * mask + (1 - mask))


def _depth(d: np.ndarray, mask: np.ndarray) -> np.ndarray:
    if mask.any():
        lo, hi = d[mask].min(), d[mask].max()
        d = np.where(mask, (d - lo) / max(hi - lo, 1e-6), 1.0)
    g = (np.clip(d, 0, 1) * 255).astype(np.uint8)
    return np.stack([g] * 3, axis=-1)


def _parts(p: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(3)
    lut = rng.integers(40, 230, (32, 3)).astype(np.uint8)
    lut[0] = 255
    return lut[p % 32]


def _uv(uv: np.ndarray, mask: np.ndarray) -> np.ndarray:
    panels = []
    for i in range(2):
        m = mask[i]
        x = uv[i].copy()
        if m.any():
            lo = x[:, m].min(axis=1)[:, None, None]
            hi = x[:, m].max(axis=1)[:, None, None]
            x = (x - lo) / np.maximum(hi - lo, 1e-6)
        panels.append(_rgb(np.where(m[None], x, 1.0)))
    return np.concatenate(panels, axis=1)


def tiles(sample) -> list[np.ndarray]:
    r = sample.renders
    mf, mb = r["garment_mask_front"].astype(np.float32), r["garment_mask_back"].astype(np.float32)
    uv, mask = sample.uv_map(64)
    return [
        _rgb(r["rgb"]), _normals(r["normals_front"], mf), _normals(r["normals_back"], mb),
        _coords(r["coords_front"], mf), _coords(r["coords_back"], mb), _parts(r["body_parts_front"]),
        _depth(r["body_depth_front"], r["body_parts_front"] > 0), _depth(r["garment_depth_front"], mf > 0),
        _uv(uv, mask),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("output")
    parser.add_argument("--per-category", type=int, default=1)
    parser.add_argument("--size", type=int, default=128)
    args = parser.parse_args()
    ds = SyntheticDataset(args.dataset, render_settings=RenderSettings(resolution=args.size))
    chosen, seen = [], {}
    for i, (cat, _, _) in enumerate(ds.items):
        if seen.get(cat, 0) < args.per_category:
            chosen.append(i)
            seen[cat] = seen.get(cat, 0) + 1
    S, pad, head = args.size, 4, 18
    widths = [S] * (len(COLUMNS) - 1) + [S * 2]
    W = sum(widths) + pad * (len(widths) + 1) + 90
    H = head + len(chosen) * (S + pad) + pad
    sheet = Image.new("RGB", (W, H), "white")
    draw = ImageDraw.Draw(sheet)
    x = 90 + pad
    for name, w in zip(COLUMNS, widths):
        draw.text((x + 2, 3), name, fill="black")
        x += w + pad
    for row, i in enumerate(chosen):
        sample = ds[i]
        y = head + row * (S + pad)
        draw.text((4, y + S // 2 - 6), f"{sample.category}\n#{sample.index}", fill="black")
        x = 90 + pad
        for tile, w in zip(tiles(sample), widths):
            im = Image.fromarray(tile).resize((w, S), Image.NEAREST)
            sheet.paste(im, (x, y))
            x += w + pad
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    sheet.save(args.output)
    print(f"wrote {args.output} ({len(chosen)} samples)")


if __name__ == "__main__":
    main()
