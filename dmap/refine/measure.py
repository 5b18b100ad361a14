"""Before/after numbers of the garment refiner on validation garments (``docs/refinement.md``).

Two steps, so the slow prior runs once::

    python -m dmap.refine.measure priors  OUT [--per-category 3] [--protocol learned]  # the prior's garments, cached
    python -m dmap.refine.measure refine  OUT [KEY=VALUE ...] [--name NAME]  # refine, score before and after
    python -m dmap.refine.measure body    OUT [KEY=VALUE ...] [--name NAME]  # a wrong body, refined

The ``body`` step perturbs each cached garment's (true) body with
``dmap.refine.body.perturb_body`` (seeded by the sample index), refines it with the body refiner
(``KEY=VALUE`` overrides its settings), and reports the body's vertex and 3D keypoint errors before
and after, and the garment refiner's CD with the perturbed, the refined and the true body.

The prior is the default garment prior (``garment_prior=disp_from_skinned``) without refinement, on
the observations of a protocol: ``ground_truth`` (default; ``experiment=ground_truth_mapping``,
every observation from the sample) or ``learned`` (the defaults: ground-truth front normals and body,
the shipped back-normal and mapping networks). ``KEY=VALUE`` overrides a garment-refiner setting
(``ndf.iterations=100``); the body is the observations' (the body refiner is not run). Scores are
:func:`dmap.evaluate.score`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, Sequence

__all__ = ["cache_priors", "refine_cached", "refine_body_cached", "main"]


PROTOCOLS = {"ground_truth": ["experiment=ground_truth_mapping", "body_refiner=none", "garment_refiner=none"],
             "learned": ["experiment=no_refine"]}
"""The overrides of each protocol's prior run (refinement off: it is what is measured)."""


def cache_priors(out: Path, data: str = "data/synth", per_category: int = 3, split: str = "val",
                 protocol: str = "ground_truth") -> list[Path]:
    """Run the prior on the first ``per_category`` garments of each category and cache the results.

    Returns:
        The cached files, ``OUT/<category>_<index>.npz`` (observations, prior garment, seconds;
        ``dmap.treefile``, no pickle).
    """
    from dataclasses import replace

    from dmap.cli.config import compose
    from dmap.io import load_context
    from dmap.pipeline import Pipeline
    from dmap.train.data import select_samples
    from dmap.treefile import save_tree, storable

    out.mkdir(parents=True, exist_ok=True)
    cfg = compose("reconstruct", PROTOCOLS[protocol])
    pipeline = Pipeline.from_config(cfg)
    samples = select_samples(data, split=split)
    taken: dict[str, int] = {}
    written = []
    for category, index, name, _ in samples.items:
        if taken.get(category, 0) >= per_category:
            continue
        taken[category] = taken.get(category, 0) + 1
        path = out / f"{category}_{index:06d}.npz"
        if path.exists():
            written.append(path)
            continue
        sample_path = Path(data) / category / name
        ctx = load_context(sample_path)
        start = time.perf_counter()
        result = pipeline.run(ctx)
        diagnostics = {k: v for k, v in result.prior.diagnostics.items() if storable(v)}  # not the guidance object
        record = {"sample": str(sample_path), "observations": result.observations,
                  "prior": replace(result.prior, diagnostics=diagnostics), "prior_seconds": time.perf_counter() - start}
        save_tree(path, record)
        print(f"{path.name}: prior in {record['prior_seconds']:.1f} s", flush=True)
        written.append(path)
    return written


def refine_cached(out: Path, overrides: Sequence[str] = (), name: str = "refine") -> list[dict[str, Any]]:
    """Refine every cached prior garment of ``out`` and score it before and after.

    Returns:
        One row per garment: ``category``, ``sample``, ``before`` and ``after`` (``score``),
        ``seconds`` of the refinement; also written to ``OUT/<name>.json``.
    """
    from dmap.evaluate import apply_settings, score
    from dmap.io import load_context
    from dmap.physics import drape_quality
    from dmap.refine.garment import pattern_rest_state, refine_garment
    from dmap.refine.settings import GarmentRefinerSettings
    from dmap.treefile import load_tree

    settings = apply_settings(GarmentRefinerSettings(), overrides)
    rows = []
    for path in sorted(out.glob("*.npz")):
        record = load_tree(path)
        ctx = load_context(record["sample"])
        start = time.perf_counter()
        refined = refine_garment(record["prior"], record["observations"], settings)
        seconds = time.perf_counter() - start
        row = {"category": record["observations"].category, "sample": record["sample"],
               "before": score(record["prior"].posed.mesh, ctx.ground_truth),
               "after": score(refined.posed.mesh, ctx.ground_truth), "seconds": seconds,
               "diagnostics": {k: v for k, v in refined.diagnostics.items() if k != "history"}}
        rest, _ = pattern_rest_state(record["prior"].rest.mesh)
        body = record["observations"].body
        for key, garment in (("before", record["prior"]), ("after", refined)):
            mesh = garment.posed.mesh
            quality = drape_quality(mesh.vertices, mesh.mesh_faces, body.vertices, body.faces, rest)
            row[key].update({k: quality[k] for k in ("penetration_fraction", "stretch_abs_mean")})
        rows.append(row)
        b, a = row["before"], row["after"]
        print(f"{path.stem}: CD {b['chamfer_cm']:.3f} -> {a['chamfer_cm']:.3f} cm, IoU {b['iou']:.4f} -> "
              f"{a['iou']:.4f}, NC {b['normal_consistency']:.4f} -> {a['normal_consistency']:.4f}, "
              f"{seconds:.1f} s", flush=True)
    (out / f"{name}.json").write_text(json.dumps(rows, indent=1, default=str))
    return rows


