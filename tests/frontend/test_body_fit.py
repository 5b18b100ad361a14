"""The keypoint and silhouette fit of anny on a fixture sample, through the body estimator stage."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.errors import ConfigError, InputError
from dmap.frontend.body_fit import fit_body
from dmap.frontend.evaluate import root_aligned_error_cm, sample_keypoints
from dmap.frontend.keypoints import write_keypoints
from dmap.frontend.settings import KeypointFitSettings
from dmap.frontend.types import PersonSegmentation
from dmap.types import RunContext
from tests.frontend.conftest import fixture_sample


def test_the_fit_recovers_the_body_better_than_the_rest_pose(registry, tmp_path):
    from dmap.body import BodyModel
    from dmap.refine.body import AnnyBody

    sample = fixture_sample("shirt")
    r = sample.renders
    garment = r["garment_mask_front"]
    person = garment | (r["body_parts_front"] > 0)
    inp = sample.to_input()
    kp = sample_keypoints(sample, 1.0, np.random.default_rng(0), in_frame_only=False)
    write_keypoints(tmp_path / f"{inp.name}.json", kp, inp.size)
    config = {"name": "keypoint_fit", "keypoints": {"file": str(tmp_path)},
              "fit": {"iterations": 80, "output_resolution": "low"}}
    estimator = registry.create("body_estimator", registry.config("body_estimator", config))
    body = estimator.estimate(inp, PersonSegmentation(garment, "shirt", 1.0, person), RunContext(inp))

    weights = np.asarray(BodyModel("low")._keypoint_regressor[0], np.float64)
    truth = np.asarray(sample.body_vertices, np.float64)
    start = fit_body(kp, inp.size, person, garment, KeypointFitSettings(iterations=0, output_resolution="low"))
    fitted, rest = root_aligned_error_cm(body.vertices, truth, weights), root_aligned_error_cm(start.vertices, truth, weights)
    assert fitted < rest - 0.5, (fitted, rest)      # measured: 5.3 against 6.6 cm (120 iterations)
    # the estimate is what the later stages expect: anny of its params, renders of its camera, its keypoints
    AnnyBody(body)
    pix, _ = body.camera.project(weights @ np.asarray(body.vertices, np.float64), "front")
    assert np.linalg.norm(np.asarray(pix) - kp[:, :2], axis=1).mean() < 3.0
    assert body.camera.image_shape == inp.size and body.keypoints2d.shape == (23, 3)
    assert set(np.unique(body.part_seg_front)) >= {0, 1, 2} and (body.depth_front[body.part_seg_front > 0] > 0).all()
    # the fitted camera's scale is that of the sample's within the size the shape prior gets wrong
    assert 0.85 < body.camera.pixel_size / sample.camera.pixel_size < 1.15


def test_too_few_keypoints_are_refused():
    kp = np.zeros((23, 3))
    kp[:3] = [[10, 10, 1], [20, 10, 1], [15, 20, 1]]
    with pytest.raises(InputError, match="3 keypoints"):
        fit_body(kp, (128, 128))


def test_keypoints_from_a_model_that_is_not_installed_fail_when_the_stage_is_built(registry):
    config = {"name": "keypoint_fit", "keypoints": {"model": "dmap_no_such_module:estimate"}}
    with pytest.raises(ConfigError, match="keypoints.file"):
        registry.create("body_estimator", registry.config("body_estimator", config))
