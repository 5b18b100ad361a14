"""Tests of dmap.body, the body model (anny in the world frame), on the low-res anny (1,229 vertices)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from dmap.body import PART_NAMES, POSE_BONES, BodyModel, BodyShape, cache_dirs, part_mask, rest_pose
from dmap.errors import InputError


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
    shape = BodyShape(gender=0.9, age=0.8, weight=0.35, height=0.6)
    pose = rest_pose()
    pose[POSE_BONES.index("upperarm01.R")] = [0.0, 0.3, -0.5]
    pose[POSE_BONES.index("lowerleg01.L")] = [0.7, 0.0, 0.0]
    body = model.forward(shape, pose)
    again = BodyModel.from_params(body.params())
    np.testing.assert_allclose(again.vertices, body.vertices, atol=1e-6)


def test_bad_pose_shape(model):
    with pytest.raises(InputError):
        model.forward(BodyShape(), np.zeros((3, 3), np.float32))


def test_part_mask_selects_the_named_parts(rest):
    ids = rest.part_ids
    legs = part_mask(ids, ("upper_leg_left", "upper_leg_right"))
    assert legs.dtype == bool and legs.shape == ids.shape
    np.testing.assert_array_equal(legs, (ids == PART_NAMES.index("upper_leg_left") + 1)
                                  | (ids == PART_NAMES.index("upper_leg_right") + 1))
    assert not part_mask(ids, ()).any() and part_mask(ids, PART_NAMES).all()


def test_method_code_does_not_import_the_synthetic_world():
    import subprocess
    import sys

    code = ("import sys, dmap.body, dmap.geometry.frames, dmap.geometry.skinning, dmap.isp.anchor, dmap._warp; "
            "bad = [m for m in sys.modules if m.startswith('dmap.synth')]; assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
