"""Tests of dmap.render (ray casting, observation images, shading)."""

import dataclasses

import numpy as np
import pytest
import trimesh

from dmap.geometry.camera import VIEWS, OrthographicCamera, PerspectiveCamera, frame_garment
from dmap.render import RayCaster, cast_closest, render_observations
from dmap.render.shading import sample_appearance


def pillow(n=16, a=0.3, h=0.08, y0=1.0, half=0.8):
    """An analytic two-panel garment: front panel bulges to +z, back panel to -z, welded seams.

    Returns:
        vertices (V, 3), mesh faces (F, 3), face_uv (F, 3, 2), face_side (F,), and the panel data
        (panel_uv (P, 2), panel_side (P,), panel faces (F, 3), vertex_of_panel (P,)).
    """
    g = np.linspace(-half, half, n + 1)
    U, V = np.meshgrid(g, g)
    uv = np.stack([U.ravel(), V.ravel()], -1)
    m = len(uv)
    bump = h * (1 - (uv[:, 0] / half) ** 2) * (1 - (uv[:, 1] / half) ** 2)
    k = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()
    quads = np.stack([k, k + 1, k + n + 2, k + n + 1], -1)
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    panel_uv = np.concatenate([uv, uv])
    panel_side = np.array([1] * m + [-1] * m, dtype=np.int8)
    faces = np.concatenate([tri, tri[:, ::-1] + m])  # back panel wound the other way (normal -z)
    boundary = (np.abs(uv) >= half - 1e-12).any(1)
    vertex_of_panel = np.concatenate([np.arange(m), np.where(boundary, np.arange(m), m + np.arange(m))])
    front = np.stack([a * uv[:, 0], y0 + a * uv[:, 1], bump], -1)
    back = front * [1, 1, -1]
    vertices = np.concatenate([front, back])  # unused back-boundary rows are harmless
    mesh_faces = vertex_of_panel[faces]
    return (vertices, mesh_faces, panel_uv[faces], panel_side[faces[:, 0]],
            (panel_uv, panel_side, faces, vertex_of_panel))


def sphere(radius=0.3, center=(0.0, 1.0, 0.0), subdivisions=4):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v = np.asarray(s.vertices) + center
    f = np.asarray(s.faces, dtype=np.int64)
    rel = v - center
    face_uv = (rel[f][:, :, :2] / radius).clip(-1, 1)
    face_side = np.where(rel[f].mean(1)[:, 2] >= 0, 1, -1).astype(np.int8)
    return v, f, face_uv, face_side


ORTHO = OrthographicCamera(height=128, width=128, extent=1.0, center=(0.0, 1.0), z_front=1.5, z_back=-1.5)
PERSP = PerspectiveCamera(height=128, width=128, focal=300.0, center=(0.0, 1.0), z_front=2.5, z_back=-2.5)


def test_raycaster_barycentrics_and_closest():
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=float)
    near = RayCaster(tri + [0, 0, 0.5], np.array([[0, 1, 2]]))
    far = RayCaster(tri, np.array([[0, 1, 2]]))
    o = np.array([[0.2, 0.3, 2.0], [0.9, 0.9, 2.0], [0.2, 0.3, -2.0]])
    d = np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0]])
    h = near.cast(o, d)
    assert h.hit.tolist() == [True, False, True]
    np.testing.assert_allclose(h.barycentric[0] @ tri, [0.2, 0.3, 0], atol=1e-6)
    assert h.front_facing.tolist() == [True, False, False]
    hc = cast_closest([far, near], o, d)
    assert hc.mesh.tolist() == [1, -1, 0]  # from +z the near one, from -z the far one
    np.testing.assert_allclose(hc.t[[0, 2]], [1.5, 2.0], atol=1e-6)
    far.update(tri + [0, 0, 1.0])
    assert cast_closest([far, near], o, d).mesh[0] == 0


@pytest.mark.parametrize("view", VIEWS)
def test_sphere_mask_area_normals_depth(view):
    r = 0.3
    v, f, fuv, fs = sphere(r)
    obs = render_observations(ORTHO, v, f, fuv, fs, shade=False)
    k = VIEWS.index(view)
    mask = obs.garment_mask[k]
    area = mask.sum() * ORTHO.pixel_size ** 2
    assert area == pytest.approx(np.pi * r ** 2, rel=0.01)
    n = obs.garment_normals[k][:, mask]
    assert (n[2] > 0).all()  # facing the camera in both views
    np.testing.assert_allclose(np.linalg.norm(n, axis=0), 1.0, atol=1e-5)
    # analytic sphere: depth and normals at every pixel centre
    pix = ORTHO.pixel_centers()[mask.ravel()]
    X, Y = ORTHO.unproject(pix, np.zeros(len(pix)), view)[:, :2].T
    dz = np.sqrt(np.clip(r ** 2 - X ** 2 - (Y - 1.0) ** 2, 0, None))
    expected_depth = ORTHO.z_front - dz if view == "front" else -dz - ORTHO.z_back
    interior = dz > 0.1 * r
    np.testing.assert_allclose(obs.garment_depth[k][mask][interior], expected_depth[interior], atol=2e-3)
    n_true = np.stack([X / r, (Y - 1.0) / r, dz / r])
    assert np.abs(n[:, interior] - n_true[:, interior]).max() < 0.02
    assert (obs.garment_depth[k][~mask] == 0).all() and (obs.garment_normals[k][:, ~mask] == 0).all()


