"""Draw the completion figure: front-view-only U~ completed by nearest-neighbour fill and by DISP.

Run::

    python examples/completion_figure.py --data data/synth --weights plugins/assets/weights/disp-v4 \\
        --out docs/images/completion.png [--per-category 1] [--split test]

For each chosen sample the estimator stages are ground-truth oracles and the partial UV map U~,
M~ is back-projected from the FRONT view only (``PipelineSettings(use_back_view=False)``: the back
half of the observations removed). U~ is then completed by (a) ``nearest_fill`` (in the true panel
mask) and (b) the ``disp`` prior (ISP latent fit, guided diffusion). One row per sample, columns:

1. the ground-truth UV map U (front | back panel; x, y, z as red, green, blue, scaled to the
   ground-truth garment's bounding box, the same scale in every column of the row),
2. the partial map U~ (front view only),
3. U^ of the nearest-neighbour fill,
4. U^ of DISP,
5. and 6. the back view (mirrored, as in ``docs/conventions.md``) of each completed garment,
   coloured by the distance of every vertex to the ground-truth surface (heat map, 0 to the
   row's scale in the label).

Each row's label gives the Chamfer distance (cm, ``dmap.metrics.chamfer_distance_cm``) of both
completions. The numbers are also written to a JSON file next to the PNG (same stem).
PIL only; the heat maps are ray cast with ``dmap.render.raycast.RayCaster``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from dmap.evaluate import choose_samples

REPO = Path(__file__).resolve().parents[1]
COLUMNS = ("ground truth U (front | back)", "partial U~ (front view only)", "nearest fill U^",
           "DISP U^", "nearest fill: error, back", "DISP: error, back")
BACKGROUND = (255, 255, 255)
EMPTY = (225, 225, 225)
# A viridis-like colour map: anchors at 0, 0.25, 0.5, 0.75, 1.
_CMAP = np.array([(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)], np.float64)


def colormap(x: np.ndarray) -> np.ndarray:
    """Map values in [0, 1] to uint8 RGB (``(..., 3)``) with a viridis-like ramp."""
    t = np.clip(np.asarray(x, np.float64), 0.0, 1.0) * (len(_CMAP) - 1)
    i = np.minimum(np.floor(t).astype(int), len(_CMAP) - 2)
    f = (t - i)[..., None]
    return np.round(_CMAP[i] * (1 - f) + _CMAP[i + 1] * f).astype(np.uint8)


def uv_image(uv: np.ndarray, mask: np.ndarray, lo: np.ndarray, hi: np.ndarray, cell: int) -> np.ndarray:
    """``(R*cell, 2*R*cell + gap, 3)`` uint8: front | back panel, positions as colours."""
    R = mask.shape[-1]
    panels = []
    for p in range(2):
        x = (np.asarray(uv[p], np.float64) - lo[:, None, None]) / np.maximum(hi - lo, 1e-6)[:, None, None]
        rgb = np.round(np.clip(x, 0, 1).transpose(1, 2, 0) * 255).astype(np.uint8)
        rgb[~np.asarray(mask[p], bool)] = EMPTY
        panels.append(np.kron(rgb, np.ones((cell, cell, 1), np.uint8)))
    gap = np.full((R * cell, 2, 3), 255, np.uint8)
    return np.concatenate([panels[0], gap, panels[1]], axis=1)


def vertex_errors_m(vertices: np.ndarray, gt_vertices: np.ndarray, gt_faces: np.ndarray,
                    num_samples: int = 20_000) -> np.ndarray:
    """Distance (m) of every vertex to the ground-truth surface (dense area samples)."""
    from scipy.spatial import cKDTree

    from dmap.metrics import sample_surface

    pts, _ = sample_surface(gt_vertices, gt_faces, num_samples, seed=0)
    pts = np.concatenate([pts, np.asarray(gt_vertices, np.float64)])
    d, _ = cKDTree(pts).query(np.asarray(vertices, np.float64), k=1)
    return d


def error_heat_map(camera, vertices: np.ndarray, faces: np.ndarray, errors: np.ndarray, vmax: float,
                   view: str = "back") -> np.ndarray:
    """``(H, W, 3)`` uint8: the mesh seen from ``view``, coloured by per-vertex ``errors / vmax``.

    The error is interpolated in the hit triangle and dimmed by ``|cos|`` of the face normal and
    the ray, so the shape stays readable. Background is white.
    """
    from dmap.render.raycast import RayCaster

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    H, W = camera.height, camera.width
    origins, dirs = camera.pixel_rays(view)
    hits = RayCaster(v, f).cast(origins, dirs)
    out = np.full((H * W, 3), BACKGROUND, np.uint8)
    if hits.hit.any():
        face = hits.face[hits.hit]
        e = (hits.barycentric[hits.hit] * np.asarray(errors, np.float64)[f[face]]).sum(1)
        tri = v[f[face]]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        lit = 0.45 + 0.55 * np.abs((n * dirs[hits.hit]).sum(1))
        out[hits.hit] = np.round(colormap(e / max(vmax, 1e-9)) * lit[:, None]).astype(np.uint8)
    return out.reshape(H, W, 3)


def colour_bar(height: int, width: int = 14) -> np.ndarray:
    ramp = colormap(np.linspace(1, 0, height))[:, None, :]
    return np.repeat(ramp, width, axis=1)


# --------------------------------------------------------------------------------- pipeline


def front_only_pipeline(resolution: int, registry=None):
    """Oracle estimators, ``nearest_fill`` prior, no refinement, U~ from the front view only."""
    from dmap.pipeline import PipelineSettings
    from dmap.testing import oracle_pipeline

    return oracle_pipeline(PipelineSettings(uv_resolution=resolution, use_back_view=False), registry,
                           garment_prior="nearest_fill")


def disp_prior(config, registry=None):
    """The ``disp`` garment prior built from the registry with ``config`` (its ``DISPConfig``)."""
    from dmap.registry import default_registry

    return (registry or default_registry()).create("garment_prior", config)


# ------------------------------------------------------------------------------------- main
def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def build_parser() -> argparse.ArgumentParser:
    from dmap_plugins.assets import DEFAULT_WEIGHTS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(REPO / "data" / "synth"), help="dataset folder (dmap-synth)")
    p.add_argument("--weights", default=DEFAULT_WEIGHTS,
                   help="DISP weight bundle (folder or builtin://weights/<name>)")
    p.add_argument("--out", default=str(REPO / "docs" / "images" / "completion.png"))
    p.add_argument("--per-category", type=int, default=1)
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--categories", nargs="*", default=None)
    p.add_argument("--steps", type=int, default=None, help="DISP sampler steps (default: sampler.num_steps's)")
    p.add_argument("--sampler", default="ddim", choices=["ddim", "ddpm"])
    p.add_argument("--guidance", default=None, choices=["exact", "jacobian_free"],
                   help="DISP guidance mode (default: guidance.mode's)")
    p.add_argument("--iterations", type=int, default=None,
                   help="DISP latent-fit iterations (default: latent_fit.iterations's)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="any other DISPConfig setting, e.g. --set start.kind=nearest_fill (repeatable)")
    p.add_argument("--grid-resolution", type=int, default=None,
                   help="DISP rest-mesh grid (default: grid_resolution's; the figure in docs/ was made with 64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    p.add_argument("--cell", type=int, default=0, help="pixels per UV cell (0: about 128 px per panel)")
    p.add_argument("--max-error-cm", type=float, default=0.0,
                   help="top of the heat-map scale (0: per row, the 95th percentile of both errors)")
    return p


def _settings(config) -> dict:
    """The prior's settings as a JSON-ready dict (nested settings as dicts, choices as their values)."""
    from dmap._settings import settings_dict

    return settings_dict(config)


