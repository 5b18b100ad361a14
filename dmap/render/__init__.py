"""Rendering for data and visibility: warp ray casting, observation images, simple shading.

warp is imported only when the first :class:`~dmap.render.raycast.RayCaster` is built.
"""

from dmap.render.observations import Observations, render_observations, vertex_normals
from dmap.render.raycast import RayCaster, RayHits, cast_closest, merge_closest
from dmap.render.shading import Appearance, sample_appearance, shade_image

__all__ = [
    "Appearance",
    "Observations",
    "RayCaster",
    "RayHits",
    "cast_closest",
    "merge_closest",
    "render_observations",
    "sample_appearance",
    "shade_image",
    "vertex_normals",
]
