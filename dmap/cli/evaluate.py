"""``dmap-evaluate``: score a reconstruction configuration on a synthetic dataset split.

Usage::

    dmap-evaluate --data data/synth --split test --out results/oracle
    dmap-evaluate --data data/synth --split test --per-category 20 --out results/disp -- garment_prior=disp
    dmap-evaluate --data data/synth --out results/front -- experiment=front_normal_only garment_prior=nearest_fill

Everything after ``--`` is a ``dmap-reconstruct`` override (stages, experiments, settings). Writes
``results.json`` and ``results.md`` (per-category medians of CD in cm, IoU, NC) into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from dmap.cli.common import run_guarded


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)
    overrides: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, overrides = argv[:cut], argv[cut + 1:]
    parser = argparse.ArgumentParser(prog="dmap-evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset folder written by dmap-synth")
    parser.add_argument("--split", default="test", choices=["train", "val", "test", "all"])
    parser.add_argument("--categories", nargs="*", default=None)
    parser.add_argument("--per-category", type=int, default=0, help="at most this many samples per category (0: all)")
    parser.add_argument("--out", required=True, help="folder for results.json and results.md")
    parser.add_argument("--title", default=None)
    args = parser.parse_args(argv)

    def work() -> None:
        from omegaconf import OmegaConf

        from dmap.cli.config import compose, pipeline_from_config, require_values, store_configs
        from dmap.evaluate import choose_samples, evaluate_pipeline, markdown_table, summarise, write_results
        from dmap.registry import STAGES

        registry = store_configs()
        cfg = compose("reconstruct", overrides, registry)
        require_values(cfg, list(STAGES))
        samples = choose_samples(args.data, args.split, args.per_category, args.categories)
        pipeline = pipeline_from_config(cfg, registry)
        results = evaluate_pipeline(pipeline, samples, log=lambda s: print(s, file=sys.stderr))
        title = args.title or (" ".join(overrides) or "defaults")
        chosen_cfg = {s: cfg[s].name for s in STAGES}
        chosen_cfg["pipeline"] = OmegaConf.to_container(cfg.pipeline)
        write_results(results, args.out, title, {"overrides": overrides, "stages": chosen_cfg,
                                                 "data": str(args.data), "split": args.split})
        print(markdown_table(summarise(results), title))

    run_guarded(work)


if __name__ == "__main__":
    main()
