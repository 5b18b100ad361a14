"""The whole reconstruction per image: seconds per stage, peak memory and accuracy, per configuration.

Run::

    python benchmarks/reconstruct.py [--data data/synth --split val --per-category 1] \\
        [--config default=] [--config paper=experiment=paper] [--threads 2] [--json out.json]

Each ``--config NAME=OVERRIDES`` (overrides separated by spaces; ``default=`` is the defaults of
``dmap-reconstruct``) runs in its own process, one after the other, on the same garments: the
first ``--per-category`` garments of each category of the split (``--input FILE`` instead runs a
single sample, e.g. the shipped example ``builtin://examples/synthetic_skirt.npz``). A process
reports the seconds of every pipeline stage (median over the garments), the total, its peak
resident memory (``ru_maxrss``, the whole process: Python, torch, onnxruntime, the models) and the
medians of CD / CD pts / IoU / NC (``dmap.evaluate.score``). Model loading and the one-time ONNX
export are outside the timings (a first warm-up garment runs untimed; ``--no-warmup`` skips it for
a configuration that takes minutes, whose first garment then includes the loading). Record
results in ``docs/benchmarks.md`` with the machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path


def measure(overrides: list[str], data: str, split: str, per_category: int, input_path: str | None,
            threads: int, warmup: bool = True) -> dict:
    """Runs in the child process: time the pipeline with ``overrides`` on the chosen garments."""
    import resource
    import time

    import torch

    torch.set_num_threads(threads)
    from dmap.cli.config import compose, require_values, store_configs
    from dmap.evaluate import choose_samples, score
    from dmap.io import load_context
    from dmap.pipeline import Pipeline
    from dmap.registry import STAGES

    registry = store_configs()
    cfg = compose("reconstruct", overrides, registry)
    require_values(cfg, list(STAGES))
    pipeline = Pipeline.from_config(cfg, registry)
    if input_path:
        contexts = [load_context(input_path, registry)]
    else:
        contexts = [s.to_context(0) for s in choose_samples(data, split, per_category)]
    if warmup:
        pipeline.run(contexts[0])  # sessions, exports, caches
    stages: dict[str, list[float]] = {}
    totals, metrics = [], []
    for ctx in contexts:
        t0 = time.perf_counter()
        result = pipeline.run(ctx)
        totals.append(time.perf_counter() - t0)
        for name, seconds in result.timings.items():
            stages.setdefault(name, []).append(seconds)
        metrics.append(score(result.garment.mesh, ctx.ground_truth))
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {
        "garments": len(contexts),
        "stage_s": {k: statistics.median(v) for k, v in stages.items()},
        "total_s": statistics.median(totals),
        "peak_rss_gib": peak_kib / 2 ** 20,
        "metrics": {k: statistics.median(m[k] for m in metrics) for k in metrics[0]},
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/synth")
    p.add_argument("--split", default="val")
    p.add_argument("--per-category", type=int, default=1)
    p.add_argument("--input", default=None, help="one sample file instead of the split")
    p.add_argument("--config", action="append", default=[], metavar="NAME=OVERRIDES")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    p.add_argument("--no-warmup", action="store_true", help="time the first garment too")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child is not None:  # one configuration, in this process
        result = measure(args.child.split(), args.data, args.split, args.per_category, args.input, args.threads,
                         not args.no_warmup)
        print(json.dumps(result))
        return
    configs = args.config or ["default="]
    results = {}
    for spec in configs:
        name, _, overrides = spec.partition("=")
        cmd = [sys.executable, __file__, "--child", overrides, "--data", args.data, "--split", args.split,
               "--per-category", str(args.per_category), "--threads", str(args.threads)]
        if args.no_warmup:
            cmd.append("--no-warmup")
        if args.input:
            cmd += ["--input", args.input]
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode != 0:
            sys.exit(f"{name}: {(run.stderr.strip().splitlines() or ['failed'])[-1]}")
        results[name] = {"overrides": overrides, **json.loads(run.stdout.strip().splitlines()[-1])}
        r = results[name]
        m = r["metrics"]
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r["stage_s"].items() if v >= 0.05)
        print(f"{name} ({r['garments']} garments): {r['total_s']:.1f} s per image, peak {r['peak_rss_gib']:.2f} GiB, "
              f"CD {m['chamfer_cm']:.3f} / pts {m['chamfer_points_cm']:.3f} cm, IoU {100 * m['iou']:.2f}%, "
              f"NC {m['normal_consistency']:.3f}\n  stages (s): {stages}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
