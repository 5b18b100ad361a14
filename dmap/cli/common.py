"""Helpers shared by the console scripts: one-line errors, the Hydra job runner, literal overrides."""

from __future__ import annotations

import re
import sys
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


def run_hydra_job(config_name: str, argv: Sequence[str], job: Callable[[Any], Any],
                  check: Callable[[Any], None] | None = None) -> None:
    """Run ``job(cfg)`` as a Hydra job on the config ``config_name`` of ``dmap_conf``.

    Before Hydra starts (and creates its run directory), the same overrides are composed once with
    the compose API and given to ``check``, so that a configuration error (unknown component, wrong
    type, a missing value, a bad setting) stops the command with one line and writes nothing.
    Multirun (``-m``) and Hydra's own flags (``--cfg``, ``--help``) go to Hydra directly. After a
    failed job, Hydra's run directory is removed if it holds nothing but its log.

    Args:
        config_name: primary config (``reconstruct``, ``evaluate``).
        argv: the command line without the program name.
        job: called with the composed config of each job, inside :func:`run_guarded`.
        check: raises a :class:`~dmap.errors.DmapError` for a config the job cannot run
            (e.g. :func:`dmap.cli.config.require_values`).
    """
    argv = list(argv)
    from dmap.cli.config import CONFIG_MODULE, compose, store_configs

    if not any(a in ("-m", "--multirun") or a.startswith("--") for a in argv):
        cfg = run_guarded(lambda: compose(config_name, argv))
        if check is not None:
            run_guarded(lambda: check(cfg))

    import hydra

    run_guarded(store_configs)

    @hydra.main(version_base="1.3", config_path=f"pkg://{CONFIG_MODULE}", config_name=config_name)
    def _task(cfg: Any) -> None:
        try:
            run_guarded(lambda: job(cfg))
        except BaseException:
            _remove_empty_run_dir()
            raise

    sys.argv = [sys.argv[0], *argv]
    _task()


def _remove_empty_run_dir() -> None:
    """After a failure, remove Hydra's run directory if it holds nothing but its log file."""
    import shutil
    from pathlib import Path

    from hydra.core.hydra_config import HydraConfig

    try:
        run_dir = Path(HydraConfig.get().runtime.output_dir)
    except Exception:
        return
    if run_dir.is_dir() and all(p.suffix == ".log" for p in run_dir.iterdir()):
        shutil.rmtree(run_dir, ignore_errors=True)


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
