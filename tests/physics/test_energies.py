"""Tests for dmap.physics: rest state, energies, PhysicsLoss and drape_quality."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import trimesh

from dmap.physics import (
    Material,
    PhysicsLoss,
    PhysicsWeights,
    RestState,
    bending_energy,
    collision_energy,
    dihedral_angles,
    drape_quality,
    gravity_energy,
    strain_energy,
    vertex_normals,
)

MAT = Material()


def grid_panel(nx: int = 4, ny: int = 3, size: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """A flat ``nx x ny`` vertex grid of side ``size`` m, CCW faces seen from +z."""
    u, v = np.meshgrid(np.linspace(0, size, nx), np.linspace(0, size * (ny - 1) / (nx - 1), ny))
    pos = np.stack([u.ravel(), v.ravel()], axis=1)
    faces = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a, b, c, d = j * nx + i, j * nx + i + 1, (j + 1) * nx + i + 1, (j + 1) * nx + i
            faces += [(a, b, c), (a, c, d)]
    return pos, np.asarray(faces, dtype=np.int64)


def flat_rest(nx=4, ny=3, dtype=torch.float64):
    pos, faces = grid_panel(nx, ny)
    rest = RestState.from_panels(pos, faces, np.arange(len(pos)), dtype=dtype)
    x = torch.tensor(np.c_[pos, np.zeros(len(pos))], dtype=dtype)
    return rest, x, pos


def sphere(subdivisions=2, radius=0.3):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


# ---------------------------------------------------------------- material
def test_material_snug_numbers():
    assert MAT.area_density == pytest.approx(0.2002, rel=1e-4)
    assert round(MAT.lame_mu) == 23569
    assert round(MAT.lame_lambda) == 44392
    assert MAT.bending_coefficient == pytest.approx(3.96e-5)
    assert MAT.collision_eps == pytest.approx(2e-3)
    with pytest.raises(ValueError, match="poisson"):
        Material(poisson_ratio=0.5)


# ---------------------------------------------------------------- rest state
def test_from_panels_weld_seam_and_mass():
    pos, faces = grid_panel(3, 3)
    # second panel: the same square to the right, left column welded to the first panel's right column
    pos2 = pos + [0.5, 0.0]
    vop1 = np.arange(9)
    vop2 = np.zeros(9, dtype=np.int64)
    vop2[[0, 3, 6]] = [2, 5, 8]  # left column of panel 2 == right column of panel 1
    vop2[[1, 2, 4, 5, 7, 8]] = np.arange(9, 15)
    allpos = np.r_[pos, pos2]
    allfaces = np.r_[faces, faces + 9]
    rest = RestState.from_panels(allpos, allfaces, np.r_[vop1, vop2])
    assert rest.num_vertices == 15
    assert rest.faces.max() == 14
    # 8 + 8 interior edges per grid 2x2 cells -> each 3x3 grid has 8 interior edges; seam adds 2
    assert rest.edges.shape == (8 + 8 + 2, 2)
    area = 2 * 0.3 * 0.3
    assert rest.total_mass == pytest.approx(MAT.area_density * area, rel=1e-6)
    assert torch.allclose(rest.edge_rest_angle, torch.zeros(18))
    garment = SimpleNamespace(panel_positions_m=allpos, faces=allfaces, vertex_of_panel=np.r_[vop1, vop2],
                              num_vertices=15)
    assert torch.equal(RestState.from_garment(garment).faces, rest.faces)


def test_from_panels_rejects_bad_input():
    pos, faces = grid_panel(3, 3)
    with pytest.raises(ValueError, match="panel_positions_m"):
        RestState.from_panels(np.c_[pos, pos[:, :1]], faces, np.arange(9))
    with pytest.raises(ValueError, match="faces index"):
        RestState.from_panels(pos, faces + 1, np.arange(9))
    with pytest.raises(ValueError, match="vertex_of_panel"):
        RestState.from_panels(pos, faces, np.arange(8))
    with pytest.raises(ValueError, match="degenerate"):
        RestState.from_panels(np.zeros((9, 2)), faces, np.arange(9))


# ---------------------------------------------------------------- strain
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rest_has_zero_energy(dtype):
    rest, x, _ = flat_rest(dtype=dtype)
    assert strain_energy(x, rest).abs().item() < 1e-9
    assert bending_energy(x, rest).abs().item() < 1e-12
    v, f = sphere()
    rest3 = RestState.from_mesh(v, f, dtype=dtype)
    x3 = torch.tensor(v, dtype=dtype)
    assert strain_energy(x3, rest3).abs().item() < 1e-7
    assert bending_energy(x3, rest3).abs().item() < 1e-10
    # a flat rest angle makes the sphere's curvature cost energy
    assert bending_energy(x3, RestState.from_mesh(v, f, rest_angle="flat", dtype=dtype)).item() > 0


@pytest.mark.parametrize("s", [0.9, 1.05, 1.3])
def test_uniform_stretch_matches_stvk(s):
    rest, x, pos = flat_rest()
    e = 0.5 * (s * s - 1.0)
    area = float(rest.face_area.sum())
    expected = 2.0 * (MAT.lame_mu + MAT.lame_lambda) * e * e * MAT.thickness * area
    assert strain_energy(s * x, rest).item() == pytest.approx(expected, rel=1e-10)
    v, f = sphere()
    rest3 = RestState.from_mesh(v, f, dtype=torch.float64)
    area3 = float(rest3.face_area.sum())
    expected3 = 2.0 * (MAT.lame_mu + MAT.lame_lambda) * e * e * MAT.thickness * area3
    assert strain_energy(s * torch.tensor(v), rest3).item() == pytest.approx(expected3, rel=1e-9)


def test_uniaxial_stretch():
    rest, x, _ = flat_rest()
    s = 1.2
    y = x.clone()
    y[:, 0] *= s
    e = 0.5 * (s * s - 1)  # E = diag(e, 0)
    expected = (MAT.lame_mu + 0.5 * MAT.lame_lambda) * e * e * MAT.thickness * float(rest.face_area.sum())
    assert strain_energy(y, rest).item() == pytest.approx(expected, rel=1e-10)


def test_rigid_motion_has_zero_strain_and_bending():
    v, f = sphere()
    rest = RestState.from_mesh(v, f, dtype=torch.float64)
    r = rotation([0.3, -1.0, 0.5], 1.1)
    moved = torch.tensor(v @ r.T + [0.2, 1.0, -0.4])
    assert strain_energy(moved, rest).item() < 1e-12
    assert bending_energy(moved, rest).item() < 1e-14
    rest2, x, _ = flat_rest()
    moved2 = x @ torch.tensor(r.T) + torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    assert strain_energy(moved2, rest2).item() < 1e-12


def test_gradcheck_strain_and_bending():
    rest, x, _ = flat_rest(3, 3)
    gen = torch.Generator().manual_seed(0)
    x = (x + 0.02 * torch.randn(x.shape, generator=gen, dtype=torch.float64)).requires_grad_(True)
    # unit-scale material so the finite differences are well conditioned
    mat = Material(young_modulus=1.0, poisson_ratio=0.3, thickness=1.0, density=1.0, bending_coefficient=1.0)
    assert torch.autograd.gradcheck(lambda y: strain_energy(y, rest, mat), (x,))
    assert torch.autograd.gradcheck(lambda y: bending_energy(y, rest, mat), (x,))
    assert torch.autograd.gradcheck(lambda y: bending_energy(y, rest, mat, weighting="discrete_shells"), (x,))


# ---------------------------------------------------------------- bending
@pytest.mark.parametrize("phi", [0.3, 1.0, -0.7, 2.5])
def test_folded_pair_dihedral(phi):
    verts = np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -math.cos(phi), math.sin(phi)]])
    faces = np.array([[0, 1, 2], [1, 0, 3]])
    rest = RestState.from_mesh(np.array([[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0]]), faces,
                               dtype=torch.float64)
    assert rest.edges.tolist() == [[0, 1]]
    theta = dihedral_angles(torch.tensor(verts, dtype=torch.float64), rest)
    # folding the wing towards the normals' side (+z) is concave: negative angle
    assert theta.item() == pytest.approx(-phi, abs=1e-12)
    a = 0.5  # each triangle's area
    expected = 0.5 * MAT.bending_coefficient * (1.0 / (4 * 2 * a)) * phi * phi
    assert bending_energy(torch.tensor(verts), rest).item() == pytest.approx(expected, rel=1e-10)
    assert bending_energy(torch.tensor(verts), rest, weighting="discrete_shells").item() == pytest.approx(
        12 * expected, rel=1e-10)


def test_sphere_is_convex():
    v, f = sphere()
    rest = RestState.from_mesh(v, f, rest_angle="flat")
    theta = dihedral_angles(torch.tensor(v, dtype=torch.float32), rest)
    assert (theta > 0).all()
    assert torch.all(rest.edge_rest_angle == 0)
    curved = RestState.from_mesh(v, f)  # rest_angle="mesh"
    assert torch.allclose(curved.edge_rest_angle, theta, atol=1e-5)
    assert rest.edges.shape[0] == 3 * len(f) // 2


# ---------------------------------------------------------------- gravity
def test_gravity_gradient_is_mg():
    rest, x, _ = flat_rest()
    x = (x + torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)).requires_grad_(True)
    energy = gravity_energy(x, rest)
    energy.backward()
    m = rest.vertex_mass
    assert torch.allclose(x.grad[:, 1], m * 9.81)
    assert torch.all(x.grad[:, [0, 2]] == 0)
    assert energy.item() == pytest.approx(float((m * 9.81 * x.detach()[:, 1]).sum()))


# ---------------------------------------------------------------- collision
def test_collision_far_is_zero_and_inside_pushes_out():
    v, f = sphere(3, radius=0.3)
    bv = torch.tensor(v, dtype=torch.float64)
    bn = vertex_normals(bv, torch.tensor(f))
    assert torch.allclose(bn, bv / 0.3, atol=2e-2)
    dirs = torch.nn.functional.normalize(torch.randn(20, 3, generator=torch.Generator().manual_seed(1),
                                                     dtype=torch.float64), dim=1)
    far = (0.3 + 0.05 * torch.rand(20, 1, dtype=torch.float64) + 0.01) * dirs
    far.requires_grad_(True)
    e_far = collision_energy(far, bv, bn)
    e_far.backward()
    assert e_far.item() == 0.0 and torch.all(far.grad == 0)

    inside = (0.28 * dirs).requires_grad_(True)
    e_in = collision_energy(inside, bv, bn, eps=2e-3, k=250.0)
    e_in.backward()
    assert e_in.item() > 0
    # about 2 cm + 2 mm deep: k * (0.022)^3 per vertex, up to the polygonal sphere
    assert e_in.item() == pytest.approx(20 * 250 * 0.022**3, rel=0.15)
    descent = -inside.grad
    assert torch.all((descent * dirs).sum(dim=1) > 0)


def test_collision_shape_errors():
    with pytest.raises(ValueError, match="body_normals"):
        collision_energy(torch.zeros(3, 3), torch.zeros(4, 3), torch.zeros(3, 3))
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        collision_energy(torch.zeros(3, 2), torch.zeros(4, 3), torch.zeros(4, 3))


# ---------------------------------------------------------------- module
def test_physics_loss_terms():
    rest, x, _ = flat_rest(dtype=torch.float32)
    v, f = sphere(2, radius=0.1)
    body = torch.tensor(v + [0.15, 0.1, 0.0], dtype=torch.float32)
    loss = PhysicsLoss(rest, body_vertices=body, body_faces=torch.tensor(f),
                       weights=PhysicsWeights(strain=2.0, collision=0.5))
    y = (1.05 * x).requires_grad_(True)
    terms = loss(y)
    assert set(terms) == {"strain", "bending", "gravity", "collision", "total"}
    assert terms["collision"].item() > 0  # the grid cuts through the sphere
    total = 2 * terms["strain"] + terms["bending"] + terms["gravity"] + 0.5 * terms["collision"]
    assert terms["total"].item() == pytest.approx(total.item(), rel=1e-6)
    terms["total"].backward()
    assert torch.isfinite(y.grad).all()
    assert PhysicsLoss(rest)(x)["collision"].item() == 0.0
    with pytest.raises(ValueError, match="vertices"):
        loss(torch.zeros(5, 3))


# ---------------------------------------------------------------- drape quality
def test_drape_quality_penetration_and_stretch():
    bv, bf = sphere(3, radius=0.5)
    pos, faces = grid_panel(11, 11, size=2.0)
    gpos = pos - 1.0  # grid over [-1, 1]^2 in the plane z = 0, 0.2 m spacing
    rest = RestState.from_panels(gpos, faces, np.arange(len(gpos)))
    gv = np.c_[gpos, np.zeros(len(gpos))]
    r = np.linalg.norm(gpos, axis=1)
    expected = np.mean(r < 0.5)
    q = drape_quality(gv, faces, bv, bf, rest)
    assert q["body_watertight"] == 1.0
    assert q["penetration_fraction"] == pytest.approx(expected)
    assert q["max_penetration_m"] == pytest.approx(0.5, abs=5e-3)  # the centre vertex
    assert abs(q["stretch_mean"]) < 1e-6 and abs(q["stretch_max"]) < 1e-6
    # open body (one face removed): the nearest-normal fallback agrees
    q_open = drape_quality(gv, faces, bv, bf[1:], rest)
    assert q_open["body_watertight"] == 0.0
    assert q_open["penetration_fraction"] == pytest.approx(expected)
    # stretch by 10 % in-plane
    q_s = drape_quality(1.1 * gv + [0, 0, 2.0], faces, bv, bf, rest)
    assert q_s["penetration_fraction"] == 0.0 and q_s["max_penetration_m"] == 0.0
    assert q_s["stretch_mean"] == pytest.approx(0.1) and q_s["stretch_max"] == pytest.approx(0.1)
    assert math.isnan(drape_quality(gv, faces, bv, bf)["stretch_mean"])
