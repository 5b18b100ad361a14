"""One place to start NVIDIA warp: project kernel cache, quiet logging, CPU device."""

from __future__ import annotations

from typing import Any


def init_warp() -> Any:
    """Import and initialise warp once; returns the module.

    The kernel cache goes to ``WARP_CACHE_PATH`` (default: dmap's cache folder, see
    ``dmap.synth.cache_dirs``) so kernels compile once per machine; compile and module-load
    banners are silenced.
    """
    from dmap.synth.body import cache_dirs

    cache_dirs()
    import warp as wp

    if hasattr(wp.config, "log_level"):
        wp.config.log_level = max(int(wp.config.log_level), 30)
    if hasattr(wp.config, "quiet"):
        wp.config.quiet = True
    wp.init()
    return wp
