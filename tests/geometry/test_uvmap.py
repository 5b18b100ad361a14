"""Tests of dmap.geometry.uvmap (conventions.md: UV position maps)."""

import numpy as np
import pytest
import torch

from dmap.geometry.uvmap import (
    SENTINEL,
    cell_centers,
    from_network_layout,
    rasterize_uv_map,
    sample_uv_map,
    to_network_layout,
)


def _linear_position(uv, side):
    """A 3D embedding that is affine in (u, v) on each panel."""
    u, v = uv[:, 0], uv[:, 1]
    return np.stack([0.3 * u + 0.05 * v, 1.0 + 0.4 * v, 0.1 * side + 0.02 * u], -1)


def two_panel_square(half=0.5):
    """Front and back squares [-half, half]^2, two triangles each (CCW front, CW back in uv)."""
    sq = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    panel_uv = np.concatenate([sq, sq])
    panel_side = np.array([1] * 4 + [-1] * 4)
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])
    return panel_uv, panel_side, faces, _linear_position(panel_uv, panel_side)


def grid_panels(n, half=0.8):
    """Two regular-grid panels with 2 * 2 * n^2 faces; positions affine in (u, v)."""
    g = np.linspace(-half, half, n + 1)
    U, V = np.meshgrid(g, g)
    uv = np.stack([U.ravel(), V.ravel()], -1)
    k = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()
    quads = np.stack([k, k + 1, k + n + 2, k + n + 1], -1)
    tri = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    m = len(uv)
    panel_uv = np.concatenate([uv, uv])
    side = np.array([1] * m + [-1] * m)
    faces = np.concatenate([tri, tri[:, ::-1] + m])
    return panel_uv, side, faces, _linear_position(panel_uv, side)


def test_cell_centers_layout():
    u, v = cell_centers(4)
    np.testing.assert_allclose(u, [-0.75, -0.25, 0.25, 0.75])
    np.testing.assert_allclose(v, [0.75, 0.25, -0.25, -0.75])  # row 0 is the top


@pytest.mark.parametrize("R", [8, 16])
def test_rasterize_two_panel_square_exact(R):
    panel_uv, side, faces, pos = two_panel_square()
    uv_map, mask = rasterize_uv_map(panel_uv, side, faces, pos, R)
    assert uv_map.shape == (2, 3, R, R) and uv_map.dtype == np.float32
    assert mask.shape == (2, R, R) and mask.dtype == bool
    u, v = cell_centers(R)
    UU, VV = np.meshgrid(u, v)
    inside = (np.abs(UU) <= 0.5) & (np.abs(VV) <= 0.5)
    for p, s in enumerate((1, -1)):
        np.testing.assert_array_equal(mask[p], inside)
        centres = np.stack([UU[inside], VV[inside]], -1)
        expected = _linear_position(centres, np.full(len(centres), s))
        np.testing.assert_allclose(uv_map[p][:, inside].T, expected, atol=1e-6)
        assert (uv_map[p][:, ~inside] == SENTINEL).all()


def test_rasterize_degenerate_faces_skipped():
    panel_uv, side, faces, pos = two_panel_square()
    faces = np.concatenate([faces, [[0, 0, 1]]])
    uv_map, mask = rasterize_uv_map(panel_uv, side, faces, pos, 8)
    ref, ref_mask = rasterize_uv_map(*two_panel_square(), 8)
    np.testing.assert_array_equal(mask, ref_mask)
    np.testing.assert_array_equal(uv_map, ref)


@pytest.mark.parametrize("R", [64, 128])
def test_rasterize_2k_faces_reproduces_an_affine_map(R):
    # its speed is measured by benchmarks/render_speed.py (docs/benchmarks.md), not asserted here
    panel_uv, side, faces, pos = grid_panels(22)  # 1,936 faces
    uv_map, mask = rasterize_uv_map(panel_uv, side, faces, pos, R)
    # an affine embedding is reproduced exactly on a fine triangulation
    u, v = cell_centers(R)
    UU, VV = np.meshgrid(u, v)
    inside = (np.abs(UU) <= 0.8) & (np.abs(VV) <= 0.8)
    np.testing.assert_array_equal(mask[0], inside)
    centres = np.stack([UU[inside], VV[inside]], -1)
    np.testing.assert_allclose(uv_map[1][:, inside].T,
                               _linear_position(centres, -np.ones(len(centres))), atol=1e-5)


