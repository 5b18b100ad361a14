"""dmap.geometry.garment.keep_faces on a small two-panel mesh with a welded seam."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.errors import InputError
from dmap.geometry.garment import keep_faces
from dmap.types import GarmentMeshData


def _two_quads() -> GarmentMeshData:
    """A front and a back quad (two triangles each) sewn along their right edge (u = 1)."""
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    panel_uv = np.concatenate([uv, uv])
    panel_side = np.array([1, 1, 1, 1, -1, -1, -1, -1])
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])
    # panel vertices 1, 2 (front) and 5, 6 (back) are welded into vertices 1 and 2
    vertex_of_panel = np.array([0, 1, 2, 3, 4, 1, 2, 5])
    vertices = np.array([[0, 0, 0.1], [1, 0, 0], [1, 1, 0], [0, 1, 0.1], [0, 0, -0.1], [0, 1, -0.1]], np.float32)
    return GarmentMeshData("skirt", vertices, panel_uv, panel_side, faces, vertex_of_panel)


def test_keep_faces_renumbers_and_keeps_the_seam():
    mesh = _two_quads()
    keep = np.array([True, False, True, False])  # one triangle of each panel
    out = keep_faces(mesh, keep)
    assert len(out.faces) == 2 and len(out.panel_uv) == 6 and len(out.vertices) == 4
    # the kept faces are the same triangles in space and in the pattern
    np.testing.assert_array_equal(out.vertices[out.mesh_faces], mesh.vertices[mesh.mesh_faces[keep]])
    np.testing.assert_array_equal(out.panel_uv[out.faces], mesh.panel_uv[mesh.faces[keep]])
    np.testing.assert_array_equal(out.panel_side[out.faces], mesh.panel_side[mesh.faces[keep]])
    # the seam stays welded: two welded vertices with one front and one back panel vertex each
    counts = np.bincount(out.vertex_of_panel)
    assert (counts == 2).sum() == 2
    # vertices no face uses are gone
    assert set(out.faces.ravel()) == set(range(len(out.panel_uv)))
    assert set(out.vertex_of_panel) == set(range(len(out.vertices)))


def test_keep_faces_refuses_bad_selections():
    mesh = _two_quads()
    with pytest.raises(InputError, match="no face is kept"):
        keep_faces(mesh, np.zeros(4, bool))
    with pytest.raises(InputError, match=r"keep must be \(4,\)"):
        keep_faces(mesh, np.ones(3, bool))
