"""``dmap-train``: train the DISP networks (ISP and the UV diffusion prior) and bundle them.

Usage::

    dmap-train task=isp data.root=data/synth out_dir=runs/isp isp.steps=2000   # ISP (paper Sec. 3.1)
    dmap-train task=prior data.root=data/synth out_dir=runs/prior              # UV prior (Sec. 3.2)
    dmap-train task=bundle bundle.isp_run=runs/isp bundle.prior_run=runs/prior bundle.name=disp-v3
    dmap-train task=back_normals data.root=data/synth back_normals.steps=6000   # N_B (Sec. 4.1)
    dmap-train task=mapping data.root=data/synth mapping.variant=diffusion      # C, D^g (Sec. 4.2)
    dmap-train task=image_bundle image_bundle.back_normals_run=runs/back_normals \
        image_bundle.mapping_run=runs/mapping image_bundle.name=mapping-v5
    dmap-train task=photo data.root=data/synth out_dir=runs/photo                # photo network (issue 21)
    dmap-train task=photo_bundle data.root=data/synth photo_bundle.run=runs/photo photo_bundle.name=photo-v1

Rerunning the same command continues from the run folder's checkpoint (with the samples recorded
in its ``run.json``); ``resume=false`` starts afresh. ``prior.device=auto`` trains the prior on CUDA
when there is one. Configuration errors are reported on one line with exit code 2 before anything
is written; run-time errors (no data, damaged checkpoint) on one line with exit code 1. The
settings are ``dmap.train.settings.TrainSettings``, the tasks ``dmap.train.tasks`` (callable
without Hydra); see ``docs/training.md``.
"""

from __future__ import annotations

import sys
from typing import Any, Sequence

from dmap.cli.common import run_guarded
from dmap.errors import ConfigError

CONFIG_NAME = "train"


def _store_schema() -> None:
    from hydra.core.config_store import ConfigStore

    from dmap.train.settings import TrainSettings

    ConfigStore.instance().store(name="train_schema", node=TrainSettings, provider="dmap")


def settings_from_cfg(cfg: Any) -> Any:
    """The composed config as a ``TrainSettings`` (raises :class:`ConfigError` on one line)."""
    from omegaconf import OmegaConf

    from dmap.cli.config import one_line_config_error
    from dmap.train.settings import Task

    try:
        if OmegaConf.is_missing(cfg, "task"):
            raise ConfigError("missing required value task: set it on the command line, e.g. "
                              f"task=isp (one of {', '.join(t.value for t in Task)})")
        bundles = (Task.bundle, Task.image_bundle)
        if cfg.task not in bundles and OmegaConf.is_missing(cfg.data, "root"):
            raise ConfigError("missing required value data.root: set it on the command line, e.g. "
                              "data.root=data/synth")
        if cfg.task in bundles and OmegaConf.is_missing(cfg.data, "root"):
            cfg = cfg.copy()
            cfg.data.root = ""  # not used by task=bundle
        return OmegaConf.to_object(cfg)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(one_line_config_error(exc)) from None


def run(cfg: Any) -> Any:
    """Runs the task of a composed config (``dmap.train.tasks.run_task``)."""
    from omegaconf import OmegaConf

    from dmap.train.tasks import run_task

    return run_task(settings_from_cfg(cfg), OmegaConf.to_yaml(cfg))


def _preflight(argv: Sequence[str]) -> None:
    """Composes the overrides and checks them, and the data, before Hydra starts."""
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from dmap.cli.config import CONFIG_MODULE, one_line_config_error
    from dmap.train import runs
    from dmap.train.settings import Task, validate
    from dmap.train.tasks import check_device

    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
            cfg = compose(config_name=CONFIG_NAME, overrides=list(argv))
    except Exception as exc:
        raise ConfigError(one_line_config_error(exc)) from None
    finally:
        GlobalHydra.instance().clear()
    s = settings_from_cfg(cfg)
    validate(s)
    if s.task == Task.prior:
        check_device(s.prior.device)
    if s.task in (Task.isp, Task.prior):  # the image tasks write their own run record
        out = runs.default_out_dir(s)
        fresh = not (out / runs.RUN_FILE).is_file() or not s.resume
        if fresh and s.data.sample_list is not None:
            runs.frozen_samples(s)  # fails early on a missing sample
        elif fresh:
            runs.prepare_run(s, out)  # fails early on no data


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)
    _store_schema()
    if not any(a in ("-m", "--multirun") for a in argv) and not any(a.startswith("--") for a in argv):
        run_guarded(lambda: _preflight(argv))

    import hydra

    from dmap.cli.config import CONFIG_MODULE

    @hydra.main(version_base="1.3", config_path=f"pkg://{CONFIG_MODULE}", config_name=CONFIG_NAME)
    def _task(cfg: Any) -> None:
        run_guarded(lambda: run(cfg))

    saved = sys.argv
    sys.argv = [saved[0] if saved else "dmap-train", *argv]
    try:
        _task()
    finally:
        sys.argv = saved


if __name__ == "__main__":
    main()
