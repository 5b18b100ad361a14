"""Tests of dmap.geometry.camera (conventions.md: cameras and images)."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from dmap.geometry.camera import (
    VIEWS,
    OrthographicCamera,
    PerspectiveCamera,
    camera_from_dict,
    frame_garment,
)

ORTHO = OrthographicCamera(height=48, width=64, extent=1.2, center=(0.1, 1.0), z_front=2.0, z_back=-1.5)
PERSP = PerspectiveCamera(height=48, width=64, focal=80.0, center=(0.1, 1.0), z_front=3.0, z_back=-2.5)
CAMERAS = [ORTHO, PERSP]


def _points(n=50, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform([-0.4, 0.6, -0.3], [0.5, 1.4, 0.3], (n, 3))


@pytest.mark.parametrize("camera", CAMERAS, ids=["ortho", "persp"])
@pytest.mark.parametrize("view", VIEWS)
def test_project_unproject_round_trip(camera, view):
    p = _points()
    pix, depth = camera.project(p, view)
    assert pix.shape == (50, 2) and depth.shape == (50,)
    assert (depth > 0).all()
    np.testing.assert_allclose(camera.unproject(pix, depth, view), p, atol=1e-12)


@pytest.mark.parametrize("camera", CAMERAS, ids=["ortho", "persp"])
def test_torch_round_trip_and_gradient(camera):
    p = torch.tensor(_points(), dtype=torch.float64, requires_grad=True)
    pix, depth = camera.project(p, "back")
    q = camera.unproject(pix, depth, "back")
    assert isinstance(q, torch.Tensor)
    torch.testing.assert_close(q, p)
    q.sum().backward()
    torch.testing.assert_close(p.grad, torch.ones_like(p))


def test_orthographic_formula_and_depth():
    c = ORTHO
    s = c.extent / c.width
    i, j = 5, 7
    X, Y, Z = c.unproject(np.array([[j + 0.5, i + 0.5]]), np.array([0.5]), "front")[0]
    assert X == pytest.approx(c.center[0] + (j + 0.5 - c.width / 2) * s)
    assert Y == pytest.approx(c.center[1] - (i + 0.5 - c.height / 2) * s)
    assert Z == pytest.approx(c.z_front - 0.5)
    _, d_front = c.project(np.array([[0.0, 1.0, 0.25]]), "front")
    _, d_back = c.project(np.array([[0.0, 1.0, 0.25]]), "back")
    assert d_front[0] == pytest.approx(c.z_front - 0.25)
    assert d_back[0] == pytest.approx(0.25 - c.z_back)


def test_back_view_is_mirrored():
    p = _points()
    front, _ = ORTHO.project(p, "front")
    back, _ = ORTHO.project(p, "back")
    np.testing.assert_allclose(front, back)
    # pinhole: the same holds for points at equal front and back depth
    q = p.copy()
    q[:, 2] = (PERSP.z_front + PERSP.z_back) / 2
    np.testing.assert_allclose(PERSP.project(q, "front")[0], PERSP.project(q, "back")[0])
    # +x (the person's left) goes to larger columns in both views
    a, b = np.array([[0.0, 1.0, 0.0]]), np.array([[0.2, 1.0, 0.0]])
    for view in VIEWS:
        assert ORTHO.project(b, view)[0][0, 0] > ORTHO.project(a, view)[0][0, 0]


@pytest.mark.parametrize("camera", CAMERAS, ids=["ortho", "persp"])
@pytest.mark.parametrize("view", VIEWS)
def test_pixel_rays(camera, view):
    o, d = camera.pixel_rays(view)
    H, W = camera.image_shape
    assert o.shape == d.shape == (H * W, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    # points along every ray project to that ray's pixel centre, in row-major order
    pts = o + 0.7 * d
    pix, depth = camera.project(pts, view)
    np.testing.assert_allclose(pix, camera.pixel_centers(), atol=1e-9)
    assert (depth > 0).all()
    assert np.sign(d[:, 2]).tolist() == [-1.0 if view == "front" else 1.0] * (H * W)
    if isinstance(camera, OrthographicCamera):
        np.testing.assert_allclose(depth, 0.7)  # hit distance = depth


@pytest.mark.parametrize("camera", CAMERAS, ids=["ortho", "persp"])
def test_sphere_normals_face_each_camera(camera):
    rng = np.random.default_rng(1)
    n = rng.normal(size=(200, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    front_facing = n[n[:, 2] > 0.05]  # seen by the front camera (looks along -z)
    back_facing = n[n[:, 2] < -0.05]  # seen by the back camera (looks along +z)
    assert (camera.to_camera_normals(front_facing, "front")[:, 2] > 0).all()
    assert (camera.to_camera_normals(back_facing, "back")[:, 2] > 0).all()
    nb = camera.to_camera_normals(back_facing, "back")
    np.testing.assert_allclose(nb[:, :2], back_facing[:, :2])  # mirrored: x, y kept
    for view in VIEWS:
        np.testing.assert_allclose(camera.to_world_normals(camera.to_camera_normals(n, view), view), n)
    t = camera.to_camera_normals(torch.tensor(back_facing), "back")
    np.testing.assert_allclose(t.numpy(), nb)


@pytest.mark.parametrize("camera", CAMERAS, ids=["ortho", "persp"])
def test_dict_round_trip(camera):
    d = json.loads(json.dumps(camera.to_dict()))
    assert camera_from_dict(d) == camera
    assert type(camera).from_dict(d) == camera
    other = PerspectiveCamera if isinstance(camera, OrthographicCamera) else OrthographicCamera
    with pytest.raises(ValueError):
        other.from_dict(d)
    with pytest.raises(ValueError, match="known"):
        camera_from_dict({**d, "type": "Fisheye"})


def test_invalid_cameras_and_views():
    with pytest.raises(ValueError):
        OrthographicCamera(height=8, width=8, extent=1.0, z_front=-1.0, z_back=1.0)
    with pytest.raises(ValueError):
        OrthographicCamera(height=8, width=8, extent=0.0)
    with pytest.raises(ValueError, match="view"):
        ORTHO.pixel_rays("side")


def test_frame_garment():
    rng = np.random.default_rng(2)
    v = rng.uniform([-0.3, 0.5, -0.15], [0.25, 1.1, 0.2], (500, 3))
    cam = frame_garment(v, 128, 128, margin=0.05)
    for view in VIEWS:
        pix, depth = cam.project(v, view)
        assert (pix >= 0).all() and (pix <= 128).all() and (depth > 0).all()
    span = np.ptp(cam.project(v, "front")[0], axis=0)
    assert span.max() == pytest.approx(128 / 1.1, rel=0.02)  # larger side spans W / (1 + 2 margin)
    with pytest.raises(ValueError):
        frame_garment(np.full((3, 3), np.nan))


def test_camera_module_does_not_import_torch():
    path = Path(__file__).resolve().parents[2] / "dmap" / "geometry" / "camera.py"
    code = (
        "import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('camera_only', {str(path)!r})\n"
        "m = importlib.util.module_from_spec(spec); sys.modules['camera_only'] = m\n"
        "spec.loader.exec_module(m)\n"
        "m.OrthographicCamera(4, 4, 1.0).pixel_rays('front')\n"
        "assert 'torch' not in sys.modules\n"
    )
    # torch is installed here, so "not imported" below says something about camera.py
    assert importlib.util.find_spec("torch") is not None
    subprocess.run([sys.executable, "-c", code], check=True)
