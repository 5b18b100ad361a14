"""Tests of dmap.geometry.backproject (paper Sec. 4.2: partial UV map from pixels)."""

import numpy as np
import pytest
import torch

from dmap.geometry.backproject import assemble_partial_uv_map
from dmap.geometry.camera import OrthographicCamera, PerspectiveCamera, frame_garment
from dmap.geometry.uvmap import SENTINEL, rasterize_uv_map
from dmap.render import render_observations


def pillow(n=24, a=0.3, h=0.08, y0=1.0, half=0.8):
    """Analytic two-sided garment: front panel bulging to +z, back to -z, seams welded at z = 0.

    Returns:
        vertices, mesh faces, face_uv, face_side, panel_uv, panel_side, panel faces, vertex_of_panel.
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
    faces = np.concatenate([tri, tri[:, ::-1] + m])
    boundary = (np.abs(uv) >= half - 1e-12).any(1)
    vertex_of_panel = np.concatenate([np.arange(m), np.where(boundary, np.arange(m), m + np.arange(m))])
    front = np.stack([a * uv[:, 0], y0 + a * uv[:, 1], bump], -1)
    vertices = np.concatenate([front, front * [1, 1, -1]])
    return (vertices, vertex_of_panel[faces], panel_uv[faces], panel_side[faces[:, 0]],
            panel_uv, panel_side, faces, vertex_of_panel)


def _render(camera):
    v, mf, fuv, fs, puv, ps, pf, vop = pillow()
    obs = render_observations(camera, v, mf, fuv, fs, shade=False)
    return obs, (puv, ps, pf, v[vop])


def _args(obs):
    return (obs.garment_coords[0], obs.garment_depth[0], obs.garment_mask[0],
            obs.garment_coords[1], obs.garment_depth[1], obs.garment_mask[1])


@pytest.mark.parametrize("perspective", [False, True], ids=["ortho", "persp"])
def test_partial_uv_map_reproduces_rendered_surface(perspective):
    R = 32
    v = pillow()[0]
    camera = frame_garment(v, 128, 128, margin=0.05)
    pixel = camera.pixel_size
    if perspective:
        camera = PerspectiveCamera(128, 128, focal=128 * 2.5 / camera.extent, center=camera.center,
                                   z_front=2.5, z_back=-2.5)
    obs, panels = _render(camera)
    partial, pmask = assemble_partial_uv_map(camera, *_args(obs), resolution=R)
    gt, gmask = rasterize_uv_map(*panels, R)
    assert partial.shape == (2, 3, R, R) and partial.dtype == np.float32 and pmask.dtype == bool
    np.testing.assert_array_equal(partial.transpose(0, 2, 3, 1)[~pmask], SENTINEL)
    # both panels are observed almost entirely (front from the front view, back from the back)
    for p in (0, 1):
        assert (pmask[p] & gmask[p]).sum() >= 0.95 * gmask[p].sum()
    both = pmask & gmask
    err = np.linalg.norm(partial - gt, axis=1)[both]
    cell_m = 0.3 * 2.0 / R  # metres of fabric per UV cell (a = 0.3 m per UV unit)
    assert err.max() < cell_m
    # cells whose neighbourhood is fully observed: the mean of their pixels is the cell centre's point
    interior = np.zeros_like(both)
    interior[:, 1:-1, 1:-1] = np.all([np.roll(np.roll(both, di, 1), dj, 2)
                                      for di in (-1, 0, 1) for dj in (-1, 0, 1)], 0)[:, 1:-1, 1:-1]
    assert interior.sum() > 0.6 * gmask.sum()
    assert np.linalg.norm(partial - gt, axis=1)[interior].max() < pixel


def test_scatter_mean_rule():
    cam = OrthographicCamera(height=2, width=2, extent=2.0, center=(0.0, 0.0), z_front=1.0, z_back=-1.0)
    coords = np.zeros((3, 2, 2))
    coords[:, 0, 0] = [0.1, 0.1, 1]  # two pixels in the same front cell
    coords[:, 0, 1] = [0.2, 0.2, 1]
    coords[:, 1, 0] = [-0.5, -0.5, -1]  # one pixel on the back panel
    depth = np.array([[0.5, 1.5], [1.0, 0.0]])
    mask = np.array([[True, True], [True, False]])
    uv, m = assemble_partial_uv_map(cam, coords, depth, mask, resolution=2, rule="mean")
    assert m.sum() == 2 and m[0, 0, 1] and m[1, 1, 0]
    p00 = cam.unproject(np.array([[0.5, 0.5]]), np.array([0.5]), "front")[0]
    p01 = cam.unproject(np.array([[1.5, 0.5]]), np.array([1.5]), "front")[0]
    np.testing.assert_allclose(uv[0, :, 0, 1], (p00 + p01) / 2, atol=1e-6)
    # the side-0 pixel (1, 1) is ignored even if masked
    mask[1, 1] = True
    _, m2 = assemble_partial_uv_map(cam, coords, depth, mask, resolution=2, rule="mean")
    np.testing.assert_array_equal(m2, m)
    # the linear rule fills the same cells; a lone pixel keeps its own point
    uv_lin, m3 = assemble_partial_uv_map(cam, coords, depth, mask, resolution=2, rule="linear")
    np.testing.assert_array_equal(m3, m)
    p10 = cam.unproject(np.array([[0.5, 1.5]]), np.array([1.0]), "back")[0]
    np.testing.assert_allclose(uv_lin[1, :, 1, 0], p10, atol=1e-6)


@pytest.mark.parametrize("perspective", [False, True], ids=["ortho", "persp"])
def test_linear_rule_is_exact_on_a_flat_panel(perspective):
    """A flat panel is linear in (u, v): the linear rule reads the surface at every observed cell's
    centre exactly, boundary cells that the panel only partly covers included; the mean rule is off
    there by up to half a cell."""
    R, a, half = 16, 0.3, 0.8
    v, mf, fuv, fs = pillow(h=0.0)[:4]
    front = mf[fs > 0]  # the front panel alone (the back one coincides with it)
    camera = frame_garment(v, 96, 96, margin=0.05)
    if perspective:
        camera = PerspectiveCamera(96, 96, focal=96 * 2.5 / camera.extent, center=camera.center,
                                   z_front=2.5, z_back=-2.5)
    obs = render_observations(camera, v, front, fuv[fs > 0], fs[fs > 0], shade=False)
    args = obs.garment_coords[0], obs.garment_depth[0], obs.garment_mask[0]
    lin, mask = assemble_partial_uv_map(camera, *args, resolution=R, rule="linear")
    mean, mask_mean = assemble_partial_uv_map(camera, *args, resolution=R, rule="mean")
    np.testing.assert_array_equal(mask, mask_mean)
    cols, rows = np.meshgrid(np.arange(R), np.arange(R))
    uc, vc = -1 + (cols + 0.5) * 2 / R, 1 - (rows + 0.5) * 2 / R
    plane = np.stack([a * uc, 1.0 + a * vc, np.zeros_like(uc)])          # (3, R, R)
    err_lin = np.linalg.norm(lin[0] - plane, axis=0)[mask[0]]
    err_mean = np.linalg.norm(mean[0] - plane, axis=0)[mask[0]]
    partly = (np.abs(uc) > half - 1 / R) | (np.abs(vc) > half - 1 / R)    # centre within half a cell of the edge
    assert (mask[0] & partly).sum() > 20
    cell_m = a * 2 / R
    assert err_lin.max() < 1e-4
    assert err_mean[partly[mask[0]]].max() > 0.2 * cell_m


def test_cell_rule_checked():
    camera = frame_garment(pillow()[0], 32, 32)
    obs, _ = _render(camera)
    with pytest.raises(ValueError, match="rule"):
        assemble_partial_uv_map(camera, *_args(obs), resolution=16, rule="median")
    with pytest.raises(ValueError, match="sigma_cells"):
        assemble_partial_uv_map(camera, *_args(obs), resolution=16, sigma_cells=0.0)


@pytest.mark.parametrize("rule", ["mean", "linear"])
def test_torch_path_is_differentiable_and_matches(rule):
    camera = frame_garment(pillow()[0], 64, 64)
    obs, _ = _render(camera)
    args = list(_args(obs))
    ref, ref_mask = assemble_partial_uv_map(camera, *args, resolution=16, rule=rule)
    args_t = [torch.tensor(a) for a in args]
    args_t[1] = args_t[1].to(torch.float64)
    uv, mask = assemble_partial_uv_map(camera, *args_t, resolution=16, rule=rule)
    assert isinstance(uv, torch.Tensor) and isinstance(mask, torch.Tensor)
    np.testing.assert_array_equal(mask.numpy(), ref_mask)
    np.testing.assert_allclose(uv.detach().numpy(), ref, atol=1e-5)
    # front only: every filled cell's z = z_front - an affine mix of its pixels' depths (the plane's
    # intercept: weights summing to one), so the gradient of the sum of z is -1 per filled cell
    d_front = torch.tensor(args[1], dtype=torch.float64, requires_grad=True)
    uv, mask = assemble_partial_uv_map(camera, args_t[0], d_front, args_t[2], resolution=16, rule=rule)
    uv[:, 2][mask].sum().backward()
    g = d_front.grad.numpy()
    assert g[obs.garment_mask[0]].sum() == pytest.approx(-mask.sum().item())
    assert (g[~obs.garment_mask[0]] == 0).all()


def test_front_only():
    camera = frame_garment(pillow()[0], 64, 64)
    obs, _ = _render(camera)
    uv, mask = assemble_partial_uv_map(camera, obs.garment_coords[0], obs.garment_depth[0],
                                       obs.garment_mask[0], resolution=16)
    assert mask[0].sum() > 100 and mask[1].sum() < 0.1 * mask[0].sum()
    with pytest.raises(ValueError, match="all of"):
        assemble_partial_uv_map(camera, obs.garment_coords[0], obs.garment_depth[0],
                                obs.garment_mask[0], obs.garment_coords[1], resolution=16)


def test_bad_input():
    camera = frame_garment(pillow()[0], 32, 32)
    obs, _ = _render(camera)
    args = list(_args(obs))
    empty = [a if i % 3 != 2 else np.zeros_like(a) for i, a in enumerate(args)]
    with pytest.raises(ValueError, match="partial UV map is empty"):
        assemble_partial_uv_map(camera, *empty, resolution=16)
    for i, name in [(1, "depth_front"), (3, "coords_back"), (4, "depth_back"), (0, "coords_front")]:
        bad = [a.copy() for a in args]
        bad[i].flat[5] = np.nan if i != 4 else np.inf
        with pytest.raises(ValueError, match=name):
            assemble_partial_uv_map(camera, *bad, resolution=16)
    with pytest.raises(ValueError, match="camera"):
        assemble_partial_uv_map(frame_garment(pillow()[0], 16, 16), *args, resolution=16)
    with pytest.raises(ValueError, match="shape"):
        assemble_partial_uv_map(camera, args[0][:2], *args[1:], resolution=16)