def main(argv: Sequence[str] | None = None) -> dict:
    """Make the figure; returns the JSON payload (also written next to the PNG)."""
    from PIL import Image, ImageDraw

    from dmap.metrics import chamfer_distance_cm

    args = build_parser().parse_args(argv)
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    from dataclasses import replace

    from dmap.evaluate import apply_settings
    from dmap.registry import default_registry

    config_class = default_registry().get("garment_prior", "disp").config_class
    d = config_class()
    args.iterations = d.latent_fit.iterations if args.iterations is None else args.iterations
    args.steps = d.sampler.num_steps if args.steps is None else args.steps
    args.guidance = d.guidance.mode.value if args.guidance is None else args.guidance
    args.grid_resolution = d.grid_resolution if args.grid_resolution is None else args.grid_resolution
    config = replace(d, name="disp", weights=str(args.weights), grid_resolution=args.grid_resolution,
                     latent_fit=replace(d.latent_fit, iterations=args.iterations),
                     sampler=replace(d.sampler, kind=args.sampler, num_steps=args.steps),
                     guidance=replace(d.guidance, mode=args.guidance), seed=args.seed, device=args.device,
                     threads=args.threads)
    prior = disp_prior(apply_settings(config, args.settings))
    R = prior.weights.resolution
    samples = [s for s in choose_samples(args.data, args.split, args.per_category, args.categories)
               if s.category in prior.weights.categories]
    if not samples:
        from dmap.errors import InputError

        raise InputError(f"the DISP weights cover {', '.join(prior.weights.categories)}, none of the chosen samples")
    pipeline = front_only_pipeline(R)
    cell = args.cell or max(1, round(128 / R))
    P = R * cell  # panel size in pixels

    rows, records = [], []
    for sample in samples:
        t0 = time.perf_counter()
        name = f"{sample.category}/{sample.index:06d}"
        gt_v = sample.garment_vertices
        gt_f = np.asarray(sample.garment.mesh_faces, np.int64)
        gt_uv, gt_mask = sample.uv_map(R)
        run = sample.to_context()
        recon = pipeline.run(run)  # front-only U~ completed by nearest_fill
        partial = recon.observations.partial_uv
        nearest = recon.prior.posed
        completed = prior.fit(recon.observations, run)
        disp = completed.posed
        entry = {"category": sample.category, "index": sample.index, "uv_resolution": R,
                 "observed_cells": int(np.asarray(partial.mask).sum()), "panel_cells": int(gt_mask.sum())}
        errs = {}
        for key, posed in (("nearest_fill", nearest), ("disp", disp)):
            v = np.asarray(posed.mesh.vertices, np.float64)
            f = np.asarray(posed.mesh.mesh_faces, np.int64)
            errs[key] = (v, f, vertex_errors_m(v, gt_v, gt_f))
            entry[key] = {"chamfer_cm": chamfer_distance_cm((v, f), (gt_v, gt_f)),
                          "vertex_error_mean_cm": float(100 * errs[key][2].mean()),
                          "vertex_error_p95_cm": float(100 * np.quantile(errs[key][2], 0.95)),
                          "vertices": int(len(v))}
        entry["disp_timings_s"] = {k: float(t) for k, t in completed.diagnostics["timings"].items()}
        vmax_cm = args.max_error_cm or max(0.1, max(100 * np.quantile(e[2], 0.95) for e in errs.values()))
        entry["heat_map_max_cm"] = float(vmax_cm)

        valid = np.concatenate([gt_uv[p][:, gt_mask[p]] for p in range(2)], axis=1)
        lo, hi = valid.min(1), valid.max(1)
        pad = 0.05 * (hi - lo)
        lo, hi = lo - pad, hi + pad
        tiles = [uv_image(gt_uv, gt_mask, lo, hi, cell),
                 uv_image(np.asarray(partial.positions), np.asarray(partial.mask), lo, hi, cell),
                 uv_image(np.asarray(nearest.uv_map), np.asarray(nearest.uv_mask), lo, hi, cell),
                 uv_image(np.asarray(disp.uv_map), np.asarray(disp.uv_mask), lo, hi, cell)]
        for key in ("nearest_fill", "disp"):
            v, f, e = errs[key]
            img = error_heat_map(sample.camera, v, f, e, vmax_cm / 100.0)
            tiles.append(np.asarray(Image.fromarray(img).resize((P, P), Image.BILINEAR)))
        tiles.append(colour_bar(P))
        label = (f"{name}   |M~| {entry['observed_cells']} cells, |M| {entry['panel_cells']}   "
                 f"CD nearest fill {entry['nearest_fill']['chamfer_cm']:.2f} cm   "
                 f"CD DISP {entry['disp']['chamfer_cm']:.2f} cm   heat map 0-{vmax_cm:.1f} cm")
        rows.append((label, tiles))
        records.append(entry)
        log(f"{name}: CD nearest {entry['nearest_fill']['chamfer_cm']:.3f} cm, "
            f"DISP {entry['disp']['chamfer_cm']:.3f} cm ({time.perf_counter() - t0:.1f} s)")

    # ---- compose
    gap, label_h, header_h, margin = 8, 18, 20, 8
    widths = [t.shape[1] for t in rows[0][1]]
    W = margin * 2 + sum(widths) + gap * (len(widths) - 1)
    row_h = label_h + P + gap
    H = margin * 2 + header_h + row_h * len(rows)
    sheet = Image.new("RGB", (W, H), BACKGROUND)
    draw = ImageDraw.Draw(sheet)
    font, small = _font(12), _font(11)
    x = margin
    for title, w in zip(COLUMNS + ("",), widths):
        draw.text((x, margin), title, fill=(0, 0, 0), font=font)
        x += w + gap
    y = margin + header_h
    for label, tiles in rows:
        draw.text((margin, y), label, fill=(0, 0, 0), font=small)
        x = margin
        for t in tiles:
            sheet.paste(Image.fromarray(np.ascontiguousarray(t)), (x, y + label_h))
            x += t.shape[1] + gap
        y += row_h
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)

    def med(key):
        return float(np.median([r[key]["chamfer_cm"] for r in records]))

    payload = {
        "figure": out.name,
        "command": "python examples/completion_figure.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "data": str(args.data), "split": args.split, "weights": str(prior.weights.root),
        "disp": {**_settings(prior.settings), "device": prior.device},  # every DISPConfig setting used
        "observations": "front view only (PipelineSettings(use_back_view=False)), oracle estimators",
        "columns": list(COLUMNS),
        "median_chamfer_cm": {"nearest_fill": med("nearest_fill"), "disp": med("disp")},
        "samples": records,
    }
    json_path = out.with_suffix(".json")
    json_path.write_text(json.dumps(payload, indent=2) + "\n")
    log(f"wrote {out} and {json_path}")
    return payload


if __name__ == "__main__":
    from dmap.errors import DmapError

    try:
        main()
    except DmapError as exc:
        print(f"dmap: error: {exc}", file=sys.stderr)
        sys.exit(1)
