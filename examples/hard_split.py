"""How far the hard split lies from the training world: the statistics of docs/cases.md.

Run::

    python examples/hard_split.py                      # data/synth's test split beside data/synth_hard
    python examples/hard_split.py --split data/synth:test --split data/synth_hard:all --json out.json

For each split (a dataset folder and its split, ``all`` for every sample) it prints one Markdown row:
the samples per category; the view rotation's magnitude (median, max, degrees); the share of the
body phenotypes muscle, weight, height and proportions that lie at or beyond the limits
``dmap.synth.body.sample_shape`` clips them to (within 0.01); the pose strength (the mean rotation
angle of the posed bones other than the root, and the largest, degrees; medians); the garment parameters' distance
from the middle of their ranges (``dmap.synth.generate.garment_extremeness``, median); the motion
kinds; and the drape checks: the generator's inside fraction (max) and an independent penetration
test of the stored garment against the rebuilt body (``dmap.physics.drape_quality``, max), the
largest edge stretch (median) and the samples that needed a redraw.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]

TRAINING_LIMITS = {"muscle": (0.2, 0.85), "weight": (0.2, 0.85), "height": (0.25, 0.65), "proportions": (0.2, 0.8)}
"""The clip limits of ``dmap.synth.body.sample_shape`` (the training world's phenotype ranges)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--split", action="append", metavar="FOLDER:SPLIT",
                   help="a dataset folder and its split (repeatable); default data/synth:test and data/synth_hard:all")
    p.add_argument("--json", default=None, help="also write the numbers here")
    return p


def describe(samples: Sequence) -> dict:
    """The statistics of one split's samples (``SyntheticSample``)."""
    import math

    from dmap.body import POSE_BONES, SHAPE_NAMES
    from dmap.physics import drape_quality
    from dmap.synth.generate import garment_extremeness

    yaw, edge, pose, largest, extreme, inside, pen, stretch, redrawn = [], [], [], [], [], [], [], [], 0
    kinds, per_category = Counter(), Counter()
    for s in samples:
        per_category[s.category] += 1
        yaw.append(abs(math.degrees(s.view_angle)))
        shape = dict(zip(SHAPE_NAMES, s.body_params["shape"]))
        edge += [shape[k] <= lo + 0.01 or shape[k] >= hi - 0.01 for k, (lo, hi) in TRAINING_LIMITS.items()]
        angles = np.linalg.norm(np.asarray(s.body_params["pose"], np.float64), axis=1)
        bones = angles[[i for i, b in enumerate(POSE_BONES) if b != "root"]]
        pose.append(math.degrees(float(bones.mean())))
        largest.append(math.degrees(float(bones.max())))
        extreme.append(garment_extremeness(s.pattern.params))
        kinds[s.info.get("motion", "?")] += 1
        drape = s.info.get("drape", {})
        inside.append(float(drape.get("inside_fraction", np.nan)))
        stretch.append(float(drape.get("stretch_max", np.nan)))
        redrawn += int(s.info.get("attempt", 0) > 0)
        q = drape_quality(s.garment_vertices, s.garment.mesh_faces, s.body_vertices, s.body_faces)
        pen.append(q["penetration_fraction"])
    n = len(yaw)
    return {"n": n, "per_category": dict(per_category),
            "yaw_deg_median": float(np.median(yaw)), "yaw_deg_max": float(np.max(yaw)),
            "phenotypes_at_limits": float(np.mean(edge)), "pose_deg_median": float(np.median(pose)),
            "largest_bone_deg_median": float(np.median(largest)),
            "garment_extremeness_median": float(np.median(extreme)),
            "motions": {k: v / n for k, v in sorted(kinds.items())},
            "inside_fraction_max": float(np.nanmax(inside)), "penetration_max": float(np.max(pen)),
            "stretch_max_median": float(np.nanmedian(stretch)), "redrawn": redrawn}


def main(argv: Sequence[str] | None = None) -> dict:
    from dmap.synth.dataset import SyntheticDataset

    args = build_parser().parse_args(argv)
    splits = args.split or [f"{REPO / 'data' / 'synth'}:test", f"{REPO / 'data' / 'synth_hard'}:all"]
    rows = {}
    for item in splits:
        folder, _, split = item.rpartition(":")
        if not folder:
            raise SystemExit(f"hard_split.py: --split {item!r}: give FOLDER:SPLIT")
        ds = SyntheticDataset(folder, split=None if split == "all" else split)
        rows[f"{Path(folder).name}:{split}"] = describe(list(ds))
    print("| split | n | \\|yaw\\| median / max (deg) | phenotypes at the limits | pose: mean / largest bone (deg) | garment extremeness "
          "| motions | inside max (generator / check) | stretch max (median) | redrawn |")
    print("|---" * 10 + "|")
    for name, r in rows.items():
        motions = ", ".join(f"{k} {100 * v:.0f}%" for k, v in r["motions"].items())
        print(f"| {name} | {r['n']} | {r['yaw_deg_median']:.1f} / {r['yaw_deg_max']:.1f} | "
              f"{100 * r['phenotypes_at_limits']:.0f}% | {r['pose_deg_median']:.1f} / {r['largest_bone_deg_median']:.1f} | "
              f"{r['garment_extremeness_median']:.3f} | {motions} | "
              f"{100 * r['inside_fraction_max']:.2f}% / {100 * r['penetration_max']:.2f}% | "
              f"{r['stretch_max_median']:.2f} | {r['redrawn']} |")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main(sys.argv[1:])
