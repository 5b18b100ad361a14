"""Time the two per-sample geometry kernels: UV-map rasterisation and the observation renders.

Run ``python benchmarks/render_speed.py [--data tests/fixtures/synth] [--repeats 5] [--threads 1]``.
For one sample per category of ``--data`` it times (median of ``--repeats`` after one warm-up):

- ``dmap.geometry.uvmap.rasterize_uv_map`` of the posed garment at R = 64 and 128 (what the
  ground-truth UV maps and the oracle prior cost);
- ``dmap.render.observations.render_observations`` of garment and body at 128^2 and 256^2, with
  the shaded RGB image (what loading a sample costs).

Prints a Markdown table and a ``Machine:`` line; ``docs/benchmarks.md`` records the results.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Callable

REPO = Path(__file__).resolve().parents[1]


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls, after one untimed warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def time_sample(sample, repeats: int, uv_resolutions: tuple[int, ...], image_sizes: tuple[int, ...]) -> dict:
    """Seconds of each kernel on one ``dmap.synth.dataset.SyntheticSample``."""
    from dmap.geometry.camera import frame_garment
    from dmap.geometry.uvmap import rasterize_uv_map
    from dmap.render.observations import render_observations

    g = sample.garment
    verts = sample.garment_vertices
    row = {"category": sample.category, "faces": int(g.faces.shape[0])}
    for R in uv_resolutions:
        row[f"uv {R}"] = median_seconds(
            lambda: rasterize_uv_map(g.panel_uv, g.panel_side, g.faces, verts[g.vertex_of_panel], R), repeats)
    keypoints = sample._rotate(sample.body.keypoints)
    for size in image_sizes:
        camera = frame_garment(verts, size, size, margin=sample.render_settings.margin)
        row[f"render {size}"] = median_seconds(
            lambda: render_observations(camera, verts, g.mesh_faces, g.panel_uv[g.faces], g.face_side,
                                        sample.body_vertices, sample.body_faces, sample.body_part_ids, keypoints,
                                        rng=0), repeats)
    return row


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(REPO / "tests" / "fixtures" / "synth"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    import torch

    from dmap.synth.dataset import SyntheticDataset

    torch.set_num_threads(args.threads)
    samples = {}
    for sample in SyntheticDataset(args.data):
        samples.setdefault(sample.category, sample)
    rows = [time_sample(s, args.repeats, (64, 128), (128, 256)) for s in samples.values()]
    keys = [k for k in rows[0] if k not in ("category", "faces")]
    from disp_prior import machine_line  # benchmarks/ is on sys.path when this file runs as a script

    lines = [machine_line("cpu"),
             "",
             "| category | garment faces | " + " | ".join(f"{k} (ms)" for k in keys) + " |",
             "|---|---|" + "---|" * len(keys)]
    for r in rows:
        lines.append(f"| {r['category']} | {r['faces']} | " + " | ".join(f"{1e3 * r[k]:.1f}" for k in keys) + " |")
    table = "\n".join(lines)
    print(table)
    return table


if __name__ == "__main__":
    main()
