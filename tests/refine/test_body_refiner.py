"""The body refiner (paper Sec. 4.3.4, Eq. bodyrefine) on a fixture sample with ground-truth observations.

The true body of the shirt fixture is perturbed in shape, pose and translation and refined against
the true garment masks and depths and the sample's 2D keypoints; the iteration counts are small so
the file runs in well under a minute on two cores.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from dmap.errors import ConfigError, InputError, NumericalError
from dmap.io import load_context
from dmap.refine.body import TERMS, AnnyBody, body_errors, perturb_body, refine_body, render_body
from dmap.refine.settings import BodyRefineSettings
from dmap.testing import oracle_pipeline
from dmap.types import BodyEstimate, Observations

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"


@pytest.fixture(scope="module")
def case(registry):
    """(observations with the true body, observations with a perturbed body) of the shirt fixture."""
    ctx = load_context(FIXTURE / "shirt" / "000000.npz")
    observations = oracle_pipeline(registry=registry).run(ctx).observations
    wrong = perturb_body(observations.body, 0, shape_std=0.05, pose_std=0.1, translation_std=0.02)
    return observations, dataclasses.replace(observations, body=wrong)


def _only(*terms: str, **changes) -> BodyRefineSettings:
    weights = {key: (BodyRefineSettings().weights.__dict__[key] if key in terms else 0.0) for key in TERMS}
    return BodyRefineSettings(weights=weights, **changes)


def _with_body(observations: Observations, body: BodyEstimate) -> Observations:
    return dataclasses.replace(observations, body=body)


def _ahead_of_the_garment(observations: Observations, body: BodyEstimate, margin: float = 0.005) -> float:
    """Fraction of the body vertices at garment pixels that lie more than ``margin`` in front of D^g."""
    camera, m = observations.camera, observations.mapping
    h, w = camera.image_shape
    counts = []
    for view in ("front", "back"):
        pix, depth = camera.project(np.asarray(body.vertices, np.float64), view)
        col, row = np.floor(np.asarray(pix)).astype(int).T
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        col, row, depth = col[inside], row[inside], np.asarray(depth)[inside]
        garment = getattr(m, f"mask_{view}")[row, col]
        ahead = depth[garment] < getattr(m, f"depth_{view}")[row, col][garment] - margin
        counts.append((ahead.sum(), garment.sum()))
    return sum(a for a, _ in counts) / max(sum(n for _, n in counts), 1)


def test_refinement_brings_a_perturbed_body_closer_to_the_truth(case):
    observations, perturbed = case
    before = body_errors(perturbed.body, observations.body)
    result = refine_body(perturbed, BodyRefineSettings(iterations=60))
    after = body_errors(result.body, observations.body)
    assert before["vertex_cm"] > 5.0, before
    assert after["vertex_cm"] < 0.7 * before["vertex_cm"] and after["keypoint_cm"] < before["keypoint_cm"], (before, after)
    d = result.diagnostics
    assert d["losses"]["end"]["total"] < 0.2 * d["losses"]["start"]["total"]
    assert d["keypoints"] == "observed" and "upper_torso" in d["clothed_parts"] and d["timings"]["total"] > 0
    # the refined estimate is anny of its parameters placed rigidly, with S and D^b of its vertices
    refined = result.body
    AnnyBody(refined)
    rendered = render_body(observations.camera, refined.vertices, refined.faces, refined.part_ids)
    np.testing.assert_array_equal(refined.part_seg_front, rendered["parts_front"])
    np.testing.assert_array_equal(refined.depth_back, rendered["depth_back"])
    assert not np.array_equal(refined.part_seg_front, perturbed.body.part_seg_front)
    assert refined.keypoints2d is perturbed.body.keypoints2d and refined.camera is perturbed.body.camera


def test_the_true_body_stays_where_it_is(case):
    observations, _ = case
    result = refine_body(observations, BodyRefineSettings(iterations=20))
    assert body_errors(result.body, observations.body)["vertex_cm"] < 1.0


def test_with_every_weight_at_zero_the_body_does_not_move(case):
    _, perturbed = case
    result = refine_body(perturbed, _only(iterations=5))
    np.testing.assert_allclose(result.body.vertices, perturbed.body.vertices, atol=1e-4)
    assert result.diagnostics["losses"]["start"]["total"] == 0.0


@pytest.mark.parametrize("term", ["mask", "coverage", "order", "joints"])
def test_each_term_alone_lowers_itself_and_moves_the_body(case, term):
    observations, _ = case
    # a body 4 cm to the side and 3 cm towards the camera: outside the mask, ahead of the garment
    anny = AnnyBody(observations.body)
    moved = anny.build(observations.body, anny.shape0.numpy(), anny.pose0.numpy(), np.array([0.04, 0.0, 0.03]),
                       observations.camera)
    result = refine_body(_with_body(observations, moved), _only(term, iterations=15))
    losses = result.diagnostics["losses"]
    assert losses["start"][term] > 0 and losses["end"][term] < 0.7 * losses["start"][term], losses
    others = [key for key in TERMS if key != term]
    assert losses["start"]["total"] == pytest.approx(getattr(BodyRefineSettings().weights, term) * losses["start"][term])
    assert all(losses["start"][key] >= 0 for key in others)
    assert np.abs(result.body.vertices - moved.vertices).max() > 1e-3


def test_the_order_term_removes_the_penetrations_of_the_garment_into_the_body(case):
    observations, _ = case
    anny = AnnyBody(observations.body)
    ahead = anny.build(observations.body, anny.shape0.numpy(), anny.pose0.numpy(), np.array([0.0, 0.0, 0.03]),
                       observations.camera)
    before = _ahead_of_the_garment(observations, ahead)
    refined = refine_body(_with_body(observations, ahead), _only("order", "shape", "pose", iterations=40)).body
    after = _ahead_of_the_garment(observations, refined)
    assert _ahead_of_the_garment(observations, observations.body) < 0.03  # pixels at the garment edges
    assert before > 0.1 and after < 0.15 * before, (before, after)


def test_the_joint_term_follows_perturbed_keypoints(case):
    observations, _ = case
    body, camera = observations.body, observations.camera
    shifted = body.keypoints2d.copy()
    shifted[:, 0] += 3.0  # three pixels to the right
    seen = shifted[:, 2] > 0.5
    result = refine_body(_with_body(observations, dataclasses.replace(body, keypoints2d=shifted)),
                         _only("joints", iterations=40))
    anny = AnnyBody(body)

    def gap(estimate: BodyEstimate) -> float:
        pix, _ = camera.project(anny.keypoints(torch.as_tensor(estimate.vertices, dtype=torch.float64)).numpy(), "front")
        return float(np.linalg.norm(np.asarray(pix) - shifted[:, :2], axis=1)[seen].mean())

    assert gap(body) == pytest.approx(3.0, abs=1e-3) and gap(result.body) < 1.0, gap(result.body)
    assert (result.body.vertices - body.vertices)[:, 0].mean() > 0


def test_without_observed_keypoints_the_estimate_projects_its_own(case):
    observations, perturbed = case
    own = _with_body(perturbed, dataclasses.replace(perturbed.body, keypoints2d=None))
    result = refine_body(own, _only("joints", iterations=3))
    assert result.diagnostics["keypoints"] == "own" and result.diagnostics["losses"]["start"]["joints"] < 1e-6


def test_a_diverging_optimisation_is_a_one_line_numerical_error_that_keeps_the_last_good_body(case):
    _, perturbed = case
    with pytest.raises(NumericalError) as info:
        refine_body(perturbed, BodyRefineSettings(iterations=10, pose_lr=5.0, max_step=0.05))
    message = str(info.value)
    assert "\n" not in message and "body_refiner: the optimisation diverged" in message and "pose_lr" in message
    last = info.value.last_good
    assert isinstance(last, BodyEstimate) and np.isfinite(last.vertices).all()


def test_nan_in_a_term_is_named(case, monkeypatch):
    _, perturbed = case
    import dmap.refine.body as body_module

    calls = {"n": 0}
    real = body_module.coverage_gap

    def poisoned(*args):
        calls["n"] += 1
        value = real(*args)
        return value * float("nan") if calls["n"] > 2 else value

    monkeypatch.setattr(body_module, "coverage_gap", poisoned)
    with pytest.raises(NumericalError) as info:
        refine_body(perturbed, BodyRefineSettings(iterations=10))
    assert "\n" not in str(info.value) and "coverage is nan" in str(info.value) and "iteration 2" in str(info.value)


def test_a_body_estimate_without_anny_parameters_is_refused(case):
    observations, _ = case
    other = dataclasses.replace(observations.body, model="smpl", params={"betas": np.zeros(10)})
    with pytest.raises(InputError, match="anny body estimate"):
        refine_body(_with_body(observations, other))


def test_settings_are_checked_in_one_line():
    with pytest.raises(ConfigError, match=r"^pose_lr=0.0 must be > 0$"):
        BodyRefineSettings(pose_lr=0.0)
    with pytest.raises(ConfigError, match=r"^weights.order=-1.0 must be >= 0$"):
        BodyRefineSettings(weights={"order": -1.0})
    from dmap_plugins.refiners import AnnyFitRefinerConfig

    with pytest.raises(ConfigError, match=r"^body_refiner.iterations=-1 must be >= 0$"):
        AnnyFitRefinerConfig(iterations=-1)


def test_the_plugin_is_the_default_and_composes_from_the_hydra_config(registry):
    from dmap.cli.config import compose
    from dmap.pipeline import Pipeline

    assert compose("reconstruct", registry=registry).body_refiner.name == "anny_fit"
    cfg = compose("reconstruct", ["experiment=ground_truth_mapping", "garment_prior=oracle", "garment_refiner=none",
                                  "body_refiner.iterations=5", "body_refiner.threads=1"], registry=registry)
    pipeline = Pipeline.from_config(cfg, registry)
    result = pipeline.run(load_context(FIXTURE / "shirt" / "000000.npz"))
    estimated = result.observations.body
    assert result.body is not estimated and result.body.vertices.shape == estimated.vertices.shape
    assert body_errors(result.body, estimated)["vertex_cm"] < 2.0  # the true body stays near the true body


def test_the_body_of_the_lowest_objective_is_kept_when_adam_climbs(case):
    # from the true body, steps far too large make the objective rise: the start is kept, not the last step
    observations, _ = case
    result = refine_body(observations, BodyRefineSettings(iterations=8, pose_lr=0.3, max_step=10.0))
    losses = result.diagnostics["losses"]
    assert losses["kept"]["total"] < losses["end"]["total"]
    assert result.diagnostics["kept_iteration"] < 8
    assert body_errors(result.body, observations.body)["vertex_cm"] < 1.0