def refine_body_cached(out: Path, overrides: Sequence[str] = (), name: str = "body") -> list[dict[str, Any]]:
    """The body refiner on a perturbed body for every cached garment of ``out`` (ground-truth protocol).

    Returns:
        One row per garment: the body's mean vertex and 3D keypoint distances to the true body (cm)
        perturbed and refined, the garment refiner's CD (cm) with each body and the true one, the
        body refiner's seconds and kept iteration; also written to ``OUT/<name>.json``.
    """
    from dataclasses import replace

    from dmap.evaluate import apply_settings, score
    from dmap.io import load_context
    from dmap.refine.body import AnnyBody, perturb_body, refine_body
    from dmap.refine.garment import refine_garment
    from dmap.refine.settings import BodyRefineSettings, GarmentRefinerSettings
    from dmap.treefile import load_tree

    settings = apply_settings(BodyRefineSettings(), overrides)
    rows = []
    for path in sorted(out.glob("*.npz")):
        record = load_tree(path)
        obs, prior = record["observations"], record["prior"]
        ctx = load_context(record["sample"])
        truth = obs.body
        index = int(path.stem.rsplit("_", 1)[1])
        wrong = perturb_body(truth, rng=index)
        start = time.perf_counter()
        refined = refine_body(replace(obs, body=wrong), settings)
        seconds = time.perf_counter() - start
        anny = AnnyBody(truth)
        row = {"category": obs.category, "sample": record["sample"], "seconds": seconds,
               "kept_iteration": refined.diagnostics.get("kept_iteration"),
               "prior_cd": score(prior.posed.mesh, ctx.ground_truth)["chamfer_cm"]}
        for key, body in (("perturbed", wrong), ("refined", refined.body), ("true", truth)):
            if key != "true":
                row[f"{key}_vertex_cm"], row[f"{key}_keypoint_cm"] = _body_errors_cm(body, truth, anny)
            garment = refine_garment(prior, replace(obs, body=body), GarmentRefinerSettings())
            row[f"garment_cd_{key}_body"] = score(garment.posed.mesh, ctx.ground_truth)["chamfer_cm"]
        rows.append(row)
        print(f"{path.stem}: body {row['perturbed_vertex_cm']:.2f} -> {row['refined_vertex_cm']:.2f} cm "
              f"(keypoints {row['perturbed_keypoint_cm']:.2f} -> {row['refined_keypoint_cm']:.2f}); garment CD "
              f"prior {row['prior_cd']:.3f}, perturbed {row['garment_cd_perturbed_body']:.3f}, refined "
              f"{row['garment_cd_refined_body']:.3f}, true {row['garment_cd_true_body']:.3f}; {seconds:.1f} s",
              flush=True)
    (out / f"{name}.json").write_text(json.dumps(rows, indent=1, default=str))
    return rows


def _body_errors_cm(body: Any, truth: Any, anny: Any) -> tuple[float, float]:
    """Mean vertex and 3D keypoint distances (cm) of a body estimate to the true one (same mesh)."""
    import numpy as np
    import torch

    v, t = np.asarray(body.vertices, np.float64), np.asarray(truth.vertices, np.float64)
    kp = [anny.keypoints(torch.as_tensor(x)).numpy() for x in (v, t)]
    return (float(100 * np.linalg.norm(v - t, axis=1).mean()),
            float(100 * np.linalg.norm(kp[0] - kp[1], axis=1).mean()))


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("step", choices=("priors", "refine", "body"))
    parser.add_argument("out", type=Path)
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--per-category", type=int, default=3)
    parser.add_argument("--data", default="data/synth")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--protocol", choices=sorted(PROTOCOLS), default="ground_truth",
                        help="the observations of the cached priors (priors step)")
    parser.add_argument("--name", default="refine", help="the results file, OUT/<name>.json")
    args = parser.parse_args(argv)
    import torch

    torch.set_num_threads(args.threads)
    if args.step == "priors":
        cache_priors(args.out, args.data, args.per_category, protocol=args.protocol)
    elif args.step == "body":
        refine_body_cached(args.out, args.overrides, "body" if args.name == "refine" else args.name)
    else:
        refine_cached(args.out, args.overrides, args.name)


if __name__ == "__main__":
    main()
