"""One place to start NVIDIA warp: project kernel cache, quiet logging, CPU device."""

from __future__ import annotations

from typing import Any


def init_warp() -> Any:
    """Import and initialise warp once; returns the module.

    The kernel cache goes to ``WARP_CACHE_PATH`` (default: dmap's cache folder, see
    ``dmap.body.cache_dirs``) so kernels compile once per machine; compile and module-load
    banners are silenced.
    """
    from dmap.body import cache_dirs

    cache_dirs()
    import warp as wp

    if hasattr(wp.config, "log_level"):
        wp.config.log_level = max(int(wp.config.log_level), 30)
    if hasattr(wp.config, "quiet"):
        wp.config.quiet = True
    _init_silently(wp)
    return wp


def _init_silently(wp: Any) -> None:
    """``wp.init()`` with the native library's stderr notes (e.g. "no CUDA driver") silenced.

    On a CPU-only machine warp's C++ start-up prints a CUDA warning straight to file descriptor 2,
    which would break dmap's one-line error messages; it is not an error here.
    """
    import os
    import sys

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real stderr (embedded interpreters): just start warp
        wp.init()
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
