"""Tests of dmap.synth.body and dmap.synth.motion on the low-res anny (1,229 vertices)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from dmap.errors import InputError
from dmap.synth.body import (
    PART_NAMES,
    POSE_BONES,
    SHAPE_NAMES,
    BodyModel,
    BodyShape,
    cache_dirs,
    measurements,
    rest_pose,
    sample_shape,
)
from dmap.synth.motion import JOINT_LIMITS, MOTION_KINDS, Motion, make_motion, sample_motion


@pytest.fixture(scope="module")
def model() -> BodyModel:
    return BodyModel("low")


@pytest.fixture(scope="module")
def rest(model):
    return model.forward(BodyShape())


def test_cache_dirs_honour_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("ANNY_CACHE_DIR", str(tmp_path / "a"))
    monkeypatch.setenv("WARP_CACHE_PATH", str(tmp_path / "w"))
    dirs = cache_dirs()
    assert dirs == {"anny": tmp_path / "a", "warp": tmp_path / "w"}


def test_unknown_resolution():
    with pytest.raises(InputError):
        BodyModel("medium")


def test_shape_sampling_is_deterministic_and_plausible():
    a = [sample_shape(np.random.default_rng(3)) for _ in range(2)]
    assert a[0] == a[1]
    rng = np.random.default_rng(0)
    shapes = np.stack([sample_shape(rng).to_array() for _ in range(50)])
    assert shapes.shape == (50, len(SHAPE_NAMES))
    assert (shapes >= 0).all() and (shapes <= 1).all()
    assert shapes.std(axis=0).min() > 0.03  # varied in every parameter
    assert BodyShape.from_array(shapes[0]).to_array() == pytest.approx(shapes[0])


def test_shape_out_of_range():
    with pytest.raises(InputError):
        BodyShape(weight=1.5)


def test_rest_body_frame(rest):
    v = rest.vertices
    assert v.dtype == np.float32 and v.shape == (1229, 3)
    assert rest.faces.dtype == np.int64 and rest.faces.max() < v.shape[0]
    assert abs(float(v[:, 1].min())) < 1e-5  # feet on y = 0
    assert 1.5 < float(v[:, 1].max()) < 2.1  # y up: the head is on top
    k = rest.keypoint
    assert k("nose")[1] > k("left_hip")[1] > k("left_knee")[1] > k("left_ankle")[1]
    assert k("nose")[2] > k("left_ear")[2] + 0.05  # the face looks along +z
    assert k("left_shoulder")[0] > 0.1 > -0.1 > k("right_shoulder")[0]  # +x is the person's left
    assert rest.joints.shape == (len(rest.joint_names), 3)


def test_faces_point_outwards(rest):
    mesh = rest.trimesh()
    assert mesh.volume > 0.03  # counter-clockwise seen from outside gives a positive volume


def test_part_ids_cover_15_connected_parts(model, rest):
    ids = rest.part_ids
    assert ids.dtype == np.int64 and ids.min() == 1 and ids.max() == len(PART_NAMES) == 15
    faces = rest.faces
    for part in range(1, 16):
        verts = np.flatnonzero(ids == part)
        assert verts.size > 5, PART_NAMES[part - 1]
        keep = (ids[faces] == part).all(axis=1)
        f = faces[keep]
        local = -np.ones(ids.shape[0], dtype=np.int64)
        local[verts] = np.arange(verts.size)
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        graph = coo_matrix((np.ones(len(e)), (local[e[:, 0]], local[e[:, 1]])), shape=(verts.size,) * 2)
        count, labels = connected_components(graph, directed=False)
        # one component holds (almost) every vertex of the part
        assert np.bincount(labels).max() >= 0.97 * verts.size, PART_NAMES[part - 1]


def test_left_parts_are_on_the_left(rest):
    v, ids = rest.vertices, rest.part_ids
    for name in ("upper_arm", "hand", "upper_leg", "foot"):
        left = v[ids == PART_NAMES.index(f"{name}_left") + 1, 0].mean()
        right = v[ids == PART_NAMES.index(f"{name}_right") + 1, 0].mean()
        assert left > 0 > right


def test_pose_is_deterministic_and_rotates_in_world_axes(model):
    shape = BodyShape(gender=0.2, weight=0.6)
    pose = rest_pose()
    pose[POSE_BONES.index("upperleg01.L")] = [-0.6, 0.0, 0.0]  # hip flexion: left leg forward
    a, b = model.forward(shape, pose), model.forward(shape, pose)
    np.testing.assert_array_equal(a.vertices, b.vertices)
    rest = model.forward(shape)
    assert a.keypoint("left_knee")[2] > rest.keypoint("left_knee")[2] + 0.15
    assert a.keypoint("right_knee") == pytest.approx(rest.keypoint("right_knee"), abs=1e-5)
    assert a.floor_offset == rest.floor_offset  # posing never moves the floor


def test_params_round_trip(model):
    shape = sample_shape(np.random.default_rng(5))
    motion = sample_motion(np.random.default_rng(5), "walk", 60)
    body = model.forward(shape, motion.pose(50))
    again = BodyModel.from_params(body.params())
    np.testing.assert_allclose(again.vertices, body.vertices, atol=1e-6)


def test_bad_pose_shape(model):
    with pytest.raises(InputError):
        model.forward(BodyShape(), np.zeros((3, 3), np.float32))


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
