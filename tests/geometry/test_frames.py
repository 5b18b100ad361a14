"""The body frame: yaw + translation fits, UV-map transforms, and the frame of synthetic samples."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from dmap.errors import InputError
from dmap.geometry.frames import YawFrame, body_frame, fit_yaw_frame


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, 3.0])
def test_fit_recovers_a_known_yaw_and_translation(yaw):
    rng = np.random.default_rng(1)
    p = rng.normal(size=(200, 3))
    t = np.array([0.3, -1.2, 2.0])
    q = p @ _rot_y(yaw).T + t
    f = fit_yaw_frame(p, q)
    assert np.isclose(np.angle(np.exp(1j * (f.yaw - yaw))), 0, atol=1e-9)
    np.testing.assert_allclose(f.translation, t, atol=1e-9)
    assert f.residual < 1e-9
    np.testing.assert_allclose(f.to_world(p), q, atol=1e-5)
    np.testing.assert_allclose(f.to_local(q), p, atol=1e-5)


def test_a_tilt_is_left_in_the_residual():
    rng = np.random.default_rng(2)
    p = rng.normal(size=(500, 3))
    c, s = np.cos(0.3), np.sin(0.3)
    tilt = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # about x: not a yaw
    f = fit_yaw_frame(p, p @ tilt.T)
    assert f.residual > 0.1


def test_uv_map_transforms_keep_the_sentinel_and_round_trip():
    rng = np.random.default_rng(3)
    uv = np.full((2, 3, 8, 8), -1.0, np.float32)
    mask = rng.random((2, 8, 8)) < 0.5
    uv.transpose(0, 2, 3, 1)[mask] = rng.normal(size=(mask.sum(), 3))
    f = YawFrame(0.9, (0.1, 0.2, -0.3))
    local = f.uv_to_local(uv, mask)
    assert np.all(local.transpose(0, 2, 3, 1)[~mask] == -1.0)
    assert not np.allclose(local, uv)
    np.testing.assert_allclose(f.uv_to_world(local, mask), uv, atol=1e-5)
    with pytest.raises(InputError, match="UV map"):
        f.uv_to_local(uv[:, :2], mask)


def test_bad_inputs_fail_in_one_line():
    with pytest.raises(InputError, match="same N"):
        fit_yaw_frame(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(InputError, match="NaN"):
        fit_yaw_frame(np.full((5, 3), np.nan), np.zeros((5, 3)))
    with pytest.raises(InputError, match="needs a body estimate"):
        body_frame(None)
    with pytest.raises(InputError, match="'shape' and 'pose'"):
        body_frame(SimpleNamespace(params={"betas": np.zeros(10)}, vertices=np.zeros((6890, 3))))


def test_body_frame_of_a_sample_is_its_view_rotation():
    """The oracle body's frame is the sample's view rotation, and the posed UV map in the body frame
    is the world map taken back by it."""
    from tiny_bundle import fixture_samples

    s = fixture_samples()[2]
    body = SimpleNamespace(params={k: np.asarray(v) for k, v in s.body_params.items()},
                           vertices=s.body_vertices)
    f = body_frame(body)
    assert abs(f.yaw - s.view_angle) < 1e-4 and f.residual < 1e-3
    assert np.abs(f.translation).max() < 1e-4
    world, mask = s.uv_map(32)
    local, mask_b = s.uv_map(32, frame="body")
    np.testing.assert_array_equal(mask, mask_b)
    np.testing.assert_allclose(f.uv_to_local(world, mask), local, atol=1e-4)
    with pytest.raises(InputError, match="frame"):
        s.uv_map(32, frame="camera")
    wrong = SimpleNamespace(params=body.params, vertices=s.body_vertices[:-5])
    with pytest.raises(InputError, match="vertices"):
        body_frame(wrong)