@pytest.mark.parametrize("camera", [ORTHO, PERSP], ids=["ortho", "persp"])
def test_depth_of_plane(camera):
    z = 0.2
    quad = np.array([[-2, -1, z], [2, -1, z], [2, 3, z], [-2, 3, z]], dtype=float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    fuv = np.zeros((2, 3, 2))
    obs = render_observations(camera, quad, faces, fuv, np.ones(2, dtype=np.int8), shade=False)
    assert obs.garment_mask.all()
    np.testing.assert_allclose(obs.garment_depth[0], camera.z_front - z, atol=1e-5)
    np.testing.assert_allclose(obs.garment_depth[1], z - camera.z_back, atol=1e-5)
    # front faces +z: seen from the back, the normal is turned towards the camera
    np.testing.assert_allclose(obs.garment_normals[0][2], 1.0, atol=1e-6)
    np.testing.assert_allclose(obs.garment_normals[1][2], 1.0, atol=1e-6)


def _body_sphere():
    b = trimesh.creation.icosphere(subdivisions=3, radius=0.15)
    bv = np.asarray(b.vertices) + [0.1, 1.0, 0.0]
    parts = np.where(bv[:, 0] > 0.1, 3, 7)
    return bv, np.asarray(b.faces), parts


@pytest.mark.parametrize("camera", [ORTHO, PERSP], ids=["ortho", "persp"])
def test_renders_agree(camera):
    gv, gf, fuv, fs, _ = pillow()
    bv, bf, parts = _body_sphere()
    bv = bv + [0, 0, 0.05]  # pokes out of the front panel: occludes part of the garment in front
    obs = render_observations(camera, gv, gf, fuv, fs, bv, bf, parts, shade=False)
    C = obs.garment_coords
    np.testing.assert_array_equal(obs.garment_mask, C[:, 2] != 0)
    np.testing.assert_array_equal(obs.garment_mask, obs.garment_face >= 0)
    assert (obs.garment_mask <= obs.garment_silhouette).all()
    occluded = obs.garment_silhouette[0] & ~obs.garment_mask[0]
    assert occluded.sum() > 50 and obs.body_mask[0][occluded].all()
    # front view sees the front panel (+1), back view the back panel (-1), except where the two
    # panels meet at the zero-thickness seam (both at z = 0: either may be hit)
    for k, (view, s) in enumerate(zip(VIEWS, (1, -1))):
        m = obs.garment_mask[k]
        Z = camera.z_front - obs.garment_depth[k] if view == "front" else obs.garment_depth[k] + camera.z_back
        wrong = m & (C[k, 2] != s)
        assert wrong.sum() < 0.02 * m.sum() and (np.abs(Z[wrong]) < 3e-3).all()
    # mirrored back view: the same (u, v) lands on the same pixel in both views
    both = obs.garment_mask[0] & obs.garment_mask[1]
    assert np.abs(C[0, :2][:, both] - C[1, :2][:, both]).max() < 0.02
    # back-projected pixels lie on the surface, within a pixel size
    tm = trimesh.Trimesh(gv, gf, process=False)
    bm = trimesh.Trimesh(bv, bf, process=False)
    pix = camera.pixel_centers()
    for k, view in enumerate(VIEWS):
        m = obs.garment_mask[k].ravel()
        pts = camera.unproject(pix[m], obs.garment_depth[k].ravel()[m], view)
        _, dist, _ = trimesh.proximity.closest_point(tm, pts)
        px = 1.0 / 128 if isinstance(camera, OrthographicCamera) else 2.5 / 300
        assert dist.max() < px
        mb = obs.body_mask[k].ravel()
        pts = camera.unproject(pix[mb], obs.body_depth[k].ravel()[mb], view)
        assert trimesh.proximity.closest_point(bm, pts)[1].max() < px
    # body parts: nearest-corner labels, split at x = 0.1 (right of it: part 3)
    X = camera.unproject(pix, np.full(len(pix), 1.5), "front")[:, 0].reshape(128, 128)
    S = obs.body_parts[0]
    assert set(np.unique(S)) == {0, 3, 7}
    np.testing.assert_array_equal(S > 0, obs.body_mask[0])
    if isinstance(camera, OrthographicCamera):
        assert (S[obs.body_mask[0] & (X > 0.13)] == 3).all() and (S[obs.body_mask[0] & (X < 0.07)] == 7).all()


def test_keypoints_and_shading():
    gv, gf, fuv, fs, _ = pillow()
    bv, bf, parts = _body_sphere()
    cam = frame_garment(gv, 64, 64)
    kp = np.array([[0.0, 1.0, 0.0], [5.0, 1.0, 0.0]])
    obs = render_observations(cam, gv, gf, fuv, fs, bv, bf, parts, kp, rng=3)
    np.testing.assert_allclose(obs.keypoints2d[0], [32, 32], atol=1e-4)
    assert obs.keypoints_visible.tolist() == [True, False]
    rgb = obs.shaded_rgb
    assert rgb.shape == (3, 64, 64) and rgb.dtype == np.float32
    assert rgb.min() >= 0 and rgb.max() <= 1
    again = render_observations(cam, gv, gf, fuv, fs, bv, bf, parts, kp, rng=3).shaded_rgb
    np.testing.assert_array_equal(rgb, again)  # deterministic given the seed
    bg = ~obs.garment_mask[0] & ~obs.body_mask[0]
    assert np.abs(rgb[:, 0, 0] - rgb[:, bg][:, 0]).max() < 0.2  # smooth background
    # the texture follows UV space: stripes make the garment colour vary
    app = dataclasses.replace(sample_appearance(0), texture="stripes", ambient=1.0, frequency=4.0)
    flat = render_observations(cam, gv, gf, fuv, fs, appearance=app).shaded_rgb
    colours = np.unique(np.round(flat[:, obs.garment_mask[0]], 4), axis=1)
    assert colours.shape[1] == 2  # two stripe colours, no shading with ambient 1
