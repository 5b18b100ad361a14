"""Make test cases (docs/cases.md): a garment mesh with no sewing pattern on an anny body.

Run::

    # a synthetic sample's draped garment, its pattern dropped (written to cases/skirt_000003)
    python examples/make_case.py --sample data/synth/skirt/000003.npz --out cases
    # the first 2 test samples of each category
    python examples/make_case.py --data data/synth --split test --per-category 2 --out cases
    # your own garment (any file trimesh reads; metres, draped on the body of body.json)
    python examples/make_case.py --mesh scan.obj --body body.json --category shirt \\
        --view-angle-deg 20 --out cases/my_shirt

``body.json`` holds the anny parameters ``{"resolution", "shape", "pose"}`` that
``dmap.body.Body.params()`` gives (a synthetic sample's ``body_params``). The garment must be in
the frame of that body as ``dmap.body`` builds it (y up, facing +z, feet at y = 0), before the view
rotation. Each case's observations are rendered by dmap's renderer when it is loaded (with
``--store-renders`` also written into the case). Reconstruct one with
``dmap-reconstruct input=cases/skirt_000003``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Sequence


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sample", nargs="+", help="synthetic sample files (.npz); one case each, in --out")
    src.add_argument("--data", help="a dataset folder written by dmap-synth (with --split, --per-category)")
    src.add_argument("--mesh", help="a garment mesh file (OBJ, PLY, GLB, ...); the case is --out itself")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--per-category", type=int, default=1)
    p.add_argument("--body", help="with --mesh: JSON file of the body parameters")
    p.add_argument("--category", help="with --mesh: skirt, trousers, shirt or open_shirt")
    p.add_argument("--view-angle-deg", type=float, default=0.0, help="with --mesh: rotation about the vertical axis")
    p.add_argument("--resolution", type=int, default=128, help="with --mesh: image size of the framed camera")
    p.add_argument("--out", required=True, help="folder of the cases (--sample, --data) or the case (--mesh)")
    p.add_argument("--store-renders", action="store_true", help="also write the renders into each case")
    p.add_argument("--overwrite", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> list[Path]:
    from dmap.cases import case_from_sample, make_case
    from dmap.errors import DmapError

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    options = {"store_renders": args.store_renders, "overwrite": args.overwrite}
    try:
        if args.mesh:
            if not args.body or not args.category:
                raise SystemExit("make_case.py: --mesh needs --body and --category")
            try:
                body = json.loads(Path(args.body).read_text())
            except (OSError, json.JSONDecodeError) as exc:
                raise SystemExit(f"make_case.py: cannot read {args.body} ({type(exc).__name__}: {exc})") from None
            made = [make_case(args.mesh, body, args.category, out, math.radians(args.view_angle_deg),
                              resolution=args.resolution, info={"source": str(args.mesh)}, **options)]
        else:
            made = [case_from_sample(s, out / f"{s.category}_{s.index:06d}", **options) for s in _samples(args)]
    except DmapError as exc:
        raise SystemExit(f"make_case.py: {exc}") from None
    for path in made:
        print(f"wrote {path}")
    return made


def _samples(args: argparse.Namespace) -> list:
    from dmap.synth.dataset import SyntheticDataset, load_sample

    if args.sample:
        return [load_sample(p) for p in args.sample]
    ds = SyntheticDataset(args.data, split=None if args.split == "all" else args.split)
    chosen, count = [], {}
    for i, (category, _, _) in enumerate(ds.items):
        if count.get(category, 0) < args.per_category:
            count[category] = count.get(category, 0) + 1
            chosen.append(ds[i])
    return chosen


if __name__ == "__main__":
    main(sys.argv[1:])
