"""The keypoint file format and the keypoint-model hook."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dmap.errors import ConfigError, InputError
from dmap.frontend.keypoints import KEYPOINT_NAMES, load_keypoint_model, read_keypoints, write_keypoints


def test_the_names_are_the_body_models():
    from dmap.body import BodyModel

    assert BodyModel("low")._keypoint_regressor[1] == KEYPOINT_NAMES


def test_named_keypoints_are_read_and_scaled_to_the_loaded_image(tmp_path):
    path = tmp_path / "kp.json"
    path.write_text(json.dumps({"image_size": [400, 200], "keypoints": {"nose": [100, 50, 2], "left_hip": [10, 20]}}))
    kp = read_keypoints(path, (100, 200))                       # loaded at half size
    assert kp.shape == (len(KEYPOINT_NAMES), 3)
    np.testing.assert_allclose(kp[0], [50, 25, 2])
    np.testing.assert_allclose(kp[KEYPOINT_NAMES.index("left_hip")], [5, 10, 1])
    assert (kp[1:11, 2] == 0).all()
    # without image_size the points are in the file's pixels, scaled by how the photo was loaded
    path.write_text(json.dumps({"keypoints": [[8.0, 4.0, 1.0]] * 17}))
    kp = read_keypoints(path, (100, 200), scale=0.5)
    np.testing.assert_allclose(kp[3], [4, 2, 1]) and np.testing.assert_allclose(kp[20], 0)


def test_write_then_read_gives_the_same_points(tmp_path):
    rng = np.random.default_rng(0)
    kp = np.concatenate([rng.uniform(0, 100, (23, 2)), (rng.random((23, 1)) > 0.3) * 2.0], 1)
    back = read_keypoints(write_keypoints(tmp_path / "kp.json", kp, (120, 100)), (120, 100))
    np.testing.assert_allclose(back[kp[:, 2] > 0], kp[kp[:, 2] > 0], atol=0.01)


@pytest.mark.parametrize("content, message", [
    ("not json", "not readable JSON"),
    ('{"points": []}', "no 'keypoints'"),
    ('{"keypoints": {"nose_tip": [1, 2, 1]}}', "unknown keypoint 'nose_tip'"),
    ('{"keypoints": [[1, 2, 1]]}', r"\(23, 3\) or \(17, 3\)"),
    ('{"keypoints": {"nose": [1, 2, -1]}}', "confidences must be >= 0"),
    ('{"image_size": [100, 100], "keypoints": {"nose": [1, 2]}}', "mark the keypoints on this photo"),
])
def test_bad_keypoint_files_are_refused_in_one_line(tmp_path, content, message):
    path = tmp_path / "kp.json"
    path.write_text(content)
    with pytest.raises(InputError, match=message) as err:
        read_keypoints(path, (100, 200))
    assert "\n" not in str(err.value)


def test_a_missing_keypoint_model_says_how_to_give_keypoints_instead():
    with pytest.raises(ConfigError, match="keypoints.file"):
        load_keypoint_model("dmap_no_such_module:estimate")
    with pytest.raises(ConfigError, match="has no nothing_here"):
        load_keypoint_model("dmap.frontend.keypoints:nothing_here")
    with pytest.raises(ConfigError, match="module:function"):
        load_keypoint_model("no_colon")
    assert load_keypoint_model("dmap.frontend.keypoints:check_keypoints") is not None
