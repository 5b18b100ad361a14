"""Helpers shared by the console scripts: one-line errors."""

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
