"""Where a DISP bundle loses accuracy: the ISP's share and the UV prior's share.

Run::

    python examples/disp_error_budget.py --weights plugins/assets/weights/disp-v4 \\
        [--data data/synth] [--split val] [--per-category 1] [--front-only] [--json out.json]

For each chosen sample (ground-truth estimators, U~ and M~ back-projected as in the pipeline):

* **UV map**: the *true* UV map U read at the vertices of the *true* rest mesh (its own pattern):
  what the UV-map representation at the bundle's R loses before any estimate is made.
* **ISP**: the Eq. (z) latent fit to M~ with the default DISP settings (``dmap.disp.fit.rest_garment``); the IoU
  of its panel mask M with the true one; and the garment obtained by reading the *true* UV map U
  at the vertices of the ISP's rest mesh G_rest (the true U filled by nearest cells where M exceeds
  the true mask). Its CD / IoU / NC are what a perfect UV prior could reach with this ISP.
* **Rest garment**: G_rest itself against the simulated rest garment (settled on the rest body):
  CD, NC and the median dihedral angle of both (``dmap.metrics.median_dihedral_deg``). The posed
  DISP garment does not read these positions, but the ISP baseline and the refinement do.
* **UV prior**: the single-step reconstruction ``x0_hat`` of the true map noised to
  t = 50, 200, 500 and 800: the position error (cm, mean over the true mask) and the accuracy of the
  mask channel, i.e. how well the prior denoises garments at each noise level. A residual prior
  (``prior.target=residual``) is given its own target, U minus the sample's simulated rest garment
  skinned to its body, so the error is in centimetres of position either way.

Prints one line per sample, the medians per category and overall; ``--json`` writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TIMESTEPS = (50, 200, 500, 800)


def build_parser() -> argparse.ArgumentParser:
    from dmap_plugins.assets import DEFAULT_WEIGHTS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", default=DEFAULT_WEIGHTS)
    p.add_argument("--data", default=str(REPO / "data" / "synth"))
    p.add_argument("--split", default="val", choices=["train", "val", "test", "all"])
    p.add_argument("--per-category", type=int, default=1)
    p.add_argument("--front-only", action="store_true", help="U~ from the front view only")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default=None)
    return p


def main(argv: Sequence[str] | None = None) -> dict:
    import torch

    from dmap.evaluate import choose_samples, observe_with_oracles, score
    from dmap.geometry.garment import posed_mesh_from_uv_map
    from dmap.geometry.uvmap import fill_nearest
    from dmap.isp.fit import panel_iou
    from dmap.metrics import chamfer_distance_cm, median_dihedral_deg, normal_consistency
    from dmap.train.data import residual_maps, skinned_rest_maps
    from dmap.types import CATEGORIES
    from dmap.disp.bundle import load_disp_weights
    from dmap.disp.fit import rest_garment

    args = build_parser().parse_args(argv)
    torch.set_num_threads(args.threads)
    w = load_disp_weights(args.weights, "cpu")
    R = w.resolution
    samples = [s for s in choose_samples(args.data, args.split, args.per_category) if s.category in w.categories]
    observed = observe_with_oracles(samples, R, not args.front_only)
    gen = torch.Generator().manual_seed(args.seed)
    rows = []
    for s, obs in zip(samples, observed):
        partial = obs.partial_uv
        U, M = s.uv_map(R)
        own = posed_mesh_from_uv_map(s.garment_mesh(s.rest_vertices), U, M)  # the representation alone
        m_own = score(own, s)
        fitted = rest_garment(w.isp, partial, s.category, obs.body)  # steps 1-2 of DISP, its default settings
        panel, rest = fitted.panel_mask, fitted.mesh
        region = panel | M
        truth_on_isp = posed_mesh_from_uv_map(rest, fill_nearest(U, M, region), region)
        m = score(truth_on_isp, s)
        isp_rest = (rest.vertices, rest.vertex_of_panel[rest.faces])
        true_rest = (s.rest_vertices, s.garment.vertex_of_panel[s.garment.faces])
        row = {"sample": f"{s.category}/{s.index:06d}", "observed_fraction": float((np.asarray(partial.mask) & M).sum() / M.sum()),
               "panel_iou": panel_iou(panel, M), "true_uv_on_true_mesh": m_own, "true_uv_on_isp_mesh": m,
               "rest": {"chamfer_cm": chamfer_distance_cm(isp_rest, true_rest),
                        "normal_consistency": normal_consistency(isp_rest, true_rest),
                        "dihedral_deg": median_dihedral_deg(isp_rest),
                        "true_dihedral_deg": median_dihedral_deg(true_rest)},
               "prior": {}}
        c = CATEGORIES.index(s.category)
        target = s.uv_map(R, frame=w.frame)[0]  # the prior's own frame
        if w.target == "residual":  # ... and its own target: U minus the simulated rest garment skinned
            target = residual_maps(target[None], M[None], skinned_rest_maps(
                [s], R, M[None], k=w.skinning["k"], smoothing=w.skinning["smoothing"]))[0]
        x0 = w.normaliser.encode(target, M, c)[None]
        inside = x0[0, 3] > 0
        for t in TIMESTEPS:
            ab = w.schedule.alpha_bar(t).float()
            eps = torch.randn(x0.shape, generator=gen)
            xt = ab.sqrt() * x0 + (1 - ab).sqrt() * eps
            with torch.no_grad():
                e = w.prior(xt, t, category=torch.tensor([c]))
            x0_hat = (xt - (1 - ab).sqrt() * e) / ab.sqrt()
            err = (x0_hat[0, :3] - x0[0, :3]).norm(dim=0)[inside].mean() * w.normaliser.scale[c] * 100
            row["prior"][str(t)] = {"position_error_cm": float(err),
                                    "mask_accuracy": float(((x0_hat[0, 3] > 0) == inside).float().mean())}
        rows.append(row)
        print(f"{row['sample']}: observed {row['observed_fraction']:.2f}, true U on the true mesh CD "
              f"{m_own['chamfer_cm']:.2f} cm IoU {m_own['iou']:.3f}, M IoU {row['panel_iou']:.3f}, "
              f"true U on the ISP mesh CD {m['chamfer_cm']:.2f} cm IoU {m['iou']:.3f}; G_rest CD "
              f"{row['rest']['chamfer_cm']:.2f} cm NC {row['rest']['normal_consistency']:.2f} dihedral "
              f"{row['rest']['dihedral_deg']:.0f} deg (true {row['rest']['true_dihedral_deg']:.0f}); prior x0 error "
              + ", ".join(f"t={t} {row['prior'][str(t)]['position_error_cm']:.1f} cm" for t in TIMESTEPS), flush=True)

    def med(get):
        return float(np.median([get(r) for r in rows]))

    summary = {"weights": str(w.root), "split": args.split, "front_only": args.front_only, "n": len(rows),
               "median_panel_iou": med(lambda r: r["panel_iou"]),
               "median_true_uv_on_true_mesh": {k: med(lambda r, k=k: r["true_uv_on_true_mesh"][k])
                                               for k in ("chamfer_cm", "iou", "normal_consistency")},
               "median_true_uv_on_isp_mesh": {k: med(lambda r, k=k: r["true_uv_on_isp_mesh"][k])
                                              for k in ("chamfer_cm", "iou", "normal_consistency")},
               "median_rest": {k: med(lambda r, k=k: r["rest"][k])
                               for k in ("chamfer_cm", "normal_consistency", "dihedral_deg", "true_dihedral_deg")},
               "median_prior_position_error_cm": {str(t): med(lambda r, t=t: r["prior"][str(t)]["position_error_cm"])
                                                  for t in TIMESTEPS},
               "per_category": per_category(rows),
               "samples": rows}
    for cat, m in summary["per_category"].items():
        print(f"{cat} ({m['n']}): median M IoU {m['panel_iou']:.3f}, true U on the true mesh IoU "
              f"{m['true_uv_on_true_mesh_iou']:.3f}, true U on the ISP mesh IoU {m['true_uv_on_isp_mesh_iou']:.3f} "
              f"CD {m['true_uv_on_isp_mesh_chamfer_cm']:.2f} cm")
    print(json.dumps({k: v for k, v in summary.items() if k != "samples"}))
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))
    return summary


def per_category(rows: list[dict]) -> dict[str, dict[str, float]]:
    """Medians per category of the mask IoU and of the two true-U garments' IoU and CD."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r["sample"].split("/")[0], []).append(r)
    fields = {"panel_iou": lambda r: r["panel_iou"],
              "true_uv_on_true_mesh_iou": lambda r: r["true_uv_on_true_mesh"]["iou"],
              "true_uv_on_isp_mesh_iou": lambda r: r["true_uv_on_isp_mesh"]["iou"],
              "true_uv_on_isp_mesh_chamfer_cm": lambda r: r["true_uv_on_isp_mesh"]["chamfer_cm"]}
    return {cat: {"n": len(mine), **{k: float(np.median([get(r) for r in mine])) for k, get in fields.items()}}
            for cat, mine in groups.items()}


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
