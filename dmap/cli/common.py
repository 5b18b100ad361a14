"""Helpers shared by the console scripts: one-line errors, the Hydra job runner, literal overrides."""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, NoReturn, Sequence

from dmap.errors import DmapError


def fail(message: str, code: int = 1) -> NoReturn:
    """Print ``dmap: error: <message>`` on one line to stderr and exit with ``code``."""
    line = " ".join(str(message).split())
    print(f"dmap: error: {line}", file=sys.stderr)
    raise SystemExit(code)


def run_guarded(fn: Callable[[], Any]) -> Any:
    """Run ``fn``; turn dmap's own errors (and a few well-known ones) into one-line exits."""
    try:
        return fn()
    except DmapError as exc:
        fail(str(exc), exc.exit_code)
    except FileNotFoundError as exc:
        fail(f"file not found: {exc.filename or exc}; check the path", 1)
    except KeyboardInterrupt:
        fail("interrupted", 130)


HYDRA_VERSION_BASE = "1.3"
"""Hydra's ``version_base`` of every dmap job."""


def run_hydra_job(config_name: str, argv: Sequence[str], job: Callable[[Any], Any],
                  check: Callable[[Any], None] | None = None) -> None:
    """Run ``job(cfg)`` as a Hydra job on the config ``config_name`` of ``dmap_conf``.

    A single run composes the config once (Hydra's own ``hydra.main`` composes it twice, and a
    pre-flight check would make it three times): the composed config goes to ``check`` and, if it
    passes, to the job, which runs as Hydra runs one (its run directory, job log and
    ``HydraConfig``). A configuration error (unknown component, wrong type, a missing value, a
    bad setting) stops the command with one line before the run directory exists. Multirun
    (``-m``) and Hydra's own flags (``--cfg``, ``--help``) go to ``hydra.main``, which composes
    each job itself. After a failed job, Hydra's run directory is removed if it holds nothing but
    its log (with the folders above it that the run created); a single run whose run directory
    existed before loses only the log files the run added to it.

    Args:
        config_name: primary config (``reconstruct``, ``evaluate``).
        argv: the command line without the program name.
        job: called with the composed config of each job (without its ``hydra`` node), inside
            :func:`run_guarded`.
        check: raises a :class:`~dmap.errors.DmapError` for a config the job cannot run
            (e.g. :func:`dmap.cli.config.require_values`).
    """
    argv = list(argv)

    def task(cfg: Any, before: RunDirSnapshot | None = None) -> Any:
        try:
            return run_guarded(lambda: job(cfg))
        except BaseException:
            _remove_empty_run_dir(before)
            raise

    if not any(a in ("-m", "--multirun") or a.startswith("--") for a in argv):
        run_guarded(lambda: _run_once(config_name, argv, task, check))
        return

    import hydra

    from dmap.cli.config import CONFIG_MODULE, store_configs

    run_guarded(store_configs)
    sys.argv = [sys.argv[0], *argv]
    hydra.main(version_base=HYDRA_VERSION_BASE, config_path=f"pkg://{CONFIG_MODULE}", config_name=config_name)(task)()


