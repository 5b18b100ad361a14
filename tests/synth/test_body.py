"""Tests of dmap.synth.body (sampled shapes, measurements) and dmap.synth.motion on the low-res anny."""

from __future__ import annotations

import numpy as np
import pytest

import dmap.body
from dmap.errors import InputError
from dmap.synth import body as synth_body
from dmap.synth.body import PART_NAMES, POSE_BONES, SHAPE_NAMES, BodyModel, BodyShape, measurements, sample_shape
from dmap.synth.motion import JOINT_LIMITS, MOTION_KINDS, Motion, make_motion, sample_motion


@pytest.fixture(scope="module")
def model() -> BodyModel:
    return BodyModel("low")


@pytest.fixture(scope="module")
def rest(model):
    return model.forward(BodyShape())


def test_shape_sampling_is_deterministic_and_plausible():
    a = [sample_shape(np.random.default_rng(3)) for _ in range(2)]
    assert a[0] == a[1]
    rng = np.random.default_rng(0)
    shapes = np.stack([sample_shape(rng).to_array() for _ in range(50)])
    assert shapes.shape == (50, len(SHAPE_NAMES))
    assert (shapes >= 0).all() and (shapes <= 1).all()
    assert shapes.std(axis=0).min() > 0.03  # varied in every parameter
    assert BodyShape.from_array(shapes[0]).to_array() == pytest.approx(shapes[0])


def test_the_body_model_keeps_its_earlier_import_path():
    for name in ("BodyModel", "BodyShape", "Body", "PART_NAMES", "POSE_BONES", "A2W", "cache_dirs", "rest_pose"):
        assert getattr(synth_body, name) is getattr(dmap.body, name), name


def test_sampled_body_round_trips_through_params(model):
    shape = sample_shape(np.random.default_rng(5))
    motion = sample_motion(np.random.default_rng(5), "walk", 60)
    body = model.forward(shape, motion.pose(50))
    again = BodyModel.from_params(body.params())
    np.testing.assert_allclose(again.vertices, body.vertices, atol=1e-6)


def test_measurements_are_plausible(rest):
    m = measurements(rest)
    get = m.__getitem__ if isinstance(m, dict) else (lambda k: getattr(m, k))
    assert 0.6 < get("waist_circumference") < get("hip_circumference") < 1.3
    assert 0.75 < get("chest_circumference") < 1.3
    assert get("crotch_height") < get("hip_height") < get("waist_height") < get("shoulder_height")
    assert get("shoulder_height") < get("neck_height")
    assert 0.25 < get("shoulder_width") < 0.5 and 0.4 < get("arm_length") < 0.7


@pytest.mark.parametrize("kind", MOTION_KINDS)
def test_motion_starts_at_rest_and_is_deterministic(kind):
    a = sample_motion(np.random.default_rng(11), kind, 90)
    b = sample_motion(np.random.default_rng(11), kind, 90)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert a.poses.shape == (90, len(POSE_BONES), 3) and a.poses.dtype == np.float32
    np.testing.assert_array_equal(a.poses[0], 0.0)
    # blends in smoothly: small change between consecutive frames
    assert np.abs(np.diff(a.poses, axis=0)).max() < 0.08
    limits = np.array([JOINT_LIMITS[b] for b in POSE_BONES])
    assert (np.linalg.norm(a.poses, axis=-1) <= limits[None] + 1e-5).all()
    again = Motion.from_spec(a.spec())
    np.testing.assert_allclose(again.poses, a.poses, atol=1e-6)
    assert a.pose(10_000).shape == (len(POSE_BONES), 3)


def test_sample_motion_draws_kinds():
    rng = np.random.default_rng(0)
    kinds = {sample_motion(rng, None, 10).kind for _ in range(40)}
    assert kinds == set(MOTION_KINDS)


def test_unknown_motion():
    with pytest.raises(InputError):
        make_motion("backflip")
    with pytest.raises(InputError):
        make_motion("walk", 10, wobble=1.0)


@pytest.mark.parametrize("kind", ["walk", "dance", "turn"])
def test_motions_stay_plausible(model, kind):
    shape = BodyShape(weight=0.75)
    motion = sample_motion(np.random.default_rng(2), kind, 150)
    torso_ids = [PART_NAMES.index(p) + 1 for p in ("upper_torso", "lower_torso")]
    arm_ids = [PART_NAMES.index(f"{p}_{s}") + 1 for p in ("lower_arm", "hand") for s in ("left", "right")]
    from scipy.spatial import cKDTree

    for frame in range(0, 150, 15):
        body = model.forward(shape, motion.pose(frame))
        v, ids = body.vertices, body.part_ids
        # legs never cross: the left ankle stays on the left of the right one
        assert body.keypoint("left_ankle")[0] > body.keypoint("right_ankle")[0] + 0.1
        # forearms and hands keep clear of the torso
        gap = cKDTree(v[np.isin(ids, torso_ids)]).query(v[np.isin(ids, arm_ids)])[0].min()
        assert gap > 0.05
        assert v[:, 1].min() > -0.04  # feet stay near the floor
