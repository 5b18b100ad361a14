"""``dmap-synth``: generate synthetic samples, resumably.

Usage::

    dmap-synth out_dir=data/synth count=300 workers=2          # 300 per category
    dmap-synth categories=[skirt] count=10 seed=1
    dmap-synth --fixture tests/fixtures/synth                  # the tiny test fixture

A rerun with the same settings skips the samples that exist (each is written atomically), so an
interrupted run continues where it stopped. Failed samples are listed in ``failures.jsonl``.
"""

from __future__ import annotations

import signal
import sys
from typing import Any, Sequence

from dmap.cli.common import fail, run_guarded


def _store_schema() -> None:
    from hydra.core.config_store import ConfigStore

    from dmap.synth.generate import SynthConfig

    ConfigStore.instance().store(name="synth_schema", node=SynthConfig, provider="dmap")


def run(cfg: Any) -> dict:
    """Run a batch from a composed config."""
    from omegaconf import OmegaConf

    from dmap.synth.generate import SynthConfig, run_batch

    data = OmegaConf.to_container(cfg, resolve=True)
    data.pop("hydra", None)
    config = SynthConfig(**data)
    config.validate()
    summary = run_batch(config)
    print(f"dmap-synth: {summary}")
    if summary["failed"]:
        fail(f"{summary['failed']} samples failed; see {config.out_dir}/failures.jsonl", 1)
    return summary


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # a SIGTERM stops the run as Ctrl-C does: the worker pool is terminated


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)
    signal.signal(signal.SIGTERM, _interrupt)
    if argv[:1] == ["--fixture"]:
        if len(argv) != 2:
            fail("usage: dmap-synth --fixture <folder>", 2)
        from dmap.synth.generate import fixture_config, run_batch

        run_guarded(lambda: print(run_batch(fixture_config(argv[1]))))
        return
    from dmap.cli.config import CONFIG_MODULE

    _store_schema()
    if not any(a.startswith("-") for a in argv):
        from hydra import compose, initialize_config_module

        def preflight() -> None:
            from omegaconf import OmegaConf

            from dmap.cli.config import one_line_config_error
            from dmap.errors import ConfigError
            from dmap.synth.generate import SynthConfig

            try:
                with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
                    cfg = compose(config_name="synth", overrides=argv)
            except Exception as exc:
                raise ConfigError(one_line_config_error(exc)) from None
            data = OmegaConf.to_container(cfg, resolve=True)
            SynthConfig(**data).validate()

        run_guarded(preflight)
        from hydra.core.global_hydra import GlobalHydra

        GlobalHydra.instance().clear()

    import hydra

    @hydra.main(version_base="1.3", config_path=f"pkg://{CONFIG_MODULE}", config_name="synth")
    def _task(cfg: Any) -> None:
        run_guarded(lambda: run(cfg))

    sys.argv = [sys.argv[0], *argv]
    _task()


if __name__ == "__main__":
    main()