def test_sample_uv_map_bilinear_and_fallback():
    panel_uv, side, faces, pos = grid_panels(8)
    R = 16
    uv_map, mask = rasterize_uv_map(panel_uv, side, faces, pos, R)
    rng = np.random.default_rng(0)
    # interior points: bilinear of an affine map is exact
    uv = rng.uniform(-0.6, 0.6, (100, 2))
    s = rng.choice([-1, 1], 100)
    np.testing.assert_allclose(sample_uv_map(uv_map, uv, s), _linear_position(uv, s), atol=1e-5)
    # boundary points: the footprint touches empty cells, so the nearest valid cell is used
    edge = np.array([[0.8, 0.0], [-0.8, 0.8], [0.79, -0.79]])
    out = sample_uv_map(uv_map, edge, np.array([1, -1, 1]))
    assert not (out == SENTINEL).any()
    valid_values = uv_map.transpose(0, 2, 3, 1)[mask]
    for x in out:
        assert np.min(np.abs(valid_values - x).max(1)) < 1e-6
    np.testing.assert_allclose(out, _linear_position(edge, np.array([1, -1, 1])), atol=0.1)
    with pytest.raises(ValueError, match="side"):
        sample_uv_map(uv_map, uv[:2], np.array([0, 1]))


def test_sample_uv_map_torch_gradient():
    panel_uv, side, faces, pos = grid_panels(8)
    uv_map, mask = rasterize_uv_map(panel_uv, side, faces, pos, 16)
    t = torch.tensor(uv_map, dtype=torch.float64, requires_grad=True)
    uv = np.array([[0.1, 0.2], [0.8, 0.8]])
    out = sample_uv_map(t, uv, np.array([1, -1]))
    np.testing.assert_allclose(out.detach().numpy(), sample_uv_map(uv_map, uv, np.array([1, -1])), atol=1e-6)
    out.sum().backward()
    assert t.grad.sum().item() == pytest.approx(6.0)  # weights sum to one per point and channel


def test_network_layout_round_trip():
    panel_uv, side, faces, pos = grid_panels(6)
    uv_map, mask = rasterize_uv_map(panel_uv, side, faces, pos, 8)
    x = to_network_layout(uv_map, mask)
    assert x.shape == (4, 8, 16)
    np.testing.assert_array_equal(x[:3, :, :8], uv_map[0])
    np.testing.assert_array_equal(x[:3, :, 8:], uv_map[1])
    np.testing.assert_array_equal(x[3, :, 8:], mask[1].astype(np.float32))
    back, back_mask = from_network_layout(x)
    np.testing.assert_array_equal(back, uv_map)
    np.testing.assert_array_equal(back_mask, mask)
    # torch, batched
    tb = torch.tensor(np.stack([uv_map, uv_map]))
    xb = to_network_layout(tb, torch.tensor(np.stack([mask, mask])))
    assert xb.shape == (2, 4, 8, 16)
    ub, mb = from_network_layout(xb)
    np.testing.assert_array_equal(ub[1].numpy(), uv_map)
    np.testing.assert_array_equal(mb[0].numpy(), mask)


