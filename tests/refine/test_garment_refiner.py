"""The garment refiner (paper Sec. 4.3.3) on fixture samples with ground-truth observations.

A garment moved away from the truth (a smooth displacement of a few centimetres plus noise) is
refined against the true observations; the iteration counts are small so the file runs in about a
minute on two cores.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from dmap.errors import ConfigError, NumericalError
from dmap.evaluate import score
from dmap.io import load_context
from dmap.physics import drape_quality
from dmap.refine.garment import pattern_rest_state, refine_garment
from dmap.refine.losses import ImageLosses, uv_map_weights
from dmap.refine.settings import GarmentRefinerSettings
from dmap.testing import oracle_pipeline
from dmap.types import GarmentEstimate, PosedGarment

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"


def _fast(**changes) -> GarmentRefinerSettings:
    # the fixture's G_rest is the true pattern: every face keeps its pattern triangle (strain_trust=0)
    settings = GarmentRefinerSettings(ndf={"iterations": 40}, vertices={"iterations": 30}, strain_trust=0.0)
    return dataclasses.replace(settings, **changes)


def _perturbed(garment: GarmentEstimate, amplitude: float = 0.02, noise: float = 0.003) -> GarmentEstimate:
    v = np.asarray(garment.posed.mesh.vertices, np.float64)
    c = v.mean(0)
    smooth = np.stack([np.sin(3 * (v[:, 1] - c[1]) + 0.5), 0.5 * np.cos(4 * (v[:, 0] - c[0])),
                       np.sin(2 * (v[:, 1] - c[1])) * np.cos(3 * (v[:, 0] - c[0]))], 1)
    moved = v + amplitude * smooth + np.random.default_rng(0).normal(0.0, noise, v.shape)
    mesh = dataclasses.replace(garment.posed.mesh, vertices=moved.astype(np.float32))
    return GarmentEstimate(garment.rest, PosedGarment(mesh))


@pytest.fixture(scope="module", params=["shirt"])
def case(request, registry):
    """(run context, observations, true garment, perturbed garment) of one fixture sample."""
    ctx = load_context(FIXTURE / request.param / "000000.npz")
    result = oracle_pipeline(registry=registry).run(ctx)
    return ctx, result.observations, result.prior, _perturbed(result.prior)


def test_refinement_brings_a_perturbed_garment_back_to_the_truth(case):
    ctx, observations, _, start = case
    refined = refine_garment(start, observations, _fast())
    before, after = score(start.posed.mesh, ctx.ground_truth), score(refined.posed.mesh, ctx.ground_truth)
    assert after["chamfer_cm"] < 0.5 * before["chamfer_cm"], (before, after)
    assert after["iou"] > before["iou"] and after["normal_consistency"] > before["normal_consistency"]
    assert refined.rest is start.rest and refined.posed.uv_map is None
    d = refined.diagnostics
    assert d["losses"]["vertices"]["total"] < d["losses"]["displacement field"]["total"] < d["losses"]["start"]["total"]
    assert set(d["timings"]) >= {"ndf", "vertices", "total"}


def test_each_phase_can_be_switched_off(case):
    ctx, observations, _, start = case
    cd0 = score(start.posed.mesh, ctx.ground_truth)["chamfer_cm"]
    field_only = refine_garment(start, observations, _fast(vertices={"enabled": False}))
    vertex_only = refine_garment(start, observations, _fast(ndf={"enabled": False}))
    assert "vertices" not in field_only.diagnostics["timings"] and "ndf" not in vertex_only.diagnostics["timings"]
    for refined in (field_only, vertex_only):
        assert score(refined.posed.mesh, ctx.ground_truth)["chamfer_cm"] < cd0
    neither = refine_garment(start, observations, _fast(ndf={"enabled": False}, vertices={"enabled": False}))
    np.testing.assert_array_equal(neither.posed.mesh.vertices, start.posed.mesh.vertices)


def test_physics_keeps_strain_and_penetration_in_the_range_of_the_drape(case):
    ctx, observations, truth, start = case
    refined = refine_garment(start, observations, _fast())
    rest, _ = pattern_rest_state(truth.rest.mesh)
    faces = truth.posed.mesh.mesh_faces
    body = observations.body
    drape = drape_quality(truth.posed.mesh.vertices, faces, body.vertices, body.faces, rest)
    ours = drape_quality(refined.posed.mesh.vertices, faces, body.vertices, body.faces, rest)
    perturbed = drape_quality(start.posed.mesh.vertices, faces, body.vertices, body.faces, rest)
    # the noise stretches edges by 12% on average; refined, they are within 3% of the pattern (the
    # simulated drape: 0.3%) and none by more than 30%
    assert ours["stretch_abs_mean"] < min(0.3 * perturbed["stretch_abs_mean"], drape["stretch_abs_mean"] + 0.03), ours
    assert ours["stretch_max"] < min(0.3, perturbed["stretch_max"]), ours
    assert ours["penetration_fraction"] < 0.01, ours


def test_without_physics_the_strain_grows(case):
    # the physics terms are what keep the edges near their pattern lengths
    _, observations, truth, start = case
    rest, _ = pattern_rest_state(truth.rest.mesh)
    faces, body = truth.posed.mesh.mesh_faces, observations.body
    free = dataclasses.replace(_fast(), weights={"strain": 0.0, "bending": 0.0, "gravity": 0.0, "collision": 0.0})
    stretch = [drape_quality(g.posed.mesh.vertices, faces, body.vertices, body.faces, rest)["stretch_abs_mean"]
               for g in (refine_garment(start, observations, free), refine_garment(start, observations, _fast()))]
    assert stretch[1] < stretch[0]


def test_a_diverging_phase_is_a_one_line_numerical_error_that_keeps_the_last_good_mesh(case):
    _, observations, _, start = case
    with pytest.raises(NumericalError) as info:
        refine_garment(start, observations, _fast(ndf={"enabled": False}, vertices={"lr": 10.0}))
    message = str(info.value)
    assert "\n" not in message and "vertices phase diverged" in message and "garment_refiner.vertices.lr" in message
    last = info.value.last_good.posed.mesh.vertices
    assert np.isfinite(last).all() and np.abs(last - start.posed.mesh.vertices).max() < 0.05


def test_nan_in_a_term_is_named(case, monkeypatch):
    _, observations, _, start = case
    import dmap.refine.garment as garment_module

    calls = {"n": 0}
    real = garment_module.strain_energy

    def poisoned(x, rest, material):
        calls["n"] += 1
        value = real(x, rest, material)
        return value * float("nan") if calls["n"] > 4 else value

    monkeypatch.setattr(garment_module, "strain_energy", poisoned)
    with pytest.raises(NumericalError) as info:
        refine_garment(start, observations, _fast())
    assert "\n" not in str(info.value) and "strain is nan" in str(info.value)
    assert "displacement field phase diverged at iteration 3" in str(info.value)


def test_the_uv_map_term_reads_the_true_garment_at_the_observed_cells(case):
    # Eq. (luv) on the true garment: U~ of exact pixels is the true surface within a few millimetres
    _, observations, truth, _ = case
    cells, vertices, weights = uv_map_weights(truth.posed.mesh, np.asarray(observations.partial_uv.mask))
    assert len(cells) > 0.9 * observations.partial_uv.mask.sum()
    np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-5)
    x = np.asarray(truth.posed.mesh.vertices)
    points = (weights[..., None] * x[vertices]).sum(1)
    target = np.asarray(observations.partial_uv.positions)[cells[:, 0], :, cells[:, 1], cells[:, 2]]
    assert np.median(np.linalg.norm(points - target, axis=1)) < 0.005


def test_image_terms_are_small_at_the_truth_and_see_both_views(case):
    _, observations, truth, start = case
    at_truth = ImageLosses(observations, truth.posed.mesh)
    terms = {k: float(v) for k, v in at_truth(torch.as_tensor(truth.posed.mesh.vertices)).items()}
    moved = ImageLosses(observations, start.posed.mesh)
    worse = {k: float(v) for k, v in moved(torch.as_tensor(start.posed.mesh.vertices)).items()}
    for key in ("mask", "depth", "normal", "uv", "uv_map"):
        assert terms[key] < worse[key], (key, terms, worse)
    assert terms["depth"] < 0.1 and terms["mask"] < 0.03 and terms["normal"] < 0.05
    assert all(len(at_truth.visible[view]) > 0.2 * len(truth.posed.mesh.vertices) for view in ("front", "back"))


def test_front_only_observations_use_the_front_view_alone(case):
    _, observations, _, start = case
    partial = dataclasses.replace(observations.partial_uv, views=("front",))
    front_only = dataclasses.replace(observations, partial_uv=partial)
    losses = ImageLosses(front_only, start.posed.mesh)
    assert losses.views == ("front",) and set(losses.visible) == {"front"}


def test_settings_are_checked_in_one_line():
    with pytest.raises(ConfigError, match=r"^ndf.lr=0.0 must be > 0$"):
        GarmentRefinerSettings(ndf={"lr": 0.0})
    with pytest.raises(ConfigError, match=r"^weights.depth=-1.0 must be >= 0$"):
        GarmentRefinerSettings(weights={"depth": -1.0})


def test_the_plugin_is_the_default_and_composes_from_the_hydra_config(registry):
    from dmap.cli.config import compose
    from dmap.pipeline import Pipeline

    assert compose("reconstruct", registry=registry).garment_refiner.name == "displacement_field"
    assert compose("reconstruct", ["experiment=no_refine"], registry=registry).garment_refiner.name == "none"
    cfg = compose("reconstruct", ["experiment=ground_truth_mapping", "garment_prior=oracle", "body_refiner=none",
                                  "garment_refiner.ndf.iterations=10",
                                  "garment_refiner.vertices.iterations=10", "garment_refiner.threads=1"],
                  registry=registry)
    pipeline = Pipeline.from_config(cfg, registry)
    ctx = load_context(FIXTURE / "shirt" / "000000.npz")
    result = pipeline.run(ctx)
    assert result.garment is not result.prior.posed and "losses" not in result.prior.diagnostics
    assert score(result.garment.mesh, ctx.ground_truth)["chamfer_cm"] < 0.2  # the truth stays the truth
    with pytest.raises(ConfigError, match="garment_refiner.vertices.iterations=-1 must be >= 0"):
        Pipeline.from_config(compose("reconstruct", ["garment_refiner=displacement_field",
                                                     "garment_refiner.vertices.iterations=-1"], registry), registry)


def test_a_face_the_posed_garment_collapses_gets_no_strain_term(case):
    # an untrusted face (posed far from its pattern) takes its posed triangle as rest shape, unless
    # the posed garment collapses it: then it is left out instead of failing the whole refinement
    _, _, truth, _ = case
    mesh = truth.rest.mesh
    posed = np.asarray(truth.posed.mesh.vertices, np.float64).copy()
    welded = np.asarray(mesh.mesh_faces)
    a, b, c = welded[0]
    posed[c] = 0.5 * (posed[a] + posed[b])  # face 0 now has zero area (and its edges change length)
    _, all_faces = pattern_rest_state(mesh, 0.0)
    _, strain_rest = pattern_rest_state(mesh, 0.0, posed, trust=0.03)
    kept = {tuple(f) for f in strain_rest.faces.tolist()}
    assert tuple(welded[0]) not in kept
    assert len(strain_rest.faces) < len(all_faces.faces)
    assert torch.isfinite(strain_rest.rest_inv).all()



def test_the_refiner_runs_with_deterministic_kernels_and_restores_the_setting(case, monkeypatch):
    # multi-threaded CPU scatter kernels sum in a varying order: on a 9k-vertex validation garment
    # two runs of the defaults differed by 0.6 mm of CD; the refiner runs the deterministic ones
    import dmap.refine.garment as garment_module

    _, observations, _, start = case
    seen = []
    call = garment_module._Objective.__call__

    def recording(self, x):
        seen.append(torch.are_deterministic_algorithms_enabled())
        return call(self, x)

    monkeypatch.setattr(garment_module._Objective, "__call__", recording)
    refine_garment(start, observations, _fast(ndf={"iterations": 3}, vertices={"iterations": 2}))
    assert seen and all(seen)
    assert not torch.are_deterministic_algorithms_enabled()
