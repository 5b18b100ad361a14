"""How well a diffusion back-normal model knows x_0 at each noise level, beside the regression model.

Run ``python examples/diffusion_noise_levels.py --back-normals runs/back_normals_diff/checkpoint
[--split val] [--views 3] [--sample-steps 1 5 20]``. For the first views of every category of the
split (each drape at its own view, ground-truth conditions) the true N_B target ``x_0`` is noised
to ``x_t`` at several timesteps; the model's epsilon gives ``x_0`` back (clamped to the target's
range [-1, 1]; an ``x0`` model, ``dmap.train.diffusion``, gives it directly, and the noise it
implies). Printed: the mean squared error of that ``x_0`` (over the pixels the target defines: the
normals inside the back mask, the mask channel everywhere; a regression model's normals outside
the mask are untrained) beside the epsilon error, the regression model's one-pass error and the
error of full DDIM samples (the pipeline's sampler, at each of ``--sample-steps``). A low epsilon
error with a large ``x_0`` error at high t is the signature of an epsilon model that has not
learned the high-noise end yet: DDIM starts there, so its samples inherit that error
(docs/mapping.md, "The diffusion variants").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TIMESTEPS = (50, 250, 500, 750, 950, 999)


def masked_mse(a, b, weight) -> float:
    """Mean squared difference of ``a`` and ``b`` under per-pixel ``weight`` (tensors of one shape)."""
    return float((((a - b) ** 2) * weight).sum() / weight.sum())


def main() -> None:
    from dmap.export.bundle import SHIPPED

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--back-normals", required=True, help="a diffusion back-normal model folder")
    p.add_argument("--regression", default=f"{SHIPPED['image_models']}/back_normals")
    p.add_argument("--data", default=str(REPO / "data" / "synth"))
    p.add_argument("--split", default="val")
    p.add_argument("--views", type=int, default=3, help="views per category")
    p.add_argument("--cache-root", default=".cache/views")
    p.add_argument("--sample-steps", type=int, nargs="+", default=[20],
                   help="DDIM step counts of the full samples (default: the pipeline's 20)")
    args = p.parse_args()

    import torch

    from dmap.diffusion.schedule import NoiseSchedule
    from dmap.mapping import conditions as C
    from dmap.mapping.checkpoint import load_image_network
    from dmap.mapping.predict import run_network
    from dmap.mapping.settings import SamplingSettings
    from dmap.mapping.views import ViewDataset
    from dmap.train.image import ImageTrainSettings, prepare_views
    from dmap.types import CATEGORIES, category_index

    cache = prepare_views(args.data, ImageTrainSettings(cache_root=args.cache_root),
                          log=lambda line: print(line, file=sys.stderr))
    data = ViewDataset(cache, "mapping", split=args.split, first_view_only=True)
    net = load_image_network(args.back_normals, "back_normal_model", C.BACK_NORMAL_COND_CHANNELS,
                             C.BACK_NORMAL_TARGET_CHANNELS)
    if net.in_channels == 0:
        raise SystemExit(f"error: {args.back_normals} is a regression model; give a diffusion model")
    reg = load_image_network(args.regression, "back_normal_model", C.BACK_NORMAL_COND_CHANNELS,
                             C.BACK_NORMAL_TARGET_CHANNELS)
    schedule = NoiseSchedule()
    gen = torch.Generator().manual_seed(0)
    picked: dict[str, list[int]] = {}
    for i in range(len(data)):
        cat = CATEGORIES[int(data.category[i])]
        if len(picked.setdefault(cat, [])) < args.views:
            picked[cat].append(i)
    rows: dict[str, list[float]] = {}
    for cat, items in picked.items():
        for i in items:
            v = data.raw(i)
            (m_f, m_b), (n_f, n_b) = v["mask"], v["normals"]
            parts, bd = v["parts"], v["body_depth"] * np.float32(C.DEPTH_SCALE)
            cond, _ = C.back_normal_conditions(n_f, m_f, parts[0], bd[0], parts[1], bd[1], C.DepthReference(0.0, 0.0))
            c = torch.from_numpy(np.ascontiguousarray(cond, np.float32))[None]
            x0 = torch.from_numpy(np.ascontiguousarray(C.back_normal_target(n_b, m_b), np.float32))[None]
            w = torch.from_numpy(C.back_normal_loss_mask(m_b))[None]  # the pixels that matter

            k = torch.tensor([category_index(cat)], dtype=torch.long)
            regression = torch.from_numpy(run_network(reg, cond, cat))[None]
            rows.setdefault("regression x_0", []).append(masked_mse(regression, x0, w))
            with torch.no_grad():
                for t in TIMESTEPS:
                    eps = torch.randn(x0.shape, generator=gen)
                    ab = schedule.alpha_bar(t)
                    x_t = ab.sqrt() * x0 + (1 - ab).sqrt() * eps
                    out = net(x_t, t, c, k)
                    if net.prediction == "x0":  # an x0 model: the noise its x_0 implies
                        x0_hat, e = out.clamp(-1, 1), schedule.eps_from_x0(x_t, t, out)
                    else:
                        e, x0_hat = out, schedule.x0_from_eps(x_t, t, out).clamp(-1, 1)
                    rows.setdefault(f"t={t} epsilon", []).append(float(((e - eps) ** 2).mean()))
                    rows.setdefault(f"t={t} x_0", []).append(masked_mse(x0_hat, x0, w))
            for steps in args.sample_steps:
                sampled = torch.from_numpy(run_network(net, cond, cat, SamplingSettings(num_steps=steps)))[None]
                rows.setdefault(f"DDIM sample x_0, {steps} steps", []).append(masked_mse(sampled, x0, w))
    n = sum(len(v) for v in picked.values())
    print(f"{args.back_normals} on {n} {args.split} views (mean squared error per pixel and channel; x_0: "
          "the normals inside M_B and the mask channel everywhere, epsilon: every pixel)\n")
    print("| quantity | MSE |\n| --- | --- |")
    for name, values in rows.items():
        print(f"| {name} | {np.mean(values):.4f} |")


if __name__ == "__main__":
    main()
