"""``dmap-evaluate``: score a reconstruction configuration on a dataset, resumably, in shards.

Usage::

    dmap-evaluate data=data/synth output_dir=results/main                    # the defaults on the test split
    dmap-evaluate data=data/synth per_category=20 output_dir=results/disp garment_prior=disp
    dmap-evaluate data=data/synth split=val categories=[shirt,open_shirt] experiment=front_normal_only
    dmap-evaluate -m data=data/synth experiment=no_refine,ndf_only             # a sweep, one folder per job
    dmap-evaluate -m hydra/launcher=joblib hydra.launcher.n_jobs=2 data=data/synth \
        output_dir=results/main shard=0,1 num_shards=2                       # two workers, one table

The configuration is ``dmap-reconstruct``'s (``conf/evaluate.yaml`` includes it), so every stage,
experiment and pipeline override works the same way, plus the keys that choose the samples
(``data``, required; ``split``: train, val, test or all; ``categories``; ``per_category``, 0: all),
the shard (``shard`` of ``num_shards``), ``report_only``, ``overwrite`` and ``title``. Each
sample's record goes to ``<output_dir>/samples/<category>_<index:06d>.json`` as it is made; a
rerun skips the samples that have one, and the run that leaves no chosen sample without a record
writes ``samples.csv``, ``results.json``, ``results.md`` and ``plots/`` (``docs/evaluation.md``).
The folder's ``run.json`` holds the run key (``dmap.evaluation.runkey``); a run with another key
is refused unless ``overwrite=true``.

The earlier form ``dmap-evaluate --data D --split S --per-category N --categories a b --out O
--title T -- OVERRIDES`` is still accepted (``docs/results.md`` records its commands that way): it is
translated into the overrides above.
"""

from __future__ import annotations

import argparse
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from dmap.cli.common import fail, quote_override, run_hydra_job
from dmap.cli.reconstruct import with_run_dir_in_output_dir

CONFIG_NAME = "evaluate"
SAMPLE_KEYS = ("data", "split", "categories", "per_category", "title", "output_dir", "shard", "num_shards",
               "report_only", "overwrite")
"""Keys of ``conf/evaluate.yaml`` that choose the samples, the shard and the output, not the reconstruction."""
SPLITS = ("train", "val", "test", "all")
"""``dmap.synth.dataset.SPLITS`` and ``all`` (every split)."""


@dataclass(frozen=True)
class SampleChoice:
    """The checked sample keys of a composed ``evaluate`` config."""

    split: str
    per_category: int
    categories: list[str] | None
    shard: int
    num_shards: int
    report_only: bool


def run(cfg: Any, overrides: Sequence[str] = ()) -> Path:
    """Evaluate the pipeline of a composed ``evaluate`` config on its shard; returns the results folder.

    Args:
        cfg: the composed config.
        overrides: the command-line overrides (those of the reconstruction make the default title).

    Raises:
        InputError: no samples, no results to report, or none of the chosen samples could be scored.
        ConfigError: the output folder holds results of another run key.
    """
    from dmap.cli.config import require_values, store_configs
    from dmap.errors import InputError
    from dmap.evaluation.report import collect
    from dmap.evaluation.runkey import run_key
    from dmap.evaluation.runner import evaluate_shard
    from dmap.evaluation.samples import choose_refs, shard
    from dmap.evaluation.store import ResultsFolder
    from dmap.pipeline import Pipeline

    registry = store_configs()
    require_values(cfg, ["output_dir"])
    choice = sample_choice(cfg)
    refs = choose_refs(str(cfg.data), choice.split, choice.per_category, choice.categories)
    key = run_key(cfg)
    folder = ResultsFolder(str(cfg.output_dir))
    where = f"shard {choice.shard} of {choice.num_shards}" if choice.num_shards > 1 else "run"
    if choice.report_only:
        stored = folder.stored_run()
        if stored is None:
            raise InputError(f"{folder.root} holds no dmap-evaluate results to report; run without report_only first")
        folder.claim(key)  # refuses another key
    else:
        discarded = folder.claim(key, bool(cfg.overwrite))
        if discarded:
            _log(f"discarded the results of another run key in {folder.root}")
        mine = shard(refs, choice.shard, choice.num_shards)
        _log(f"{where}: {len(mine)} of {len(refs)} samples, run key {key.short}, results in {folder.root}")
        done = evaluate_shard(lambda: Pipeline.from_config(cfg, registry), mine, folder, key.digest,
                              int(cfg.seed), log=_log)
        _log(f"{where}: {done.evaluated} evaluated, {done.resumed} already done, {done.unreadable} unreadable, "
             f"{done.failed} failed")
    rows = collect(folder, refs, key.digest)
    missing = sum(r.status == "missing" for r in rows)
    if missing and not choice.report_only:
        _log(f"{missing} of {len(rows)} chosen samples have no result yet; the shard that finishes last writes "
             "the report (or run again with report_only=true)")
        return folder.root
    _report(cfg, choice, key, folder, rows, overrides)
    return folder.root


