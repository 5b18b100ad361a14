"""Helpers shared by the console scripts: one-line errors and OmegaConf resolvers."""

from __future__ import annotations

import sys
from typing import Any, Callable, NoReturn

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


def register_resolvers() -> None:
    """Register dmap's OmegaConf resolvers (idempotent)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("dmap_examples_dir"):
        OmegaConf.register_new_resolver("dmap_examples_dir", _examples_dir)


def _examples_dir() -> str:
    from dmap.io import examples_dir

    return str(examples_dir())
