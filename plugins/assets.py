"""Resolves ``builtin://<path>`` asset URIs to files shipped in ``dmap_plugins/assets/``."""

from __future__ import annotations

from pathlib import Path

from dmap import hookimpl

ASSETS = Path(__file__).resolve().parent / "assets"
SCHEME = "builtin://"
DEFAULT_WEIGHTS = SCHEME + "weights/disp-v4"  # the bundle the torch plugins use unless configured


@hookimpl
def dmap_resolve_asset(uri):
    if not uri.startswith(SCHEME):
        return None
    rel = uri[len(SCHEME):].strip("/")
    path = (ASSETS / rel).resolve()
    if ASSETS not in path.parents and path != ASSETS:
        return None  # no escaping the assets folder
    return str(path) if path.exists() else None
