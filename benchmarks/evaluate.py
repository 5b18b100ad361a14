"""Evaluation throughput: garments per hour of ``dmap-evaluate`` with one worker and with several.

Run ``python benchmarks/evaluate.py --data data/synth --split val --per-category 1`` (4 garments).
Each setting (``--runs``: ``W`` workers, or ``WxT`` with ``OMP_NUM_THREADS=T``, i.e. T torch threads
per worker; default ``1 1x1 2``) evaluates the same garments into a fresh folder, as a user would
run it: one worker is a single ``dmap-evaluate`` run (torch's default: a thread per core); ``W``
workers are one multirun with the joblib launcher, ``shard=range(0,W) num_shards=W
hydra.launcher.n_jobs=W`` (joblib gives each worker one thread on 2 cores). The wall time counts
everything the command does (start-up, loading the models, reconstruction, scoring, the report);
garments per hour are the garments over that time. The per-garment medians come from the
records (``seconds``: the reconstruction, ``score_seconds``: the scoring). The tables of the runs
must be the same (checked). Everything after ``--`` is a reconstruction override (default: none,
the defaults of ``dmap-reconstruct``).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def machine() -> str:
    """The CPU model, the core count and the load average (another job may share the cores)."""
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return f"{os.cpu_count()} cores, {model}; load average {load[0]:.2f} (1 min)"


def evaluate(workers: int, threads: int | None, data: str, split: str, per_category: int, out: Path,
             overrides: list[str]) -> dict:
    """One ``dmap-evaluate`` command with ``workers`` workers (``threads`` torch threads each, ``None``:
    the default); its wall time and per-garment timings."""
    exe = str(Path(sys.executable).parent / "dmap-evaluate")
    common = [f"data={data}", f"split={split}", f"per_category={per_category}", f"output_dir={out}", *overrides]
    if workers == 1:
        cmd = [exe, *common, f"hydra.run.dir={out}"]
    else:
        cmd = [exe, "-m", "hydra/launcher=joblib", f"hydra.launcher.n_jobs={workers}", *common,
               f"shard=range(0,{workers})", f"num_shards={workers}", f"hydra.sweep.dir={out.parent / (out.name + '_sweep')}"]
    env = dict(os.environ, **({"OMP_NUM_THREADS": str(threads)} if threads else {}))
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if run.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {(run.stderr.strip().splitlines() or ['?'])[-1]}")
    records = [json.loads(p.read_text()) for p in sorted((out / "samples").glob("*.json"))]
    ok = [r for r in records if r["status"] == "ok"]
    return {"workers": workers, "threads": sorted({r.get("torch_threads") for r in ok}, key=str), "garments": len(ok), "wall": wall, "per_hour": 3600.0 * len(ok) / wall,
            "reconstruction": statistics.median(r["seconds"] for r in ok),
            "scoring": statistics.median(r["score_seconds"] for r in ok),
            "table": (out / "results.md").read_text()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/synth")
    parser.add_argument("--split", default="val")
    parser.add_argument("--per-category", type=int, default=1)
    parser.add_argument("--runs", nargs="+", default=["1", "1x1", "2"], help="W (workers) or WxT (T threads each)")
    parser.add_argument("--keep", default=None, metavar="DIR", help="keep each run's results in DIR/w<workers>")
    argv = sys.argv[1:]
    overrides = argv[argv.index("--") + 1:] if "--" in argv else []
    args = parser.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    print(f"machine: {machine()}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.keep) if args.keep else Path(tmp)
        for spec in args.runs:
            w, _, t = spec.partition("x")
            rows.append(evaluate(int(w), int(t) if t else None, args.data, args.split, args.per_category,
                                 root / f"w{spec}", overrides))
            print(f"{spec}: {rows[-1]['garments']} garments in {rows[-1]['wall']:.1f} s; {machine()}", flush=True)
    print("\n| workers | torch threads each | garments | wall (s) | garments/hour | reconstruction s/garment (median) "
          "| scoring s/garment (median) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        threads = ", ".join(str(t) for t in r["threads"])
        print(f"| {r['workers']} | {threads} | {r['garments']} | {r['wall']:.1f} | {r['per_hour']:.0f} | "
              f"{r['reconstruction']:.1f} | {r['scoring']:.1f} |")
    for r in rows[1:]:
        same = "the same table" if r["table"] == rows[0]["table"] else "another table (last digits: thread counts)"
        print(f"\n{r['workers']} worker(s), {', '.join(map(str, r['threads']))} thread(s): {same} as the first run")
    print(f"overrides: {' '.join(overrides) or '(the defaults)'}; data {args.data}, split {args.split}, "
          f"{args.per_category} per category")


if __name__ == "__main__":
    main()
