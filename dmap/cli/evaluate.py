"""``dmap-evaluate``: score a reconstruction configuration on a synthetic dataset split.

Usage::

    dmap-evaluate data=data/synth output_dir=results/oracle garment_prior=oracle
    dmap-evaluate data=data/synth per_category=20 output_dir=results/disp garment_prior=disp
    dmap-evaluate data=data/synth split=val categories=[shirt,open_shirt] experiment=front_normal_only
    dmap-evaluate -m data=data/synth garment_prior=oracle,nearest_fill     # a sweep, one folder per job

The configuration is ``dmap-reconstruct``'s (``conf/evaluate.yaml`` includes it), so every stage,
experiment and pipeline override works the same way, plus the keys that choose the samples:
``data`` (required), ``split`` (train, val, test, all), ``categories``, ``per_category`` (0: all)
and ``title``. Writes ``results.json`` and ``results.md`` (per-category medians of CD in cm, IoU,
NC) into ``output_dir`` (default: Hydra's run directory).

The earlier form ``dmap-evaluate --data D --split S --per-category N --categories a b --out O
--title T -- OVERRIDES`` is still accepted (``docs/results.md`` records its commands that way): it is
translated into the overrides above.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Sequence

from dmap.cli.common import quote_override, run_hydra_job

CONFIG_NAME = "evaluate"
SAMPLE_KEYS = ("data", "split", "categories", "per_category", "title", "output_dir")
"""Keys of ``conf/evaluate.yaml`` that choose the samples and the output, not the reconstruction."""
SPLITS = ("train", "val", "test", "all")
"""``dmap.synth.dataset.SPLITS`` and ``all`` (every split)."""


def run(cfg: Any, overrides: Sequence[str] = ()) -> Path:
    """Evaluate the pipeline of a composed ``evaluate`` config; returns the results folder.

    Args:
        cfg: the composed config.
        overrides: the command-line overrides, recorded with the results (those of the
            reconstruction also make the default title).
    """
    from omegaconf import OmegaConf

    from dmap.cli.config import require_values, store_configs
    from dmap.evaluate import choose_samples, evaluate_pipeline, markdown_table, summarise, write_results
    from dmap.pipeline import Pipeline
    from dmap.registry import STAGES

    registry = store_configs()
    require_values(cfg, ["output_dir"])
    split, per_category, categories = sample_choice(cfg)
    samples = choose_samples(str(cfg.data), split, per_category, categories)
    pipeline = Pipeline.from_config(cfg, registry)
    results = evaluate_pipeline(pipeline, samples, log=lambda s: print(s, file=sys.stderr), seed=int(cfg.seed))
    reconstruction = [o for o in overrides if _key(o) not in SAMPLE_KEYS and not _key(o).startswith("hydra.")]
    title = cfg.title or (" ".join(reconstruction) or "defaults")
    chosen = {s: cfg[s].name for s in STAGES}
    chosen["pipeline"] = OmegaConf.to_container(cfg.pipeline)
    out = write_results(results, str(cfg.output_dir), title, {"overrides": reconstruction, "stages": chosen,
                                                               "data": str(cfg.data), "split": cfg.split})
    print(markdown_table(summarise(results), title))
    return out


def sample_choice(cfg: Any) -> tuple[str, int, list[str] | None]:
    """The checked ``(split, per_category, categories)`` of a composed ``evaluate`` config.

    Raises:
        ConfigError: a missing ``data`` or stage, an unknown split, a ``per_category`` that is not a
            count, ``categories`` that is not a list.
    """
    from omegaconf import OmegaConf

    from dmap.cli.config import require_values
    from dmap.errors import ConfigError
    from dmap.registry import STAGES

    require_values(cfg, ["data", *STAGES])
    if cfg.split not in SPLITS:
        raise ConfigError(f"split is {cfg.split!r}; use one of {', '.join(SPLITS)}")
    try:
        per_category = int(cfg.per_category)
    except (TypeError, ValueError):
        raise ConfigError(f"per_category is {cfg.per_category!r}; give a number of samples (0: all)") from None
    if cfg.categories is not None and not OmegaConf.is_list(cfg.categories):
        raise ConfigError(f"categories is {cfg.categories!r}; give a list, e.g. categories=[skirt,shirt]")
    categories = None if cfg.categories is None else [str(c) for c in cfg.categories]
    return str(cfg.split), per_category, categories


def _key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def legacy_overrides(argv: Sequence[str]) -> list[str]:
    """Translate the earlier ``--data ... -- OVERRIDES`` command line into Hydra overrides.

    Args:
        argv: a command line that uses at least one of the earlier options.

    Returns:
        the equivalent overrides of ``conf/evaluate.yaml``, the reconstruction's last.
    """
    argv = list(argv)
    overrides: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, overrides = argv[:cut], argv[cut + 1:]
    parser = argparse.ArgumentParser(prog="dmap-evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="dataset folder written by dmap-synth")
    parser.add_argument("--split", default="test", choices=SPLITS)
    parser.add_argument("--categories", nargs="*", default=None)
    parser.add_argument("--per-category", type=int, default=0, help="at most this many samples per category (0: all)")
    parser.add_argument("--out", required=True, help="folder for results.json and results.md")
    parser.add_argument("--title", default=None)
    args = parser.parse_args(argv)
    chosen = {"data": args.data, "split": args.split, "per_category": args.per_category, "output_dir": args.out}
    if args.categories is not None:
        chosen["categories"] = args.categories
    if args.title is not None:
        chosen["title"] = args.title
    chosen["hydra.run.dir"] = args.out  # Hydra's log goes with the results, not into ./outputs
    return [quote_override(k, v) for k, v in chosen.items()] + overrides


def _uses_legacy_options(argv: Sequence[str]) -> bool:
    options = ("--data", "--split", "--categories", "--per-category", "--out", "--title")
    return any(a.split("=", 1)[0] in options for a in argv)


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if _uses_legacy_options(argv):
        argv = legacy_overrides(argv)

    def job(cfg: Any) -> Path:
        from hydra.core.hydra_config import HydraConfig

        return run(cfg, list(HydraConfig.get().overrides.task))

    run_hydra_job(CONFIG_NAME, argv, job, check=sample_choice)


if __name__ == "__main__":
    main()
