"""Retargeting against the synthetic world's own simulation (docs/retargeting.md, "Measurement").

For validation garments of ``data/synth`` (``--per-category`` per category, the lowest indices of the
split): the sample's ground truth (the oracle pipeline's run folder: the true garment G and body at
the sample's frame ``f1``) is retargeted to another frame ``f2 = f1 + offset`` of its own motion
(``f1 - offset`` when that runs past the motion's end), and compared with the drape the synthetic
world simulates for ``f2`` (``dmap.synth.drape.drape`` on the same garment, body, motion and random
jitter as the sample's own drape: the generator's draws are replayed from the sample's seed). For
each method (``skin``: skinning alone, ``relax``, ``simulate``) it reports the Chamfer distance to
that drape (cm, ``dmap.metrics.chamfer_distance_cm``), the mean vertex distance (cm, the topology
is the same), the penetration and mean |strain| and the seconds per frame; ``none`` is the garment
left at ``f1`` (what the pose change alone costs).

Usage::

    python benchmarks/retarget.py                                   # 2 per category, offset 15
    python benchmarks/retarget.py --per-category 1 --methods skin,relax --out /tmp/retarget.json
    python benchmarks/retarget.py --cache /tmp/drapes --methods relax --set relax.iterations=50

Single threaded (torch and warp), one garment after another; writes a JSON of every row and prints
a Markdown table of per-category means.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def replay(sample, config):
    """The sample's motion and the generator state its drape drew its jitter from (the draws of
    ``dmap.synth.generate.generate_sample`` up to the drape, replayed from its seed)."""
    from dmap.body import BodyModel
    from dmap.synth.body import measurements, sample_shape
    from dmap.synth.motion import sample_motion
    from dmap.synth.patterns import sample_params
    from dmap.types import CATEGORIES

    attempt = int(sample.info.get("attempt", 0))
    rng = np.random.default_rng([config.seed, CATEGORIES.index(sample.category), sample.index, attempt])
    model = BodyModel(config.body_resolution)
    shape = sample_shape(rng)
    sample_params(sample.category, rng, measurements(model.forward(shape)))
    motion = sample_motion(rng, num_frames=config.motion_frames)
    frame = int(rng.integers(config.min_frame, config.motion_frames))
    if frame != int(sample.info["frame_index"]) or motion.kind != sample.info["motion"]:
        raise RuntimeError(f"{sample.category}/{sample.index}: the replayed draws give {motion.kind} frame {frame}, "
                           f"the sample says {sample.info['motion']} frame {sample.info['frame_index']}")
    if not np.allclose(motion.pose(frame), np.asarray(sample.body_params["pose"]), atol=1e-5):
        raise RuntimeError(f"{sample.category}/{sample.index}: the replayed motion's pose differs from the sample's")
    return model, shape, motion, frame, rng


def measure(path: Path, config, offset: int, methods: list[str], work: Path, log, cache: Path | None = None,
            settings=None) -> list[dict]:
    from dmap.apps.retarget import SourceGarment, retarget
    from dmap.io import load_context, write_reconstruction
    from dmap.metrics import chamfer_distance_cm
    from dmap.synth.drape import DrapeSettings, drape
    from dmap.testing import oracle_pipeline

    ctx = load_context(path)
    sample = ctx.ground_truth
    model, shape, motion, f1, rng = replay(sample, config)
    f2 = f1 + offset if f1 + offset < motion.num_frames else f1 - offset
    stored = None if cache is None else cache / f"{sample.category}_{sample.index:06d}_{f2:03d}.npz"
    if stored is not None and stored.is_file():  # the drape of an earlier run of this script
        with np.load(stored) as data:
            truth_vertices, drape_seconds, drape_per_frame = data["vertices"], float(data["seconds"]), float(data["per_frame"])
    else:
        t0 = time.perf_counter()
        truth = drape(sample.garment, model, shape, motion, f2, DrapeSettings(), rng)
        drape_seconds = time.perf_counter() - t0
        truth_vertices, drape_per_frame = truth.vertices, float(truth.stats["seconds_per_frame"])
        if stored is not None:
            stored.parent.mkdir(parents=True, exist_ok=True)
            np.savez(stored, vertices=truth_vertices, seconds=drape_seconds, per_frame=drape_per_frame)
    folder = write_reconstruction(oracle_pipeline().run(ctx), work / f"{sample.category}_{sample.index:06d}")
    source = SourceGarment.load(folder)
    faces = np.asarray(sample.garment.mesh_faces)
    target = (np.asarray(truth_vertices, np.float64), faces)
    rows = []
    base = {"category": sample.category, "index": sample.index, "motion": motion.kind, "from_frame": f1,
            "to_frame": f2, "vertices": int(len(truth_vertices)), "drape_seconds": round(drape_seconds, 2),
            "drape_seconds_per_frame": round(drape_per_frame, 4)}
    still = np.asarray(source.garment.vertices, np.float64)
    rows.append({**base, "method": "none", "chamfer_cm": chamfer_distance_cm((still, faces), target),
                 "vertex_cm": 100 * float(np.linalg.norm(still - target[0], axis=1).mean()), "seconds_per_frame": 0.0})
    for method in methods:
        result = retarget(source, motion=motion, frames=[f2], method=method, settings=settings)
        frame = result.frames[0]
        local = np.asarray(source.frame.to_local(frame.garment.vertices), np.float64)
        rows.append({**base, "method": method, "chamfer_cm": chamfer_distance_cm((local, faces), target),
                     "vertex_cm": 100 * float(np.linalg.norm(local - target[0], axis=1).mean()),
                     "penetration": float(frame.stats["penetration_fraction"]),
                     "strain_abs_mean": float(frame.stats["stretch_abs_mean"]),
                     "seconds_per_frame": float(frame.seconds["total"]),
                     "cpu_seconds_per_frame": float(frame.seconds.get("cpu", np.nan))})
    for row in rows:
        log(f"{row['category']}/{row['index']} {row['motion']} {f1}->{f2} {row['method']:>8}: CD {row['chamfer_cm']:.3f} cm, "
            f"vertex {row['vertex_cm']:.3f} cm, {row['seconds_per_frame']:.2f} s/frame")
    return rows


def table(rows: list[dict]) -> str:
    methods = list(dict.fromkeys(r["method"] for r in rows))
    categories = list(dict.fromkeys(r["category"] for r in rows))
    lines = ["| method | " + " | ".join(f"CD {c} (cm)" for c in categories) + " | CD all (cm) | vertex all (cm) | "
             "penetration | mean abs strain | s / frame | CPU s / frame |",
             "| --- |" + " --- |" * (len(categories) + 6)]
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        per = [np.mean([r["chamfer_cm"] for r in mine if r["category"] == c]) for c in categories]
        pen = np.mean([r.get("penetration", np.nan) for r in mine])
        strain = np.mean([r.get("strain_abs_mean", np.nan) for r in mine])
        lines.append(f"| {m} | " + " | ".join(f"{v:.2f}" for v in per)
                     + f" | {np.mean([r['chamfer_cm'] for r in mine]):.2f} | {np.mean([r['vertex_cm'] for r in mine]):.2f}"
                     + (" | - | - | - | - |" if m == "none" else
                        f" | {100 * pen:.2f}% | {100 * strain:.2f}% | {np.mean([r['seconds_per_frame'] for r in mine]):.1f}"
                        f" | {np.mean([r.get('cpu_seconds_per_frame', np.nan) for r in mine]):.1f} |"))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(REPO / "data" / "synth"))
    parser.add_argument("--split", default="val")
    parser.add_argument("--per-category", type=int, default=2)
    parser.add_argument("--categories", default="skirt,trousers,shirt,open_shirt")
    parser.add_argument("--offset", type=int, default=15, help="frames between the sample's frame and the target")
    parser.add_argument("--methods", default="skin,relax,simulate")
    parser.add_argument("--out", default=None, help="JSON file of every row")
    parser.add_argument("--cache", default=None, help="folder keeping the simulated drapes of the target frames "
                        "(a later run with other settings reuses them)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a retarget setting, e.g. --set relax.iterations=50 (dmap.apps.retarget.RetargetSettings)")
    args = parser.parse_args(argv)

    import torch

    from dmap.synth.dataset import SyntheticDataset
    from dmap.synth.generate import SynthConfig

    from dmap._settings import leaf_settings, parse_value
    from dmap.apps.retarget import RetargetSettings

    torch.set_num_threads(1)
    changes: dict = {}
    known = leaf_settings(RetargetSettings)
    for item in args.set:
        key, _, text = item.partition("=")
        if key not in known:
            parser.error(f"--set {key}: not a retarget setting; known: {', '.join(known)}")
        node = changes
        *parents, leaf = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = parse_value(known[key][0], text)
    settings = RetargetSettings(**changes)
    config = SynthConfig(**json.loads((Path(args.data) / "synth_config.json").read_text()))
    rows: list[dict] = []
    log = lambda line: print(line, file=sys.stderr, flush=True)  # noqa: E731
    with tempfile.TemporaryDirectory() as work:
        for category in args.categories.split(","):
            items = SyntheticDataset(args.data, [category], args.split).items[: args.per_category]
            for _, _, path in items:
                rows += measure(path, config, args.offset, args.methods.split(","), Path(work), log,
                                None if args.cache is None else Path(args.cache), settings)
                if args.out:
                    Path(args.out).write_text(json.dumps(rows, indent=1) + "\n")
    print(table(rows))


if __name__ == "__main__":
    main()
