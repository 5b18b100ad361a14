"""Two evaluations of the same garments compared garment by garment (the paired figures of docs/results.md).

Run ``python examples/compare_runs.py A B [--tail 5 35] [--a-prior] [--b-prior]``. ``A`` and ``B`` are
``dmap-evaluate`` output folders, or folders holding such folders (``examples/make_results.py --work``
keeps one per category of a row); every ``results.json`` below them is read. For the garments both
scored it prints, per category and overall: on how many A is better than B for each metric (lower
CD and CD pts, higher IoU, IoU fine when both have it, and NC), the median of A's CD over B's, how
many of A's CDs lie beyond each ``--tail`` value (cm), and then each metric's mean (median) in A and
in B over those garments. ``--b-prior`` (``--a-prior``) reads the garment prior's garments of B's
(A's) runs instead (``A B --b-prior`` with A = B: what refinement changed, garment by garment).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from dmap.evaluation.store import PRIOR_FOLDER

CATEGORIES = ("skirt", "trousers", "shirt", "open_shirt")

METRICS = (("chamfer_cm", "CD", -1), ("chamfer_points_cm", "CD pts", -1), ("iou", "IoU", 1),
           ("iou_fine", "IoU fine", 1), ("normal_consistency", "NC", 1))
"""``(key, name, sign)``: A is better where ``sign * (A - B) > 0``."""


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


def _summary(values: list[float]) -> str:
    return f"{statistics.mean(values):.4f} ({statistics.median(values):.4f})"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--tail", type=float, nargs="*", default=[5.0, 35.0])
    p.add_argument("--a-prior", action="store_true",
                   help="read A's prior/ reports: the same runs' garments before refinement")
    p.add_argument("--b-prior", action="store_true",
                   help="read B's prior/ reports: the same runs' garments before refinement")
    args = p.parse_args(argv)
    a, b = scored(args.a, prior=args.a_prior), scored(args.b, prior=args.b_prior)
    shared = sorted(set(a) & set(b))
    print(f"{len(shared)} garments scored by both ({len(a)} in A, {len(b)} in B)")
    for cat in (*CATEGORIES, "all"):
        keys = [k for k in shared if cat == "all" or k[0] == cat]
        if not keys:
            continue
        metrics = [(key, name, sign) for key, name, sign in METRICS
                   if all(key in a[k] and key in b[k] for k in keys)]
        cells = [f"{name} {'lower' if sign < 0 else 'higher'}{' in A' if i == 0 else ''} "
                 f"{sum(sign * (a[k][key] - b[k][key]) > 0 for k in keys)}/{len(keys)}"
                 for i, (key, name, sign) in enumerate(metrics)]
        ratio = statistics.median(a[k]["chamfer_cm"] / b[k]["chamfer_cm"] for k in keys)
        cells.append(f"median CD ratio A/B {ratio:.2f}")
        cells += [f"A beyond {t:g} cm: {sum(a[k]['chamfer_cm'] > t for k in keys)}" for t in args.tail]
        print(f"{cat}: " + ", ".join(cells))
        print("  mean (median), A / B: " + ", ".join(
            f"{name} {_summary([a[k][key] for k in keys])} / {_summary([b[k][key] for k in keys])}"
            for key, name, _ in metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main())
