"""Shared fixtures. Tests never depend on the working directory or on a user's plugins."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# Keep caches of the body model and warp kernels inside the repository's ignored cache folder so
# that CI and developers share the compact, rebuilt-once files.
os.environ.setdefault("ANNY_CACHE_DIR", str(REPO / ".cache" / "anny"))
os.environ.setdefault("WARP_CACHE_PATH", str(REPO / ".cache" / "warp"))

# A user's third-party plugins never take part, in this process or in the console scripts the tests
# start (they inherit the environment); a test that wants autoload removes the variable itself.
from dmap.registry import AUTOLOAD_ENV  # noqa: E402  (after the cache folders are set)

os.environ[AUTOLOAD_ENV] = "1"


@pytest.fixture
def repo() -> Path:
    return REPO


@pytest.fixture
def cli_env(tmp_path) -> dict:
    """Environment for console-script subprocesses (autoload off, as for the whole session)."""
    env = dict(os.environ)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def script(name: str) -> str:
    """Path of a console script installed beside the running interpreter."""
    return str(Path(sys.executable).parent / name)