def _report(cfg: Any, choice: SampleChoice, key: Any, folder: Any, rows: Sequence[Any], overrides: Sequence[str]) -> None:
    """Write and print the report of the chosen samples' rows.

    Raises:
        InputError: none of them could be scored (after the report is written).
    """
    from omegaconf import OmegaConf

    from dmap.errors import InputError
    from dmap.evaluation.report import prior_rows, write_report
    from dmap.evaluation.store import PRIOR_FOLDER, ResultsFolder
    from dmap.registry import STAGES

    reconstruction = [o for o in overrides if _key(o) not in SAMPLE_KEYS and not _key(o).startswith("hydra")]
    title = cfg.title or (" ".join(reconstruction) or "defaults")
    chosen = {s: cfg[s].name for s in STAGES}
    chosen["pipeline"] = OmegaConf.to_container(cfg.pipeline)
    config = {"overrides": reconstruction, "stages": chosen, "data": str(cfg.data), "split": choice.split,
              "categories": choice.categories, "per_category": choice.per_category}
    counts = {s: sum(r.status == s for r in rows) for s in ("ok", "unreadable", "failed", "missing")}
    about = (f"Run key `{key.short}`; data `{cfg.data}`, split `{choice.split}`"
             + (f", at most {choice.per_category} per category" if choice.per_category else "")
             + f"; {len(rows)} samples chosen: {counts['ok']} scored, {counts['unreadable']} unreadable, "
             f"{counts['failed']} failed" + (f", {counts['missing']} without a result yet" if counts["missing"] else "") + ".")
    write_report(folder, rows, title, about, config, key.digest)
    print((folder.root / "results.md").read_text())
    before = prior_rows(rows)
    if before is not None:  # the same garments before refinement, as experiment=no_refine scores them
        prior = ResultsFolder(folder.root / PRIOR_FOLDER)
        write_report(prior, before, f"{title}: the garment prior's garment, before refinement",
                     about + " The garments of the garment prior, before refinement, in the same runs.",
                     {**config, "stage": "garment_prior"}, key.digest)
        _log(f"the garment prior's garments before refinement: {prior.root / 'results.md'}")
    if counts["ok"] == 0:
        reasons = sorted({(r.record or {}).get("error") or r.status for r in rows})
        raise InputError(f"none of the {len(rows)} chosen samples could be scored ({reasons[0]}"
                         + (f", and {len(reasons) - 1} other reasons" if len(reasons) > 1 else "") + f"); see {folder.root / 'samples.csv'}")
    if counts["ok"] < len(rows):
        _log(f"{len(rows) - counts['ok']} of {len(rows)} chosen samples were not scored (see the table's last section "
             f"and {folder.root / 'samples.csv'})")


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def sample_choice(cfg: Any) -> SampleChoice:
    """The checked sample keys of a composed ``evaluate`` config.

    Raises:
        ConfigError: a missing ``data`` or stage, an unknown split, a ``per_category`` that is not a
            count, ``categories`` that is not a list, a shard outside ``[0, num_shards)``.
    """
    from omegaconf import OmegaConf

    from dmap.cli.config import require_values
    from dmap.errors import ConfigError
    from dmap.registry import STAGES

    require_values(cfg, ["data", *STAGES])
    if cfg.split not in SPLITS:
        raise ConfigError(f"split is {cfg.split!r}; use one of {', '.join(SPLITS)}")
    counts = {}
    for name, rule in (("per_category", "a number of samples (0: all)"), ("shard", "a shard number"),
                       ("num_shards", "a number of shards")):
        try:
            counts[name] = int(cfg[name])
        except (TypeError, ValueError):
            raise ConfigError(f"{name} is {cfg[name]!r}; give {rule}") from None
    if counts["per_category"] < 0:
        raise ConfigError(f"per_category is {counts['per_category']}; give a number of samples (0: all)")
    if counts["num_shards"] < 1 or not 0 <= counts["shard"] < counts["num_shards"]:
        raise ConfigError(f"shard={counts['shard']} num_shards={counts['num_shards']}: the shard must be one of "
                          "0 .. num_shards - 1, e.g. shard=0,1 num_shards=2 with -m")
    if cfg.categories is not None and not OmegaConf.is_list(cfg.categories):
        raise ConfigError(f"categories is {cfg.categories!r}; give a list, e.g. categories=[skirt,shirt]")
    categories = None if cfg.categories is None else [str(c) for c in cfg.categories]
    return SampleChoice(str(cfg.split), counts["per_category"], categories, counts["shard"], counts["num_shards"],
                        bool(cfg.report_only))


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


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # a SIGTERM stops the run as Ctrl-C does: the launcher's workers are ended


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)
    signal.signal(signal.SIGTERM, _interrupt)
    if _uses_legacy_options(argv):
        argv = legacy_overrides(argv)
    argv = with_run_dir_in_output_dir(argv)  # a single run's log goes with its results

    def job(cfg: Any) -> Path:
        from hydra.core.hydra_config import HydraConfig

        return run(cfg, list(HydraConfig.get().overrides.task))

    try:
        run_hydra_job(CONFIG_NAME, argv, job, check=sample_choice)
    except KeyboardInterrupt:  # a multirun's launcher (its workers already ended by joblib)
        fail("interrupted", 130)


if __name__ == "__main__":
    main()
