"""Training throughput of the image-model trainer: one process against DDP (``torchrun``).

Run ``python benchmarks/train_throughput.py [--steps 8] [--warmup 2] [--batch-size 8]``. Trains the
mapping model (``dmap.train.image``: default network and settings, regression variant, 128^2) with
``dmap.train.diffusion.train_diffusion`` for a few steps, first in this process with ``--threads``
threads, then as ``--nproc`` processes of ``--threads-per-process`` threads under
``python -m torch.distributed.run --standalone`` (gloo). The data are synthetic tensors of the view
cache's shapes (conditions ``(12, 128, 128)``, target and loss mask ``(8, 128, 128)``, a category),
not rendered views: the step time is the network's, not the cache's. ``batch_size`` is the global
batch in both (``dmap.train.distributed``), so samples/s compare directly. Steps/s are taken from
the loss log's timestamps after ``--warmup`` steps; no checkpoint is written inside the timed steps.
Record results in ``docs/benchmarks.md`` with the machine and what else ran on it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NUM_ITEMS = 16


class SyntheticViews:
    """``NUM_ITEMS`` mapping-model items of the view cache's shapes, fixed by a seed."""

    def __init__(self, resolution: int) -> None:
        import torch

        from dmap.mapping import conditions as C

        gen = torch.Generator().manual_seed(0)
        r = resolution
        self.cond = torch.randn(NUM_ITEMS, C.MAPPING_COND_CHANNELS, r, r, generator=gen)
        self.x0 = torch.randn(NUM_ITEMS, C.MAPPING_TARGET_CHANNELS, r, r, generator=gen)
        self.mask = (torch.rand(NUM_ITEMS, 1, r, r, generator=gen) < 0.4).float().expand_as(self.x0)

    def __len__(self) -> int:
        return NUM_ITEMS

    def __getitem__(self, i: int) -> dict:
        return {"x0": self.x0[i], "cond": self.cond[i], "category": i % 4, "loss_mask": self.mask[i]}


def train(out: str, steps: int, batch_size: int, threads: int) -> None:
    """Trains the default mapping model on the synthetic views into ``out`` (also one DDP rank)."""
    import torch

    from dmap.train.diffusion import train_diffusion
    from dmap.train.image import ImageTrainSettings, train_config, unet_config

    torch.set_num_threads(threads)
    s = ImageTrainSettings(steps=steps, batch_size=batch_size, checkpoint_every=steps + 1, log_every=1,
                           progress=False, device="cpu")
    train_diffusion(SyntheticViews(s.views.resolution), unet_config(s), train_config(s), out_dir=out, resume=False)


def rate(out: Path, warmup: int, batch_size: int) -> dict:
    """Steps/s and samples/s from a run's ``loss.jsonl`` (the steps after ``warmup``)."""
    recs = [json.loads(line) for line in (out / "loss.jsonl").read_text().splitlines()]
    first, last = recs[warmup - 1], recs[-1]
    steps = last["step"] - first["step"]
    seconds = last["time_s"] - first["time_s"]
    return {"steps": steps, "seconds": round(seconds, 2), "steps_per_s": round(steps / seconds, 3),
            "samples_per_s": round(steps * batch_size / seconds, 2),
            "world_size": recs[-1].get("world_size", 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=8)
    p.add_argument("--warmup", type=int, default=2, help="steps left out of the timing (>= 1)")
    p.add_argument("--batch-size", type=int, default=8, help="global batch")
    p.add_argument("--threads", type=int, default=2, help="threads of the single process")
    p.add_argument("--nproc", type=int, default=2, help="DDP processes")
    p.add_argument("--threads-per-process", type=int, default=1)
    p.add_argument("--worker", nargs=4, metavar=("OUT", "STEPS", "BATCH", "THREADS"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        out, steps, batch, threads = args.worker
        train(out, int(steps), int(batch), int(threads))
        return
    if not 1 <= args.warmup < args.steps:
        p.error("need 1 <= --warmup < --steps")

    tmp = Path(tempfile.mkdtemp(prefix="train_throughput_"))
    rows = {}
    t0 = time.perf_counter()
    train(str(tmp / "single"), args.steps, args.batch_size, args.threads)
    rows[f"single process, {args.threads} threads"] = dict(rate(tmp / "single", args.warmup, args.batch_size),
                                                          wall_s=round(time.perf_counter() - t0, 1))
    print(json.dumps(rows), flush=True)
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads_per_process))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={args.nproc}",
           str(Path(__file__).resolve()), "--worker", str(tmp / "ddp"), str(args.steps), str(args.batch_size),
           str(args.threads_per_process)]
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True)
    rows[f"DDP {args.nproc} x {args.threads_per_process} thread(s), gloo"] = dict(
        rate(tmp / "ddp", args.warmup, args.batch_size), wall_s=round(time.perf_counter() - t0, 1))
    print(json.dumps(rows, indent=1))
    print("| run | steps/s | samples/s | s/step | timed steps | wall (s, with start-up) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, r in rows.items():
        print(f"| {name} | {r['steps_per_s']} | {r['samples_per_s']} | {round(1 / r['steps_per_s'], 2)} | "
              f"{r['steps']} | {r['wall_s']} |")


if __name__ == "__main__":
    main()
