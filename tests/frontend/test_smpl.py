"""The optional SMPL body estimator, with a stand-in SMPL model file built from anny's own mesh.

dmap never has SMPL's licensed file, so the tests write one in SMPL's format (24 joints, SMPL's
kinematic tree, blend shapes of zeros) whose template is anny's low-resolution rest body: posing it
moves known vertex groups about known joints, and the anny fit must follow.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from dmap.errors import InputError, ModelFileError
from dmap.frontend.smpl import JOINT_KEYPOINTS, SMPL_JOINTS, SmplModel, read_smpl_params, smpl_observations
from dmap.types import RunContext

SIZE = 256
CAMERA = [2.2, 0.0, 0.9]  # the photo spans 2.2 m, centred at the height of the hips


@pytest.fixture(scope="module")
def stand_in(tmp_path_factory):
    """An SMPL-format .npz whose template is anny's low rest body, and that body's keypoints."""
    from dmap.body import BodyModel, BodyShape, rest_pose
    from dmap.frontend.keypoints import KEYPOINT_NAMES

    model = BodyModel("low")
    body = model.forward(BodyShape(), rest_pose())
    v = np.asarray(body.vertices, np.float64)
    reg = np.asarray(model._keypoint_regressor[0], np.float64)
    row = {name: reg[KEYPOINT_NAMES.index(name)] for name in KEYPOINT_NAMES}
    j = np.zeros((SMPL_JOINTS, len(v)))
    for name, index in JOINT_KEYPOINTS.items():
        j[index] = row[name]
    pelvis = (row["left_hip"] + row["right_hip"]) / 2
    neck = (row["left_shoulder"] + row["right_shoulder"]) / 2
    j[0], j[3], j[6], j[9], j[12] = pelvis, 0.75 * pelvis + 0.25 * neck, (pelvis + neck) / 2, 0.25 * pelvis + 0.75 * neck, neck
    j[13], j[14], j[15] = (neck + row["left_shoulder"]) / 2, (neck + row["right_shoulder"]) / 2, row["nose"]
    j[10], j[11], j[22], j[23] = row["left_big_toe"], row["right_big_toe"], row["left_wrist"], row["right_wrist"]
    joints = j @ v
    nearest = np.argmin(np.linalg.norm(v[:, None] - joints[None, :22], axis=2), axis=1)
    weights = np.eye(SMPL_JOINTS)[nearest]
    path = tmp_path_factory.mktemp("smpl") / "SMPL_STAND_IN.npz"
    np.savez(path, v_template=v, shapedirs=np.zeros((len(v), 3, 10)), posedirs=np.zeros((len(v), 3, 207)),
             J_regressor=j, weights=weights, f=np.asarray(body.faces, np.int64))
    return path


def _params(tmp_path, body_pose=None):
    params = {"betas": [0.0] * 10, "body_pose": (np.zeros(69) if body_pose is None else body_pose).tolist(),
              "global_orient": [0.0, 0.0, 0.0], "camera": CAMERA}
    path = tmp_path / "photo.json"
    path.write_text(json.dumps(params))
    return path


def _photo():
    from dmap.frontend.types import PhotoInput

    return PhotoInput(image=np.full((3, SIZE, SIZE), 0.5, np.float32), name="photo", original_size=(SIZE, SIZE),
                      scale=1.0)


def _fitted_keypoints(body) -> np.ndarray:
    from dmap.body import BodyModel

    reg = np.asarray(BodyModel("full")._keypoint_regressor[0], np.float64)
    pix, _ = body.camera.project(reg @ np.asarray(body.vertices, np.float64), "front")
    return np.asarray(pix)


def test_the_forward_pass_poses_about_the_joints(stand_in):
    model = SmplModel(stand_in)
    rest_v, rest_j = model.forward(np.zeros(10), np.zeros(69), np.zeros(3))
    assert np.allclose(rest_v, model.v_template) and np.allclose(rest_j, model.j_regressor @ model.v_template)
    pose = np.zeros((23, 3))
    pose[18 - 1] = [0.0, 0.0, 1.0]  # the left elbow, about the viewing axis
    v, j = model.forward(np.zeros(10), pose, np.zeros(3), transl=[0.1, 0.0, 0.0])
    assert np.allclose(j[:18], rest_j[:18] + [0.1, 0.0, 0.0])  # the joints above it stay
    bone = rest_j[20] - rest_j[18]
    assert np.linalg.norm(j[20] - j[18]) == pytest.approx(np.linalg.norm(bone))  # a rigid forearm
    assert np.linalg.norm(j[20] - rest_j[20] - [0.1, 0, 0]) > 0.1  # that moved


def test_anny_follows_an_smpl_body_with_a_bent_elbow(registry, stand_in, tmp_path):
    pose = np.zeros(69)
    pose[3 * (18 - 1) + 2] = 1.0  # the left elbow bent by 1 rad about the viewing axis
    config = {"name": "smpl", "model_file": str(stand_in), "params": str(tmp_path),
              "fit": {"iterations": 80}}
    estimator = registry.create("body_estimator", registry.config("body_estimator", config))
    _params(tmp_path, pose)
    inp = _photo()
    seg_mask = np.zeros((SIZE, SIZE), bool)
    seg_mask[110:150, 112:144] = True  # a garment on the torso
    from dmap.types import Segmentation

    body = estimator.estimate(inp, Segmentation(seg_mask, "shirt", 1.0), RunContext(inp))
    wanted = smpl_observations(SmplModel(stand_in), read_smpl_params(tmp_path / "photo.json"), (SIZE, SIZE))
    kp = wanted["keypoints"]
    from dmap.frontend.keypoints import KEYPOINT_NAMES

    wrist = KEYPOINT_NAMES.index("left_wrist")
    fitted = _fitted_keypoints(body)
    rest = smpl_observations(SmplModel(stand_in), read_smpl_params(_params(tmp_path)), (SIZE, SIZE))["keypoints"]
    assert np.linalg.norm(rest[wrist, :2] - kp[wrist, :2]) > 12  # the bend moves the wrist this far
    assert np.linalg.norm(fitted[wrist] - kp[wrist, :2]) < 2.5, (fitted[wrist], kp[wrist])  # measured 0.2
    known = kp[:, 2] > 0
    assert np.linalg.norm(fitted[known] - kp[known, :2], axis=1).mean() < 2  # measured 0.5
    assert body.camera.image_shape == inp.size and body.keypoints2d.shape == (23, 3)
    assert wanted["silhouette"].sum() > 2000  # the body's silhouette, filled


def test_bad_smpl_files_are_refused_in_one_line(stand_in, tmp_path):
    pickle = tmp_path / "SMPL_NEUTRAL.pkl"
    pickle.write_bytes(b"not opened")
    with pytest.raises(ModelFileError, match="never loads"):
        SmplModel(pickle)
    with pytest.raises(ModelFileError, match="does not exist"):
        SmplModel(tmp_path / "none.npz")
    with np.load(stand_in) as d:
        arrays = dict(d)
    np.savez(tmp_path / "no_weights.npz", **{k: v for k, v in arrays.items() if k != "weights"})
    with pytest.raises(ModelFileError, match="lacks weights"):
        SmplModel(tmp_path / "no_weights.npz")
    np.savez(tmp_path / "smplx.npz", **{**arrays, "weights": np.zeros((len(arrays["v_template"]), 55))})
    with pytest.raises(ModelFileError, match="SMPL-X"):
        SmplModel(tmp_path / "smplx.npz")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"betas": [0] * 10, "body_pose": [0] * 60, "global_orient": [0, 0, 0], "camera": CAMERA}))
    with pytest.raises(InputError, match="body_pose"):
        read_smpl_params(bad)
    bad.write_text(json.dumps({"betas": [0] * 10, "body_pose": [0] * 69, "global_orient": [0, 0, 0],
                               "camera": [0.0, 0, 0]}))
    with pytest.raises(InputError, match="extent"):
        read_smpl_params(bad)
