"""Hydra configs: every option of every group and every experiment composes and builds."""

from __future__ import annotations

from pathlib import Path

import pytest
from omegaconf import OmegaConf

from dmap.cli.config import compose, component_config, store_configs
from dmap.errors import ConfigError
from dmap.pipeline import Pipeline, PipelineSettings
from dmap.registry import STAGES, build_registry

REGISTRY = build_registry(autoload=False)
store_configs(REGISTRY)
EXPERIMENTS = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "conf" / "experiment").glob("*.yaml"))
OPTIONS = [(stage, name) for stage in STAGES for name in REGISTRY.names(stage)]


def _build(cfg):
    configs = {s: component_config(cfg[s], REGISTRY, s) for s in STAGES}
    settings = PipelineSettings(**OmegaConf.to_container(cfg.pipeline))
    return Pipeline.from_configs(configs, settings, REGISTRY)


@pytest.mark.parametrize("stage,name", OPTIONS)
def test_every_option_composes_and_builds(stage, name):
    component = REGISTRY.get(stage, name)
    overrides = [f"{stage}={name}"]
    # fill required settings (???) with a placeholder so the option composes
    overrides += [f"{stage}.{f}=placeholder" for f, _, d in component.config_fields() if d == "???"]
    cfg = compose("reconstruct", overrides, REGISTRY)
    assert cfg[stage].name == name
    if not any(d == "???" for _, _, d in component.config_fields()):
        from dmap.errors import ModelFileError

        try:
            pipeline = _build(cfg)
        except ModelFileError as exc:  # a network stage whose weights are not shipped (yet)
            assert "\n" not in str(exc) and ("train" in str(exc) or "weights" in str(exc)), exc
            return
        assert set(pipeline.stages) == set(STAGES)


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_composes_and_builds(experiment):
    cfg = compose("reconstruct", [f"experiment={experiment}"], REGISTRY)
    _build(cfg)


def test_experiments_hold_only_differences(repo):
    # an overlay repeats nothing of the primary config: no stage selection equal to the default
    base = compose("reconstruct", [], REGISTRY)
    for experiment in EXPERIMENTS:
        text = (repo / "conf" / "experiment" / f"{experiment}.yaml").read_text()
        assert text.startswith("# @package _global_")
        for stage in STAGES:
            assert f"override /{stage}: {base[stage].name}\n" not in text or experiment == "no_refine"


def test_expected_experiments_exist():
    assert {"full", "no_refine", "front_normal_only"} <= set(EXPERIMENTS)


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
    assert Path(cfg.paths.examples_dir).is_absolute()
    assert Path(cfg.input).parent == Path(cfg.paths.examples_dir)
