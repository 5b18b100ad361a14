"""Time and score the DISP prior per sampler, step count and guidance mode, and its latent fit.

Run::

    python benchmarks/disp_prior.py --data data/synth --weights plugins/assets/weights/disp-v4 \\
        [--per-category 2] [--threads 2] [--split test] [--full] [--out table.md] [--json rows.json]

For held-out samples (``--split``, default ``test``) with ground-truth estimators (oracles) and
both views observed (the paper's default), the partial map U~, M~ is back-projected once per
sample and the ``disp`` prior is fitted to it at every setting:

* DDIM with 10, 25 and 50 steps (``--ddim-steps``), and, with ``--full``, DDPM with 1000 steps
  (``--ddpm-steps``; the paper's schedule, 1-2 minutes per garment on a CPU),
* each with exact guidance (backward through the UNet, as in the paper) and Jacobian-free
  guidance (``eps`` held constant),

and every result is scored with ``sample.evaluate`` (CD in cm, silhouette IoU, NC). The latent
fit of Eq. (z) alone is timed at 50, 100 and 300 iterations (``--fit-iterations``), scored by the IoU
of its panel mask M against the true one at the bundle's R ("M IoU"); in the sampler rows the
fit uses ``--iterations`` (default: ``latent_fit.iterations``'s) and "M IoU" is that fit's.

Seconds are per garment, the whole DISP fit (``dmap.disp.fit.fit``: latent fit, rest mesh, completion, posed
mesh; one untimed warm-up fit first); "completion" is the guided sampling alone. Metrics are
medians over the garments. Prints a Markdown table for ``docs/benchmarks.md``, headed by the
machine (CPU model, threads, torch version, device).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from dmap.evaluate import apply_settings, choose_samples, score

REPO = Path(__file__).resolve().parents[1]
GUIDANCE = (("exact", "exact"), ("jacobian_free", "Jacobian-free"))


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_line(device: str) -> str:
    import os

    import torch

    dev = "CPU"
    if device.startswith("cuda") and torch.cuda.is_available():
        dev = f"GPU {torch.cuda.get_device_name(0)}"
    return (f"Machine: {cpu_model()}, {os.cpu_count()} cores, {torch.get_num_threads()} torch threads, "
            f"torch {torch.__version__}, Python {platform.python_version()}, device {dev}")




def observe(samples, resolution: int, use_back_view: bool = True):
    """(sample, its observations: U~ and M~, body estimate, ...) of each sample from oracle estimators."""
    from dmap.evaluate import observe_with_oracles

    return list(zip(samples, observe_with_oracles(samples, resolution, use_back_view)))


def _median(values):
    return float(statistics.median(values))


def build_parser() -> argparse.ArgumentParser:
    from dmap_plugins.assets import DEFAULT_WEIGHTS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=str(REPO / "data" / "synth"), help="dataset folder (dmap-synth)")
    p.add_argument("--weights", default=DEFAULT_WEIGHTS,
                   help="DISP weight bundle (folder or builtin://weights/<name>)")
    p.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    p.add_argument("--per-category", type=int, default=2)
    p.add_argument("--categories", nargs="*", default=None)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--full", action="store_true", help="also run DDPM with --ddpm-steps steps")
    p.add_argument("--ddpm-steps", type=int, default=1000)
    p.add_argument("--ddim-steps", type=int, nargs="+", default=[10, 25, 50])
    p.add_argument("--fit-iterations", type=int, nargs="+", default=[50, 100, 300],
                   help="latent-fit iteration counts timed alone")
    p.add_argument("--iterations", type=int, default=None,
                   help="latent-fit iterations in the sampler rows (default: latent_fit.iterations's)")
    p.add_argument("--grid-resolution", type=int, default=None,
                   help="DISP rest-mesh grid (default: grid_resolution's; the tables in docs/benchmarks.md used 64)")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="KEY=VALUE",
                   help="any other DISPConfig setting, e.g. --set keep_observed=true or "
                        "--set guidance.rho_schedule=constant (repeatable)")
    p.add_argument("--modes", nargs="+", default=[g for g, _ in GUIDANCE], choices=[g for g, _ in GUIDANCE],
                   help="guidance modes to run (default: both)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--front-only", action="store_true", help="U~ from the front view only")
    p.add_argument("--out", default=None, help="also write the Markdown table here")
    p.add_argument("--json", default=None, help="write the per-garment numbers here")
    return p


def main(argv: Sequence[str] | None = None) -> str:
    """Run the benchmark; prints and returns the Markdown table."""
    import torch

    from dmap.errors import InputError
    from dmap.isp.fit import fit_latent_to_mask, panel_iou
    from dmap.registry import default_registry

    args = build_parser().parse_args(argv)
    log = lambda s: print(s, file=sys.stderr)  # noqa: E731
    registry = default_registry()
    d = registry.get("garment_prior", "disp").config_class()
    if args.iterations is None:
        args.iterations = d.latent_fit.iterations
    if args.grid_resolution is None:
        args.grid_resolution = d.grid_resolution
    base = apply_settings(replace(d, name="disp", weights=str(args.weights), grid_resolution=args.grid_resolution,
                                  latent_fit=replace(d.latent_fit, iterations=args.iterations), seed=args.seed,
                                  device=args.device, threads=args.threads), args.settings)
    prior = registry.create("garment_prior", base)
    w = prior.weights
    R = w.resolution
    samples = [s for s in choose_samples(args.data, args.split, args.per_category, args.categories)
               if s.category in w.categories]
    if not samples:
        raise InputError(f"the DISP weights cover {', '.join(w.categories)}, none of the chosen samples")
    observed = observe(samples, R, use_back_view=not args.front_only)
    truth_masks = [s.uv_map(R)[1] for s in samples]

    guidance = [(g, label) for g, label in GUIDANCE if g in args.modes]
    settings = []
    if args.full:
        settings += [("ddpm", args.ddpm_steps, g, f"DDPM {args.ddpm_steps}, {label}") for g, label in guidance]
    settings += [("ddim", n, g, f"DDIM {n}, {label}") for n in args.ddim_steps for g, label in guidance]

    # Warm-up (first calls of torch kernels and of the ray caster), not timed.
    s0, o0 = observed[0]
    prior.settings = replace(base, sampler=replace(base.sampler, num_steps=2),
                             latent_fit=replace(base.latent_fit, iterations=min(args.iterations, 5)))
    score(prior.fit(o0, s0.to_context()).posed.mesh, s0)

    rows, per_garment = [], []
    for sampler, steps, guidance, label in settings:
        prior.settings = replace(base, sampler=replace(base.sampler, kind=sampler, num_steps=steps),
                                 guidance=replace(base.guidance, mode=guidance))
        got = []
        for (sample, obs), truth in zip(observed, truth_masks):
            t0 = time.perf_counter()
            result = prior.fit(obs, sample.to_context())
            seconds = time.perf_counter() - t0
            metrics = score(result.posed.mesh, sample)
            rec = {"setting": label, "kind": "sampler", "sampler": sampler, "steps": steps,
                   "guidance_mode": guidance, "category": sample.category, "index": sample.index,
                   "seconds": seconds, "timings": dict(result.diagnostics["timings"]),
                   "panel_iou": panel_iou(result.rest.panel_mask, truth), **metrics}
            got.append(rec)
            log(f"{label}: {sample.category}/{sample.index:06d} {seconds:.2f} s, "
                f"CD {metrics['chamfer_cm']:.3f} cm, IoU {metrics['iou']:.4f}, NC {metrics['normal_consistency']:.4f}")
        per_garment += got
        rows.append({"setting": label, "kind": "sampler", "n": len(got),
                     "seconds": _median([r["seconds"] for r in got]),
                     "completion_s": _median([r["timings"]["uv_completion"] for r in got]),
                     "chamfer_cm": _median([r["chamfer_cm"] for r in got]),
                     "chamfer_points_cm": _median([r["chamfer_points_cm"] for r in got]),
                     "iou": _median([r["iou"] for r in got]),
                     "normal_consistency": _median([r["normal_consistency"] for r in got]),
                     "panel_iou": _median([r["panel_iou"] for r in got])})

    for iterations in args.fit_iterations:
        fit_cfg = replace(base.latent_fit, iterations=int(iterations), hinge_margin=0.0)  # the paper's hinge
        got = []
        for (sample, obs), truth in zip(observed, truth_masks):
            partial = obs.partial_uv
            isp, isp_category = w.isp.model(sample.category)
            mask = torch.as_tensor(np.asarray(partial.mask).astype(bool))
            t0 = time.perf_counter()
            fitted = fit_latent_to_mask(isp, mask, isp_category, fit_cfg)
            seconds = time.perf_counter() - t0
            rec = {"setting": f"latent fit {iterations} it.", "kind": "latent_fit", "iterations": iterations,
                   "category": sample.category, "index": sample.index, "seconds": seconds,
                   "panel_iou": panel_iou(fitted.panel_mask.cpu(), truth)}
            got.append(rec)
            log(f"latent fit {iterations}: {sample.category}/{sample.index:06d} {seconds:.2f} s, "
                f"M IoU {rec['panel_iou']:.4f}")
        per_garment += got
        rows.append({"setting": f"latent fit {iterations} it.", "kind": "latent_fit", "n": len(got),
                     "seconds": _median([r["seconds"] for r in got]),
                     "panel_iou": _median([r["panel_iou"] for r in got])})

    cats = sorted({s.category for s in samples}, key=lambda c: w.categories.index(c))
    command = "python benchmarks/disp_prior.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines = [
        f"### DISP prior: samplers, guidance and latent fit (bundle `{Path(str(w.root)).name}`, R = {R})",
        "",
        machine_line(prior.device),
        "",
        f"`{command}`",
        "",
        f"{len(samples)} garments of the `{args.split}` split ({', '.join(cats)}), ground-truth estimators, "
        f"U~ from {'the front view only' if args.front_only else 'both views'}; latent fit "
        f"{args.iterations} iterations in the sampler rows; medians per garment. Seconds: the whole "
        "DISP fit (completion: the guided sampling alone); M IoU: fitted panel mask vs the true one.",
        "",
        "| setting | s/garment | CD (cm) | CD pts (cm) | IoU (%) | NC | completion (s) | M IoU (%) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if r["kind"] == "sampler":
            lines.append(f"| {r['setting']} | {r['seconds']:.2f} | {r['chamfer_cm']:.2f} | "
                         f"{r['chamfer_points_cm']:.2f} | {100 * r['iou']:.2f} | "
                         f"{r['normal_consistency']:.3f} | {r['completion_s']:.2f} | {100 * r['panel_iou']:.1f} |")
        else:
            lines.append(f"| {r['setting']} | {r['seconds']:.2f} | - | - | - | - | - | {100 * r['panel_iou']:.1f} |")
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(table)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"machine": machine_line(prior.device), "command": command,
                                               "weights": str(w.root), "uv_resolution": R, "rows": rows,
                                               "garments": per_garment}, indent=2) + "\n")
    return table


if __name__ == "__main__":
    from dmap.errors import DmapError

    try:
        main()
    except DmapError as exc:
        print(f"dmap: error: {exc}", file=sys.stderr)
        sys.exit(1)
