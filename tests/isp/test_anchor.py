"""Tests of dmap.isp.anchor on the fixture samples (anny bodies)."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.errors import InputError
from dmap.isp.anchor import ANCHOR_JOINTS, rest_anchor_point
from tiny_bundle import fixture_samples


@pytest.fixture(scope="module")
def samples():
    return {s.category: s for s in fixture_samples()}


def test_anchor_is_the_joint_of_the_rest_body(samples):
    from dmap.body import BodyModel, BodyShape

    for category, s in samples.items():
        a = rest_anchor_point(s.body_params, category)
        rest = BodyModel(s.body_params["resolution"]).forward(BodyShape.from_array(s.body_params["shape"]))
        np.testing.assert_allclose(a, rest.joint(ANCHOR_JOINTS[category]), atol=1e-6)
        # the simulated rest garment hangs around its anchor: within 40 cm in height
        assert abs(np.median(s.rest_vertices[:, 1]) - a[1]) < 0.4, category


def test_anchor_ignores_the_pose_and_follows_the_shape(samples):
    s = samples["shirt"]
    a = rest_anchor_point(s.body_params, "shirt")
    other_pose = dict(s.body_params, pose=np.zeros_like(np.asarray(s.body_params["pose"])) + 0.3)
    np.testing.assert_allclose(rest_anchor_point(other_pose, "shirt"), a, atol=1e-9)
    neck, pelvis = a, rest_anchor_point(s.body_params, "skirt")
    assert neck[1] - pelvis[1] > 0.3                  # the neck sits well above the pelvis


def test_anchor_errors():
    with pytest.raises(InputError, match="shape"):
        rest_anchor_point({"pose": []}, "shirt")
    with pytest.raises(InputError, match="shape"):
        rest_anchor_point(None, "shirt")
    with pytest.raises(InputError, match="category"):
        rest_anchor_point({"shape": [0.5] * 6}, "dress")
