"""``garment.glb``: the posed garment with its panel UVs and the body, as one binary glTF scene.

glTF's frame is dmap's world frame (y up, metres, the person facing +z), so the vertices are written
as they are. The garment mesh is written in the panel-vertex index space (conventions.md "Meshes"):
one glTF vertex per panel vertex, so every vertex has one UV (``TEXCOORD_0``, the layout of
``garment.obj``: front panel in the left half of the texture square, back panel in the right half);
welded seam vertices appear once per panel at the same position. Its texture is a small chart of
the two panels (front blue, back orange, a 10 cm grid of fabric) so that any viewer shows the
pattern on the garment.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dmap.types import BodyEstimate, GarmentMeshData

__all__ = ["pattern_texture", "write_glb"]

TEXTURE_SIZE = 256


def pattern_texture(scale_m_per_uv: float, size: int = TEXTURE_SIZE) -> np.ndarray:
    """``(size, size, 3) uint8`` RGB chart of the texture square: front half blue, back half orange,
    grid lines every 10 cm of fabric (``scale_m_per_uv`` metres per UV unit)."""
    t = (np.arange(size) + 0.5) / size
    u, v = np.meshgrid(t, 1.0 - t)  # row 0 is the top of the image, v = 1
    front = u < 0.5
    colour = np.where(front[..., None], np.array([96, 140, 210]), np.array([230, 150, 80])).astype(np.float64)
    panel_u = np.where(front, u * 2.0, (u - 0.5) * 2.0) * 2.0 - 1.0  # back to [-1, 1]
    panel_v = v * 2.0 - 1.0
    step = 0.1 / scale_m_per_uv  # 10 cm in UV units
    width = 1.5 * 2.0 / size * 2.0
    grid = (np.abs((panel_u / step) - np.round(panel_u / step)) * step < width) | \
        (np.abs((panel_v / step) - np.round(panel_v / step)) * step < width)
    colour[grid] *= 0.6
    return colour.astype(np.uint8)


def write_glb(path: Path, garment: GarmentMeshData, body: BodyEstimate) -> None:
    """Write the garment (textured, with its panel UVs) and the body as two meshes of one GLB scene."""
    import trimesh
    from PIL import Image

    from dmap.io import _texture_uv
    from dmap.synth.patterns import CATEGORY_SCALE

    vop = np.asarray(garment.vertex_of_panel, np.int64)
    positions = np.asarray(garment.vertices, np.float64)[vop]
    uv = _texture_uv(np.asarray(garment.panel_uv), np.asarray(garment.panel_side))
    material = trimesh.visual.material.PBRMaterial(
        name="pattern", baseColorTexture=Image.fromarray(pattern_texture(CATEGORY_SCALE[garment.category])),
        metallicFactor=0.0, roughnessFactor=0.9, doubleSided=True)
    cloth = trimesh.Trimesh(positions, np.asarray(garment.faces, np.int64), process=False,
                            visual=trimesh.visual.TextureVisuals(uv=uv, material=material))
    skin = trimesh.Trimesh(np.asarray(body.vertices, np.float64), np.asarray(body.faces, np.int64), process=False)
    skin.visual = trimesh.visual.ColorVisuals(skin, face_colors=np.array([200, 190, 180, 255], np.uint8))
    scene = trimesh.Scene()
    scene.add_geometry(cloth, geom_name="garment", node_name="garment")
    scene.add_geometry(skin, geom_name="body", node_name="body")
    path.write_bytes(scene.export(file_type="glb"))
