"""Hydra configs: every option of every group and every experiment composes and builds."""

from __future__ import annotations

from pathlib import Path

import pytest

from dmap.cli.config import compose, store_configs
from dmap.errors import ConfigError
from dmap.pipeline import Pipeline
from dmap.registry import STAGES, build_registry, resolve_asset

REGISTRY = build_registry(autoload=False)
store_configs(REGISTRY)
EXPERIMENTS = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "conf" / "experiment").glob("*.yaml"))
OPTIONS = [(stage, name) for stage in STAGES for name in REGISTRY.names(stage)]


def _build(cfg):
    return Pipeline.from_config(cfg, REGISTRY)


NEEDS_USER_INPUT: dict[tuple[str, str], str] = {("segmenter", "grabcut"): "segmenter.box"}
"""(stage, name) of the options that need something only the user has (a box around the garment in
their photo): built without it, each must fail with a one-line ConfigError naming the setting."""

WITHOUT_SHIPPED_WEIGHTS: set[tuple[str, str]] = set()
"""(stage, name) of the options whose default weights are not shipped: each must fail to build with a
one-line error about its weights (a ModelFileError, or the asset that no plugin provides); every
other option must build."""


@pytest.mark.parametrize("stage,name", OPTIONS)
def test_every_option_composes_and_builds(stage, name):
    from dmap.errors import ModelFileError

    component = REGISTRY.get(stage, name)
    overrides = [f"{stage}={name}"]
    # fill required settings (???) with a placeholder so the option composes
    required = [f for f, _, d in component.config_fields() if d == "???"]
    overrides += [f"{stage}.{f}=placeholder" for f in required]
    cfg = compose("reconstruct", overrides, REGISTRY)
    assert cfg[stage].name == name
    if required:
        return  # it cannot be built without a real value; composing it is what is checked here
    if (stage, name) in NEEDS_USER_INPUT:
        with pytest.raises(ConfigError) as info:
            _build(cfg)
        assert "\n" not in str(info.value) and NEEDS_USER_INPUT[stage, name] in str(info.value)
        return
    if (stage, name) in WITHOUT_SHIPPED_WEIGHTS:
        with pytest.raises((ModelFileError, ConfigError)) as info:
            _build(cfg)
        assert "\n" not in str(info.value) and ("train" in str(info.value) or "weights" in str(info.value))
        return
    pipeline = _build(cfg)
    assert set(pipeline.stages) == set(STAGES) and pipeline.stages[stage] is not None


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes_and_builds(experiment):
    cfg = compose("reconstruct", [f"experiment={experiment}"], REGISTRY)
    _build(cfg)


REPEATS_ALLOWED = {"no_refine": {"body_refiner", "garment_refiner"}, "disp_from_skinned": {"garment_prior"}}
"""Stage selections an overlay may repeat from the defaults: the no-refinement ablation names its
pass-through refiners, and disp_from_skinned its prior preset, so that each stays what its name says
whatever the defaults select."""


def test_experiments_hold_only_differences(repo):
    # an overlay repeats nothing of the primary config: no stage selection equal to the default
    base = compose("reconstruct", [], REGISTRY)
    chosen = base.hydra.runtime.choices  # the option of each group, a preset's name included
    for experiment in EXPERIMENTS:
        text = (repo / "conf" / "experiment" / f"{experiment}.yaml").read_text()
        assert text.startswith("# @package _global_")
        repeated = {stage for stage in STAGES if f"override /{stage}: {chosen[stage]}\n" in text}
        assert repeated <= REPEATS_ALLOWED.get(experiment, set()), (experiment, repeated)


def test_no_refine_is_the_ablation_without_refinement():
    cfg = compose("reconstruct", ["experiment=no_refine"], REGISTRY)
    assert cfg.body_refiner.name == cfg.garment_refiner.name == "none"


def test_expected_experiments_exist():
    assert {"full", "no_refine", "ndf_only", "vertex_only", "front_normal_only", "isp_only", "paper",
            "ground_truth_mapping"} <= set(EXPERIMENTS)


