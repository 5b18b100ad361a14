"""Tests for dmap.metrics on analytic shapes with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from dmap.metrics import (chamfer_distance_cm, compare_meshes, mask_iou, median_dihedral_deg, normal_consistency,
                          sample_surface)


def unit_square(n: int = 4, z: float = 0.0):
    """The unit square [0, 1]^2 at height z as an n x n grid, faces CCW seen from +z."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    verts = np.stack([u.ravel(), v.ravel(), np.full(n * n, z)], axis=1)
    faces = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i
            faces += [(a, b, c), (a, c, d)]
    return verts, np.asarray(faces)


# ---------------------------------------------------------------- sampling
def test_sample_surface_is_on_surface_and_uniform():
    v, f = unit_square()
    p, n = sample_surface(v, f, 20_000, seed=3)
    assert p.shape == (20_000, 3) and np.allclose(p[:, 2], 0) and np.allclose(n, [0, 0, 1])
    assert p[:, :2].min() >= 0 and p[:, :2].max() <= 1
    assert abs(np.mean(p[:, 0] < 0.5) - 0.5) < 0.02  # uniform by area
    p2, _ = sample_surface(v, f, 20_000, seed=3)
    assert np.array_equal(p, p2)


# ---------------------------------------------------------------- chamfer
def test_chamfer_concentric_spheres():
    inner = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    outer = trimesh.creation.uv_sphere(radius=0.35, count=[64, 64])  # different tessellation
    cd = chamfer_distance_cm(inner, outer)
    assert cd == pytest.approx(5.0, abs=0.15)
    assert chamfer_distance_cm(outer, inner) == pytest.approx(cd)
    assert chamfer_distance_cm(inner, outer, squared=True) == pytest.approx(25.0, rel=0.06)


def test_chamfer_self_and_resampled():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    assert chamfer_distance_cm(mesh, mesh) == pytest.approx(0.0, abs=1e-9)
    assert chamfer_distance_cm(mesh, mesh, target="points") == 0.0
    # the same sphere tessellated differently: the surface CD sees only the chord error of the
    # coarser mesh (under 1 mm); the point-to-point CD adds its floor 0.5 * sqrt(A / N) ~ 0.53 cm
    other = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    assert chamfer_distance_cm(mesh, other) < 0.1
    assert 0.4 < chamfer_distance_cm(mesh, other, target="points") < 0.7


def test_chamfer_surface_has_no_sampling_floor():
    # one flat square triangulated twice: exactly the same surface
    coarse, fine = unit_square(4), unit_square(9)
    assert chamfer_distance_cm(coarse, fine) == pytest.approx(0.0, abs=1e-9)
    floor = 0.5 * np.sqrt(1.0 / 10_000) * 100  # cm, area 1 m^2, 10k samples
    assert chamfer_distance_cm(coarse, fine, target="points") == pytest.approx(floor, rel=0.1)
    # a point cloud on the other side: distances to it are to its nearest point
    pts = np.array([[0.5, 0.5, 0.02]])
    assert chamfer_distance_cm(pts, coarse) > 2.0
    with pytest.raises(ValueError, match="target"):
        chamfer_distance_cm(coarse, fine, target="nearest")


def test_chamfer_translated_squares_and_inputs():
    v, f = unit_square()
    t = 0.03
    assert chamfer_distance_cm((v, f), (v + [0, 0, t], f)) == pytest.approx(3.0, abs=1e-6)
    # torch inputs and point clouds
    vt, ft = torch.tensor(v, dtype=torch.float32), torch.tensor(f)
    assert chamfer_distance_cm((vt, ft), (vt + torch.tensor([0, 0, t]), ft)) == pytest.approx(3.0, abs=1e-4)
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    assert chamfer_distance_cm(pts, pts + [0, 0.02, 0]) == pytest.approx(2.0)
    assert chamfer_distance_cm(pts, pts + [0, 0.02, 0], squared=True) == pytest.approx(4.0)


def test_chamfer_errors():
    v, f = unit_square()
    with pytest.raises(ValueError, match="empty"):
        chamfer_distance_cm(np.zeros((0, 3)), v)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        chamfer_distance_cm(np.zeros((5, 2)), v)
    bad = v.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        chamfer_distance_cm((bad, f), (v, f))
    with pytest.raises(ValueError, match="index"):
        chamfer_distance_cm((v, f + 100), (v, f))


# ---------------------------------------------------------------- IoU
def test_mask_iou_rectangles():
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    a[0:4, 0:5] = True  # 20 px
    b[2:6, 0:5] = True  # 20 px, overlap rows 2-3 -> 10 px
    assert mask_iou(a, b) == pytest.approx(10 / 30)
    assert mask_iou(torch.from_numpy(a)[None], torch.from_numpy(a)[None]) == 1.0
    assert mask_iou(a, ~a) == 0.0
    assert mask_iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 1.0
    assert mask_iou(a.astype(np.float32), b) == pytest.approx(10 / 30)


def test_mask_iou_errors():
    with pytest.raises(ValueError, match="differ"):
        mask_iou(np.zeros((4, 4), bool), np.zeros((4, 5), bool))
    with pytest.raises(ValueError, match="empty"):
        mask_iou(np.zeros((0, 4), bool), np.zeros((0, 4), bool))
    with pytest.raises(ValueError, match="NaN"):
        mask_iou(np.full((2, 2), np.nan), np.zeros((2, 2)))


# ---------------------------------------------------------------- normal consistency
def test_normal_consistency_sphere_and_flipped_plane():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    assert normal_consistency(s, s) == pytest.approx(1.0)
    s4 = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    assert normal_consistency(s, s4) > 0.99
    assert normal_consistency(s, s4, target="points") > 0.99
    v, f = unit_square()
    flipped = f[:, ::-1]
    assert normal_consistency((v, f), (v, flipped), signed=True) == pytest.approx(-1.0)
    assert normal_consistency((v, f), (v, flipped)) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="mesh"):
        normal_consistency(v, (v, f))


def test_median_dihedral_flat_icosahedron_and_folded_grid():
    assert median_dihedral_deg(unit_square(5)) == pytest.approx(0.0, abs=1e-6)
    ico = trimesh.creation.icosahedron()
    # between face normals of a regular icosahedron: 180 - 138.19 degrees
    assert median_dihedral_deg(ico) == pytest.approx(180.0 - np.degrees(np.arccos(-np.sqrt(5) / 3)), abs=1e-4)
    v, f = unit_square(9)
    rng = np.random.default_rng(0)
    v = v.copy()
    v[:, 2] = rng.uniform(-0.2, 0.2, len(v))          # crumpled: noise as large as the edges
    assert median_dihedral_deg((v, f)) > 30.0
    assert np.isnan(median_dihedral_deg((np.eye(3), np.array([[0, 1, 2]]))))


def test_compare_meshes_equals_the_single_metrics():
    """One sampling for both CDs and NC gives exactly the numbers of the separate functions."""
    a = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    b = trimesh.creation.uv_sphere(radius=0.32, count=[40, 40])
    got = compare_meshes(a, b, num_samples=4000, seed=2)
    assert got == {"chamfer_cm": chamfer_distance_cm(a, b, 4000, 2),
                   "chamfer_points_cm": chamfer_distance_cm(a, b, 4000, 2, target="points"),
                   "normal_consistency": normal_consistency(a, b, 4000, 2)}
    assert got["chamfer_cm"] == pytest.approx(2.0, abs=0.1)  # radii 0.30 and 0.32 m
