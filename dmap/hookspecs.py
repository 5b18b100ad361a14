"""pluggy hook specifications of dmap (project name :data:`PROJECT`).

A plugin is a module (or object) with functions decorated by :data:`hookimpl` (also importable as
``from dmap import hookimpl``). It is found through the ``dmap`` entry-point group: dmap's own
built-in plugins are listed there exactly like a third party's. Hook implementations must not give
their arguments default values (pluggy versions differ there).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:
    from dmap.registry import ComponentRegistry

PROJECT = "dmap"
"""The project's name, written once: pluggy's project, the entry-point group, the distribution that
ships the built-in plugins, the prefix of the autoload environment variable."""
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)
"""Marks a plugin's hook implementations (``@hookimpl def dmap_register_components(registry): ...``)."""


@hookspec
def dmap_register_components(registry: "ComponentRegistry") -> None:
    """Register stage implementations.

    Called once per plugin when the registry is built. Call
    ``registry.add(stage, name, factory, config_class, description=...)`` for each component.
    ``factory(config)`` receives the plugin's config dataclass (as composed by Hydra) and returns
    an object satisfying the stage's protocol in :mod:`dmap.interfaces`. Keep this hook cheap:
    import heavy back ends (torch, onnxruntime) inside the factory, not at module level.

    Args:
        registry: the registry to add components to.
    """


@hookspec(firstresult=True)
def dmap_resolve_asset(uri: str) -> "str | None":
    """Resolve an asset URI (for example ``builtin://isp/skirt``) to a local file path.

    The first plugin that knows the URI answers; return ``None`` to pass. Used for model weights
    shipped by a plugin package so that configs need no absolute paths.

    Args:
        uri: the asset URI written in a config.

    Returns:
        An absolute path, or ``None`` if this plugin does not provide ``uri``.
    """