def test_fill_nearest_copies_nearest_valid_cell_and_borrows_across_panels():
    from dmap.geometry.uvmap import fill_nearest

    R = 6
    uv = np.full((2, 3, R, R), -1.0, np.float32)
    valid = np.zeros((2, R, R), bool)
    uv[0, :, 1, 1], valid[0, 1, 1] = (1.0, 2.0, 3.0), True
    uv[0, :, 4, 4], valid[0, 4, 4] = (4.0, 5.0, 6.0), True
    target = np.zeros((2, R, R), bool)
    target[:, 0, 0] = target[:, 5, 5] = target[0, 1, 1] = True
    out = fill_nearest(uv, valid, target)
    np.testing.assert_array_equal(out[0, :, 0, 0], (1, 2, 3))
    np.testing.assert_array_equal(out[0, :, 5, 5], (4, 5, 6))
    np.testing.assert_array_equal(out[1, :, 5, 5], (4, 5, 6))  # back has nothing: borrows the front
    assert (out.transpose(0, 2, 3, 1)[~target] == -1).all()
    with pytest.raises(ValueError, match="no valid cell"):
        fill_nearest(uv, np.zeros_like(valid), target)


def test_blend_observations_is_exact_on_observed_cells_and_smooth_between():
    from dmap.geometry.uvmap import blend_observations

    R = 8
    region = np.zeros((2, R, R), bool)
    region[:, 1:7, 1:7] = True
    guess = np.zeros((2, 3, R, R), np.float32)
    guess[:, 1] = 0.5  # a flat guess
    observed_uv = guess.copy()
    observed = np.zeros((2, R, R), bool)
    observed[0, 1:7, 1] = observed[0, 1:7, 6] = True  # front: left and right columns observed
    observed_uv[0, 0, :, 1], observed_uv[0, 0, :, 6] = 0.0, 1.0  # x residual 0 on the left, 1 on the right
    out = blend_observations(guess, observed_uv, observed, region, smoothing=500)
    np.testing.assert_array_equal(out[0][:, observed[0]], observed_uv[0][:, observed[0]])
    assert (out.transpose(0, 2, 3, 1)[~region] == -1).all()
    # harmonic extension of a residual that is 0 and 1 on two opposite edges: linear in between
    np.testing.assert_allclose(out[0, 0, 3, 1:7], np.linspace(0, 1, 6), atol=1e-3)
    np.testing.assert_allclose(out[0, 1][region[0]], 0.5, atol=1e-6)  # y residual is zero everywhere
    # the back has no observation: it takes the front's residual at the same (u, v)
    np.testing.assert_allclose(out[1, 0, 3, 1:7], np.linspace(0, 1, 6), atol=1e-3)
    # without smoothing the nearest observed residual is copied (a step, not a ramp)
    step = blend_observations(guess, observed_uv, observed, region, smoothing=0)
    np.testing.assert_allclose(step[0, 0, 3, 1:7], [0, 0, 0, 1, 1, 1])
    # nothing observed: the guess itself inside the region
    alone = blend_observations(guess, observed_uv, np.zeros_like(observed), region)
    np.testing.assert_array_equal(alone[:, :, region[0]], guess[:, :, region[0]])


def test_rasterize_garment_reads_welded_positions_and_fills_a_region():
    """rasterize_garment: a mesh's pattern with positions per welded vertex, filled on a region."""
    from types import SimpleNamespace

    from dmap.geometry.uvmap import rasterize_garment

    panel_uv, side, faces, pos = two_panel_square()
    welded = np.array([0, 1, 2, 3, 0, 1, 2, 3])  # back corners share the front's mesh vertices
    mesh = SimpleNamespace(panel_uv=panel_uv, panel_side=side, faces=faces, vertex_of_panel=welded)
    positions = pos[:4]
    uv_map = rasterize_garment(mesh, positions, 8)
    ref, mask = rasterize_uv_map(panel_uv, side, faces, positions[welded], 8)
    np.testing.assert_array_equal(uv_map, ref)
    region = np.ones((2, 8, 8), bool)
    filled = rasterize_garment(mesh, positions, 8, region)
    assert not (filled == SENTINEL).all(axis=1).any()  # every cell of the region has a position
    np.testing.assert_array_equal(np.where(mask[:, None], filled, 0), np.where(mask[:, None], ref, 0))
    tiny = SimpleNamespace(panel_uv=panel_uv * 0.01, panel_side=side, faces=faces, vertex_of_panel=welded)
    with pytest.raises(ValueError, match="covers no UV cell"):
        rasterize_garment(tiny, positions, 8)
