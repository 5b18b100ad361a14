"""The pipeline's contracts: one builder, the run context, the framer, the refiners' rest garment."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dmap.errors import ConfigError, InputError
from dmap.io import load_context, write_reconstruction
from dmap.pipeline import Pipeline, PipelineSettings
from dmap.registry import build_registry
from dmap.testing import ORACLE_CONFIG, oracle_config, oracle_pipeline
from dmap.types import Framing, GarmentEstimate, RestGarment, RunContext

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"


@pytest.fixture(scope="module")
def registry():
    return build_registry(autoload=False)


def test_one_builder_takes_names_mappings_and_dataclasses(registry):
    prior = registry.get("garment_prior", "oracle").config_class(uv_resolution=32)
    config = {**oracle_config(garment_prior=prior), "segmenter": {"name": "oracle", "noise_std": 0.0},
              "pipeline": {"uv_resolution": 32, "use_back_view": False}, "unrelated": 1}
    pipeline = Pipeline.from_config(config, registry)
    assert pipeline.settings == PipelineSettings(uv_resolution=32, use_back_view=False)
    assert pipeline.stages["garment_prior"].resolution == 32
    with pytest.raises(InputError, match="the pipeline config has no framer"):
        Pipeline.from_config({k: v for k, v in config.items() if k != "framer"}, registry)
    with pytest.raises(ConfigError, match="segmenter 'oracle' has no setting 'noise'"):
        Pipeline.from_config({**config, "segmenter": {"name": "oracle", "noise": 1.0}}, registry)
    with pytest.raises(InputError, match="'segmentr' is no stage"):
        oracle_config(segmentr="oracle")


def test_the_ground_truth_rides_beside_the_input(registry):
    run = load_context(FIXTURE / "skirt" / "000000.npz")
    assert run.ground_truth is not None and not hasattr(run.input, "ground_truth")
    with pytest.raises(InputError, match="the oracle segmenter needs a synthetic sample with ground truth"):
        oracle_pipeline(registry=registry).run(run.input)  # the input alone, as a photo would come


def test_stages_keep_no_per_input_state_so_inputs_may_run_at_once(registry):
    """With noisy oracles, each input gets the same result alone, in another order, or in parallel."""
    pipeline = oracle_pipeline(registry=registry, mapping_model={"name": "oracle", "noise_std": 0.01})
    runs = [load_context(FIXTURE / c / "000000.npz") for c in ("skirt", "shirt", "trousers")]

    def partial(run):
        return np.asarray(pipeline.run(run).observations.partial_uv.positions)

    alone = [partial(r) for r in runs]
    reverse = [partial(r) for r in reversed(runs)][::-1]
    with ThreadPoolExecutor(3) as pool:
        parallel = list(pool.map(partial, runs))
    for a, b, c in zip(alone, reverse, parallel):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    exact = oracle_pipeline(registry=registry).run(runs[0]).observations.partial_uv.positions
    assert not np.array_equal(exact, alone[0])  # the noise is there
    other_seed = partial(replace(runs[0], seed=1))
    assert not np.array_equal(other_seed, alone[0])  # and follows the run's seed


def test_the_framer_sits_between_segmenter_and_estimators(registry):
    seen = {}

    class HalfScaleFramer:  # a stand-in for the photo front end's framer
        def frame(self, inp, segmentation, ctx):
            return Framing(inp, segmentation, np.diag([2.0, 2.0, 1.0]))

    class RecordingNormals:
        def __init__(self, oracle):
            self.oracle = oracle

        def estimate(self, inp, segmentation, ctx):
            seen["normals"] = (inp, segmentation)
            return self.oracle.estimate(inp, segmentation, ctx)

    pipeline = oracle_pipeline(registry=registry)
    assert type(pipeline.stages["framer"]).__name__ == "IdentityFramer"
    pipeline.stages["framer"] = HalfScaleFramer()
    pipeline.stages["normal_estimator"] = RecordingNormals(pipeline.stages["normal_estimator"])
    result = pipeline.run(load_context(FIXTURE / "shirt" / "000000.npz"))
    framing = result.observations.framing
    assert seen["normals"] == (framing.input, framing.segmentation)
    np.testing.assert_array_equal(framing.to_source, np.diag([2.0, 2.0, 1.0]))
    assert "framer" in result.timings
    with pytest.raises(InputError, match="framed image is 128x128 but its garment mask is 64x64"):
        Framing(framing.input, replace(framing.segmentation, garment_mask=framing.segmentation.garment_mask[:64, :64]))


def test_a_refiner_that_refits_the_rest_garment_reports_it(registry, tmp_path):
    class RestRefitter:
        def refine(self, garment, observations, ctx):
            mesh = garment.rest.mesh
            moved = replace(mesh, vertices=mesh.vertices + np.float32(0.01))
            return GarmentEstimate(RestGarment(garment.rest.latent, garment.rest.panel_mask, moved), garment.posed)

    pipeline = oracle_pipeline(registry=registry)
    pipeline.stages["garment_refiner"] = RestRefitter()
    result = pipeline.run(load_context(FIXTURE / "skirt" / "000000.npz"))
    np.testing.assert_allclose(result.rest.mesh.vertices, result.prior.rest.mesh.vertices + 0.01, atol=1e-6)
    out = write_reconstruction(result, tmp_path / "out")
    first = next(line for line in (out / "garment_rest.obj").read_text().splitlines() if line.startswith("v "))
    np.testing.assert_allclose([float(x) for x in first.split()[1:]], result.rest.mesh.vertices[0], atol=1e-5)


def test_the_testing_helpers_run_the_shipped_sample(registry):
    from dmap.evaluate import score
    from dmap.registry import STAGES
    from dmap.testing import shipped_sample

    assert tuple(ORACLE_CONFIG) == STAGES
    sample = shipped_sample(registry)
    run = sample.to_context()
    assert isinstance(run, RunContext) and run.ground_truth is sample
    metrics = score(oracle_pipeline(registry=registry).run(run).garment.mesh, sample)
    assert metrics["chamfer_cm"] < 0.1 and metrics["iou"] > 0.98, metrics  # the oracle prior returns G itself
