"""Two evaluations of the same garments compared garment by garment (the paired figures of docs/results.md).

Run ``python examples/compare_runs.py A B [--tail 5 35] [--b-prior]``. ``A`` and ``B`` are ``dmap-evaluate``
output folders, or folders holding such folders (``examples/make_results.py --work`` keeps one per
category of a row); every ``results.json`` below them is read. For the garments both scored it
prints, per category and overall: how many A has a lower CD than B (and a higher IoU fine, when
both have it, and NC), the median of A's CD over B's, and how many of A's CDs lie beyond each
``--tail`` value (cm). ``--b-prior`` compares A with the garment prior's garments of B's runs
(``A B --b-prior`` with A = B: what refinement changed, garment by garment).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from dmap.evaluation.store import PRIOR_FOLDER

CATEGORIES = ("skirt", "trousers", "shirt", "open_shirt")


def scored(folder: Path, prior: bool = False) -> dict[tuple[str, int], dict]:
    """``(category, index) -> metrics`` of every scored sample in the results files below ``folder``:
    the runs' own reports, or with ``prior`` their ``prior/`` reports (the garment prior's garments
    before refinement)."""
    out = {}
    for path in sorted(folder.rglob("results.json")):
        if (PRIOR_FOLDER in path.relative_to(folder).parts[:-1]) != prior:
            continue
        for s in json.loads(path.read_text())["samples"]:
            out[(s["category"], int(s["index"]))] = s
    if not out:
        sys.exit(f"no results.json with samples below {folder}")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--tail", type=float, nargs="*", default=[5.0, 35.0])
    p.add_argument("--b-prior", action="store_true",
                   help="read B's prior/ reports: the same runs' garments before refinement")
    args = p.parse_args(argv)
    a, b = scored(args.a), scored(args.b, prior=args.b_prior)
    shared = sorted(set(a) & set(b))
    print(f"{len(shared)} garments scored by both ({len(a)} in A, {len(b)} in B)")
    for cat in (*CATEGORIES, "all"):
        keys = [k for k in shared if cat == "all" or k[0] == cat]
        if not keys:
            continue
        cells = [f"CD lower in A {sum(a[k]['chamfer_cm'] < b[k]['chamfer_cm'] for k in keys)}/{len(keys)}"]
        if all("iou_fine" in a[k] and "iou_fine" in b[k] for k in keys):
            cells.append(f"IoU fine higher {sum(a[k]['iou_fine'] > b[k]['iou_fine'] for k in keys)}/{len(keys)}")
        cells.append(f"NC higher {sum(a[k]['normal_consistency'] > b[k]['normal_consistency'] for k in keys)}/{len(keys)}")
        ratio = statistics.median(a[k]["chamfer_cm"] / b[k]["chamfer_cm"] for k in keys)
        cells.append(f"median CD ratio A/B {ratio:.2f}")
        cells += [f"A beyond {t:g} cm: {sum(a[k]['chamfer_cm'] > t for k in keys)}" for t in args.tail]
        print(f"{cat}: " + ", ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
