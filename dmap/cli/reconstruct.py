"""``dmap-reconstruct``: reconstruct garment, pattern and body from one input.

Usage::

    dmap-reconstruct                                   # the shipped synthetic example
    dmap-reconstruct input=photo.png output_dir=out/   # your own input
    dmap-reconstruct experiment=no_refine              # an ablation overlay
    dmap-reconstruct -m experiment=full,no_refine      # a sweep (Hydra multirun)

Any Hydra override works. With ``output_dir=...`` (and no ``hydra.run.dir=...``) Hydra's job log
(``reconstruct.log``) goes into the output folder, so a run writes nothing else.
Configuration errors (unknown plugin, wrong type, missing required value)
are reported on one line with exit code 2 before anything is written; run-time errors on one line
with exit code 1, leaving no partial output.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Sequence

from dmap.cli.common import fail, run_hydra_job

CONFIG_NAME = "reconstruct"


def run(cfg: Any) -> Path:
    """Run the reconstruction described by a composed config; returns the output directory."""
    from omegaconf import OmegaConf

    from dmap.cli.config import require_values, store_configs
    from dmap.evaluate import score
    from dmap.io import load_context, write_reconstruction
    from dmap.pipeline import Pipeline
    from dmap.registry import STAGES

    registry = store_configs()
    require_values(cfg, ["input", "output_dir", *STAGES])
    out_dir = Path(str(cfg.output_dir))
    # Hydra's own files in its run directory (the job log, .hydra/) do not count as results
    if out_dir.exists() and any(p for p in out_dir.iterdir() if not p.name.startswith(".") and p.suffix != ".log") \
            and not cfg.overwrite:
        fail(f"output directory {out_dir} is not empty; choose another output_dir or pass overwrite=true", 2)
    ctx = load_context(str(cfg.input), registry, seed=int(cfg.seed))
    pipeline = Pipeline.from_config(cfg, registry)
    result = pipeline.run(ctx, log=lambda line: print(line, file=sys.stderr))
    metrics = None if ctx.ground_truth is None else score(result.garment.mesh, ctx.ground_truth, body=result.body)
    write_reconstruction(result, out_dir, config_yaml=OmegaConf.to_yaml(cfg, resolve=False), metrics=metrics,
                         photo=ctx.input)
    print(f"wrote {out_dir}")
    return out_dir


def with_run_dir_in_output_dir(argv: Sequence[str]) -> list[str]:
    """The command line with ``hydra.run.dir=${output_dir}`` added when a single run chooses its
    ``output_dir`` and not its run directory: Hydra's job log then goes into the output folder and
    nothing (no ``outputs/<date>/<time>/``) into the working directory."""
    argv = list(argv)
    chosen = any(a.lstrip("+").startswith("output_dir=") for a in argv)
    own = any(a.lstrip("+").startswith("hydra.run") or a in ("-m", "--multirun") for a in argv)
    return [*argv, "hydra.run.dir=${output_dir}"] if chosen and not own else argv


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    from dmap.cli.config import require_values
    from dmap.registry import STAGES

    run_hydra_job(CONFIG_NAME, with_run_dir_in_output_dir(sys.argv[1:] if argv is None else argv), run,
                  check=lambda cfg: require_values(cfg, ["input", *STAGES]))


if __name__ == "__main__":
    main()