def test_the_defaults_are_the_whole_method_and_the_ablations_switch_one_phase_off():
    base = compose("reconstruct", [], REGISTRY)
    assert (base.body_refiner.name, base.garment_refiner.name) == ("anny_fit", "displacement_field")
    full = compose("reconstruct", ["experiment=full"], REGISTRY)
    assert all(full[key] == base[key] for key in STAGES)  # the overlay changes no stage
    ndf = compose("reconstruct", ["experiment=ndf_only"], REGISTRY).garment_refiner
    vertices = compose("reconstruct", ["experiment=vertex_only"], REGISTRY).garment_refiner
    assert (ndf.ndf.enabled, ndf.vertices.enabled) == (True, False)
    assert (vertices.ndf.enabled, vertices.vertices.enabled) == (False, True)


def test_the_paper_experiment_is_the_authors_schedule():
    cfg = compose("reconstruct", ["experiment=paper"], REGISTRY)
    prior = cfg.garment_prior
    assert (prior.start.kind, prior.sampler.kind, prior.sampler.num_steps) == ("noise", "ddpm", 1000)
    assert (prior.guidance.mode, prior.keep_observed, prior.carving.cut) == ("exact", False, 0.0)
    assert (cfg.garment_refiner.ndf.iterations, cfg.garment_refiner.vertices.iterations) == (2000, 200)
    assert cfg.body_refiner.name == "anny_fit"


def test_a_preset_is_its_plugin_with_other_settings():
    from dmap.cli.config import presets

    assert "disp_from_skinned" in presets("garment_prior")
    preset = compose("reconstruct", ["garment_prior=disp_from_skinned"], REGISTRY).garment_prior
    plain = compose("reconstruct", ["garment_prior=disp"], REGISTRY).garment_prior
    assert preset.name == plain.name == "disp"
    assert (preset.start.kind, plain.start.kind) == ("skinned_rest", "noise")
    # the preset is the default; the ground-truth protocol swaps only the learned stages
    base = compose("reconstruct", [], REGISTRY)
    assert base.garment_prior == preset and base.mapping_model.name == base.back_normal_model.name == "onnx"
    gt = compose("reconstruct", ["experiment=ground_truth_mapping"], REGISTRY)
    assert gt.mapping_model.name == gt.back_normal_model.name == "oracle" and gt.garment_prior == preset
    with pytest.raises(ConfigError, match="presets: disp_from_skinned"):
        compose("reconstruct", ["garment_prior=disp_from_noise"], REGISTRY)


@pytest.mark.parametrize("override,needle", [
    (["segmenter=nope"], "unknown segmenter 'nope'"),
    (["segmenter.noise_std=abc"], "wrong type for segmenter.noise_std"),
    (["pipeline.uv_resolution=big"], "wrong type for pipeline.uv_resolution"),
    (["experiment=nope"], "Could not find 'experiment/nope'"),
    (["segmenter.nokey=1"], "Could not override 'segmenter.nokey'"),
])
def test_bad_overrides_fail_in_one_line(override, needle):
    with pytest.raises(ConfigError) as info:
        compose("reconstruct", override, REGISTRY)
    assert needle in str(info.value)
    assert "\n" not in str(info.value)


def test_paths_do_not_depend_on_cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = compose("reconstruct", [], REGISTRY)
    assert Path(cfg.paths.cache_dir).is_absolute()
    # the default input is the shipped example, an asset the built-in plugins resolve
    assert cfg.input == "builtin://examples/synthetic_skirt.npz"
    example = Path(resolve_asset(cfg.input, REGISTRY))
    assert example.is_absolute() and example.is_file()


def test_the_gpu_scale_of_the_image_models_is_one_switch():
    from omegaconf import open_dict

    from dmap.cli.train import _store_schema, settings_from_cfg

    _store_schema()
    cfg = compose("train", ["task=mapping", "data.root=data/synth", "scale=gpu", "mapping.steps=7"], REGISTRY)
    with open_dict(cfg):
        del cfg["hydra"]
    s = settings_from_cfg(cfg)
    assert (s.mapping.views.resolution, s.mapping.device, s.mapping.steps) == (256, "cuda", 7)  # the command line wins
    assert s.back_normals.network.block_out_channels == [64, 128, 256, 256]
    plain = compose("train", ["task=mapping"], REGISTRY)
    assert plain.mapping.views.resolution == 128 and plain.mapping.network.block_out_channels == [32, 48, 64, 96]
