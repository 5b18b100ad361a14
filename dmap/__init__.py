"""dmap: single-view garment reconstruction by diffusion mapping via pattern coordinates.

``import dmap`` stays light (no torch, onnxruntime, warp or Hydra). A plugin needs only
:data:`hookimpl` from here: ``from dmap import hookimpl`` (``docs/plugins.md``).
"""

from dmap.hookspecs import hookimpl

__all__ = ["hookimpl"]
