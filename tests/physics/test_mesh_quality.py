"""Tests for dmap.physics.mesh_quality on meshes whose defects are known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.physics import mesh_quality
from tests.physics.test_energies import grid_panel


def flat(nx=4, ny=4, size=0.3):
    pos, faces = grid_panel(nx, ny, size)
    return np.c_[pos, np.zeros(len(pos))], faces


def test_clean_grid():
    v, f = flat(4, 4)  # 3 x 3 squares, each split along a diagonal: right isosceles triangles
    q = mesh_quality(v, f)
    assert q["faces"] == 18 and q["vertices"] == 16
    assert q["components"] == 1 and q["largest_component_fraction"] == 1.0
    assert q["nonmanifold_edges"] == 0 and q["nonmanifold_vertices"] == 0 and q["misoriented_edges"] == 0
    assert q["boundary_edges"] == 12  # 3 per side
    assert q["degenerate_faces"] == 0 and q["sliver_faces"] == 0
    assert q["min_angle_deg"] == pytest.approx(45.0) and q["min_angle_p1_deg"] == pytest.approx(45.0)
    assert q["unreferenced_vertices"] == 0


def test_sliver_and_degenerate_faces():
    v, f = flat(4, 4)
    # Move the inner vertex 5 towards vertex 4 along their shared edge: faces at 5 get thin angles.
    thin = v.copy()
    thin[5, 0] = thin[4, 0] + 0.002
    q = mesh_quality(thin, f)
    assert q["sliver_faces"] > 0 and q["min_angle_deg"] < 5.0 and q["degenerate_faces"] == 0
    assert mesh_quality(thin, f, sliver_angle_deg=0.1)["sliver_faces"] == 0
    flat_v = v.copy()
    flat_v[5] = v[4]  # collapses the faces that hold edge (4, 5)
    q = mesh_quality(flat_v, f)
    assert q["degenerate_faces"] == 2 and q["min_angle_deg"] == 0.0


def test_components_fins_bowties_and_winding():
    v, f = flat(3, 3)
    # Two copies far apart: two components of equal size.
    q = mesh_quality(np.r_[v, v + [5.0, 0, 0]], np.r_[f, f + len(v)])
    assert q["components"] == 2 and q["largest_component_fraction"] == 0.5
    # A fin: a third face on the interior edge (0, 4) of the first square.
    fin = np.r_[v, [[0.0, 0.0, 0.2]]]
    q = mesh_quality(fin, np.r_[f, [[0, 4, len(v)]]])
    assert q["nonmanifold_edges"] == 1
    # A bow tie: a second grid sharing only the corner vertex 8.
    other = v + v[8]
    remap = np.arange(len(v)) + len(v)
    remap[0] = 8
    q = mesh_quality(np.r_[v, other], np.r_[f, remap[f]])
    assert q["components"] == 2 and q["nonmanifold_vertices"] == 1 and q["nonmanifold_edges"] == 0
    # One face flipped: its three edges disagree with their neighbours (those that have one).
    flipped = f.copy()
    flipped[1] = flipped[1, ::-1]
    q = mesh_quality(v, flipped)
    assert q["misoriented_edges"] == 2  # face (0, 4, 3) has two interior edges: (0, 4) and (3, 4)
    assert mesh_quality(np.r_[v, [[9.0, 9, 9]]], f)["unreferenced_vertices"] == 1


@pytest.mark.parametrize("bad, match", [
    (lambda v, f: (v[:, :2], f), "vertices must have shape"),
    (lambda v, f: (v, f[:0]), "faces must have shape"),
    (lambda v, f: (v, f + 100), "indexes outside"),
    (lambda v, f: (np.where(np.arange(len(v))[:, None] == 0, np.nan, v), f), "NaN"),
])
def test_bad_input(bad, match):
    v, f = flat(3, 3)
    with pytest.raises(ValueError, match=match):
        mesh_quality(*bad(v, f))
