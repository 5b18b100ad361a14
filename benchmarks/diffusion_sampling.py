"""Time the DISP prior UNet (DESIGN section 7 size) and one guided sampler step.

Run ``python benchmarks/diffusion_sampling.py [--threads 2] [--resolution 64]``. Prints the UNet
forward time at (4, R, 2R), batch 1, and the time of one DDIM step with Jacobian-free and with
exact (through-the-network) DPS guidance. Untrained weights: the cost does not depend on them.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from dmap.diffusion.guidance import DISPGuidance
from dmap.diffusion.normaliser import UVNormaliser
from dmap.diffusion.schedule import NoiseSchedule
from dmap.diffusion.settings import GuidanceConfig
from dmap.diffusion.unet import DenoiserModel, UNetConfig


def _time(fn, repeats: int) -> float:
    fn()
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    R = args.resolution
    model = DenoiserModel(UNetConfig(sample_size=(R, 2 * R))).eval()
    params = sum(p.numel() for p in model.parameters()) / 1e6
    x = torch.randn(1, 4, R, 2 * R)
    alpha_bar = NoiseSchedule().alpha_bar(500).float()
    partial = torch.rand(2, 3, R, R)
    observed = torch.zeros(2, R, R, dtype=torch.bool)
    observed[0] = True
    panel = torch.ones(2, R, R, dtype=torch.bool)

    def forward() -> None:
        with torch.no_grad():
            model(x, 500, category=0)

    rows = [("UNet forward", _time(forward, args.repeats))]
    for mode in ("jacobian_free", "exact"):
        guidance = DISPGuidance(partial, observed, panel, 0, UVNormaliser(),
                                GuidanceConfig(mode=mode, rho=1.0, rho_schedule="constant"))

        def step() -> None:
            xt = x.clone().requires_grad_(mode == "exact")
            if mode == "exact":
                eps = model(xt, 500, category=0)
            else:
                with torch.no_grad():
                    eps = model(xt, 500, category=0)
            guidance(xt, 500, eps, alpha_bar)

        rows.append((f"guided step ({mode})", _time(step, args.repeats)))
    print(f"UNet {params:.2f}M parameters, input (4, {R}, {2 * R}), batch 1, {args.threads} threads")
    for name, ms in rows:
        print(f"{name}: {ms:.1f} ms")


if __name__ == "__main__":
    main()
