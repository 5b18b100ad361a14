"""Time ISP's latent fit (paper Eq. z), its and its pattern meshing.

Run ``python benchmarks/isp_fit.py [--threads 1] [--resolution 64] [--iterations 300]``. Uses the
default ISP network size with untrained weights on patterns of the four categories (the cost does
not depend on the weights): the fit's time per iteration and in total, and meshing at a 64^2 grid.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from dmap.isp.fit import LatentFitConfig, fit_latent_to_mask
from dmap.isp.meshing import rest_garment_from_latent
from dmap.isp.networks import ISPConfig, ISPModel
from dmap.isp.sdf import panels_from_pattern, pattern_label_names, rasterise_panel
from dmap.synth.patterns import sample_pattern
from dmap.types import CATEGORIES


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--iterations", type=int, default=300)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    patterns = [sample_pattern(c, np.random.default_rng(i)) for i, c in enumerate(CATEGORIES)]
    labels = pattern_label_names(patterns)
    model = ISPModel(ISPConfig(label_names=tuple(labels), num_garments=len(patterns), categories=CATEGORIES,
                               conditioning="embedding")).eval()
    model.garment_category.copy_(torch.arange(len(patterns)))  # one latent per category
    R = args.resolution
    print(f"ISP width {model.config.width}, depth {model.config.depth}, latent {model.config.latent_dim}; "
          f"R = {R}, {args.threads} thread(s)")
    for pattern in patterns:
        front, back = panels_from_pattern(pattern, labels)
        mask = np.stack([rasterise_panel(p, R) for p in (front, back)])
        mask[:, :, R // 2:] = False  # observe the left half only
        t0 = time.perf_counter()
        fit = fit_latent_to_mask(model, mask, pattern.category, LatentFitConfig(iterations=args.iterations))
        t_fit = time.perf_counter() - t0
        t0 = time.perf_counter()
        rest_garment_from_latent(model, fit.latent, pattern.category, grid_resolution=64)
        t_mesh = time.perf_counter() - t0
        print(f"{pattern.category}: latent fit {t_fit:.2f} s ({1000 * t_fit / args.iterations:.1f} ms/iteration), "
              f"meshing {t_mesh:.3f} s")


if __name__ == "__main__":
    main()
