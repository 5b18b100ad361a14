"""Time ``dmap-plugins`` start-up (a fresh process each run) and check it loads no heavy back end.

Run ``python benchmarks/plugins_startup.py [--repeats 10]``; prints the median and worst wall time.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    exe = shutil.which("dmap-plugins") or str(Path(sys.executable).parent / "dmap-plugins")
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        subprocess.run([exe], check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    probe = subprocess.run(
        [sys.executable, "-c", "import sys; from dmap.cli.plugins import main; sys.argv=['x']; main();"
         "print([m for m in ('torch','onnxruntime','hydra','warp','newton','diffusers') if m in sys.modules], file=sys.stderr)"],
        capture_output=True, text=True, check=True)
    print(f"dmap-plugins: median {statistics.median(times):.3f} s, max {max(times):.3f} s over {args.repeats} runs")
    print(f"heavy modules imported: {probe.stderr.strip()}")


if __name__ == "__main__":
    main()