def _run_once(config_name: str, overrides: Sequence[str], task: Callable[[Any], Any],
              check: Callable[[Any], None] | None) -> Any:
    """Compose ``config_name`` with ``overrides`` once, ``check`` it, and run ``task`` on it the way
    ``hydra.main`` runs a single job (``hydra.core.utils.run_job`` with the run directory
    ``hydra.run.dir``, job logging and callbacks).

    Raises:
        ConfigError: the config does not compose (one line).
    """
    from hydra import version
    from hydra._internal.callbacks import Callbacks
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.utils import configure_log, run_job
    from hydra.types import HydraContext, RunMode

    from dmap.cli.config import CONFIG_MODULE, check_overrides, one_line_config_error, store_configs
    from dmap.errors import ConfigError

    check_overrides(overrides, store_configs())
    version.setbase(HYDRA_VERSION_BASE)
    GlobalHydra.instance().clear()
    app = Hydra.create_main_hydra2(task_name=config_name,
                                   config_search_path=create_config_search_path(f"pkg://{CONFIG_MODULE}"))
    try:
        try:
            cfg = app.compose_config(config_name, list(overrides), run_mode=RunMode.RUN)
        except Exception as exc:  # hydra/omegaconf errors are multi-line; keep the first useful line
            raise ConfigError(one_line_config_error(exc)) from None
        if check is not None:
            check(cfg)
        configure_log(cfg.hydra.hydra_logging, cfg.hydra.verbose)
        if cfg.hydra.mode is None:
            cfg.hydra.mode = RunMode.RUN
        before = RunDirSnapshot.take(cfg)
        callbacks = Callbacks(cfg)
        callbacks.on_run_start(config=cfg, config_name=config_name)
        ret = run_job(hydra_context=HydraContext(config_loader=app.config_loader, callbacks=callbacks),
                      task_function=lambda job_cfg: task(job_cfg, before), config=cfg,
                      job_dir_key="hydra.run.dir", job_subdir_key=None)
        callbacks.on_run_end(config=cfg, config_name=config_name, job_return=ret)
        return ret.return_value  # raises the job's exception
    finally:
        GlobalHydra.instance().clear()  # a run in-process (a notebook, a test) leaves Hydra as it found it


@dataclass(frozen=True)
class RunDirSnapshot:
    """What existed of a single run's directory before the run (for the cleanup after a failure).

    Attributes:
        path: the run directory, absolute.
        logs: names of the ``.log`` files it held; ``None`` when it did not exist.
        top: the highest folder of ``path`` (itself or one above it) that did not exist, or ``None``.
    """

    path: Path
    logs: frozenset[str] | None
    top: Path | None

    @classmethod
    def take(cls, cfg: Any) -> "RunDirSnapshot | None":
        """The snapshot of ``cfg.hydra.run.dir``, or ``None`` when it does not resolve yet."""
        try:
            path = Path(str(cfg.hydra.run.dir)).absolute()
        except Exception:
            return None
        top, p = None, path
        while not p.exists() and p != p.parent:
            top, p = p, p.parent
        logs = frozenset(q.name for q in path.glob("*.log")) if path.is_dir() else None
        return cls(path, logs, top)


def _remove_empty_run_dir(before: RunDirSnapshot | None = None) -> None:
    """After a failure, remove Hydra's run directory if it holds nothing but its log file, and the
    folders above it that the run created (``before``); from a run directory that existed before
    the run, remove only the log files the run added."""
    import shutil

    from hydra.core.hydra_config import HydraConfig

    try:
        run_dir = Path(HydraConfig.get().runtime.output_dir).absolute()
    except Exception:
        return
    if not run_dir.is_dir():
        return
    if before is not None and before.path == run_dir and before.logs is not None:
        for log in run_dir.glob("*.log"):
            if log.name not in before.logs:
                log.unlink(missing_ok=True)
        return
    if all(p.suffix == ".log" for p in run_dir.iterdir()):
        shutil.rmtree(run_dir, ignore_errors=True)
        if before is not None and before.path == run_dir and before.top is not None:
            p = run_dir.parent
            while p != before.top.parent and p.is_dir() and not any(p.iterdir()):
                p.rmdir()
                p = p.parent


def quote_override(key: str, value: Any) -> str:
    """A ``key=value`` Hydra override whose value is taken literally (quoted where it must be).

    Args:
        key: dotted config key.
        value: a string, number, bool, ``None`` or a list of those.

    Returns:
        e.g. ``title="DISP prior (front, back)"``, ``categories=[skirt,shirt]``, ``per_category=3``.
    """
    return f"{key}={_override_value(value)}"


_PLAIN = re.compile(r"^[A-Za-z0-9_./@:+-]+$")


def _override_value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_override_value(v) for v in value) + "]"
    text = str(value)
    if _PLAIN.match(text) and text.lower() not in ("null", "true", "false"):
        return text
    if '"' not in text:
        return f'"{text}"'
    return "'" + text.replace("'", "\\'") + "'"
