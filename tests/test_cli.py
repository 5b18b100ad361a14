"""Console scripts: listings, bad overrides, a third-party plugin selected from the command line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import script


def run(args, env, cwd=None, timeout=120):
    return subprocess.run(args, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_plugins_lists_every_stage(cli_env):
    out = run([script("dmap-plugins")], cli_env)
    assert out.returncode == 0, out.stderr
    for stage in ("segmenter", "normal_estimator", "body_estimator", "back_normal_model", "mapping_model",
                  "garment_prior", "body_refiner", "garment_refiner"):
        assert f"{stage}:" in out.stdout
    assert "oracle  [dmap]" in out.stdout and "noise_std: float = 0.0" in out.stdout


def test_plugins_imports_no_heavy_backend(cli_env):
    code = ("import sys, runpy; sys.argv=['dmap-plugins']; "
            "from dmap.cli.plugins import main; main(); "
            "heavy=[m for m in ('torch','onnxruntime','hydra','warp','newton') if m in sys.modules]; "
            "assert not heavy, heavy")
    out = run([sys.executable, "-c", code], cli_env)
    assert out.returncode == 0, out.stderr


def test_plugins_unknown_stage_one_line(cli_env):
    out = run([script("dmap-plugins"), "--stage", "painter"], cli_env)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "unknown stage 'painter'" in out.stderr


@pytest.mark.parametrize("override,needle,code", [
    ("segmenter=nope", "unknown segmenter 'nope'; registered names: grabcut, onnx, oracle", 2),
    ("garment_prior.sampler.num_steps=abc", "wrong type for garment_prior.sampler.num_steps", 2),
    ("garment_prior.guidance.mode=fast", "unknown garment_prior.guidance.mode: Invalid value 'fast', "
                                         "expected one of [exact, jacobian_free]", 2),
    ("garment_prior.sampler.num_steps=0", "garment_prior.sampler.num_steps=0 must be >= 1", 2),
    ("pipeline.uv_resolution=32", "pipeline.uv_resolution=32 but the garment prior's weights are for R=64", 2),
    ("experiment=nope", "Could not find 'experiment/nope'", 2),
    ("input=???", "missing required value input", 2),
    ("input=builtin://examples/nope.npz", "no plugin provides the asset 'builtin://examples/nope.npz'", 2),
    ("garment_prior=disp garment_prior.weights=???", "missing required value garment_prior.weights", 2),
    ("garment_prior=disp garment_prior.weights=/nonexistent", "no DISP weights at /nonexistent", 1),
    ("pipeline.uv_cell_rule=median", "pipeline.uv_cell_rule is 'median'; use one of mean, linear", 1),
])
def test_bad_override_exits_nonzero_one_line_no_output(tmp_path, cli_env, override, needle, code):
    out_dir = tmp_path / "out"
    out = run([script("dmap-reconstruct"), *override.split(), f"output_dir={out_dir}",
               f"hydra.run.dir={tmp_path / 'run'}"], cli_env, cwd=tmp_path)
    assert out.returncode == code, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dmap: error:") and needle in lines[0], out.stderr
    assert list(tmp_path.iterdir()) == [], "a failed run must write nothing"


def test_unreadable_image_one_line_no_output(tmp_path, cli_env):
    bad = tmp_path / "in" / "photo.png"
    bad.parent.mkdir()
    bad.write_bytes(b"not a png")
    out_dir = tmp_path / "out"
    out = run([script("dmap-reconstruct"), f"input={bad}", f"output_dir={out_dir}",
               f"hydra.run.dir={tmp_path / 'run'}"], cli_env, cwd=tmp_path)
    assert out.returncode == 1, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"dmap: error: cannot read {bad} as an image (not a PNG, JPEG, BMP, TIFF or WebP file, or damaged); give a photo"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in"]


@pytest.fixture(scope="module")
def example_plugin_site(tmp_path_factory):
    """Install the example plugin distribution into a private folder (not into the venv)."""
    from pathlib import Path

    import shutil

    repo = Path(__file__).resolve().parents[1]
    site = tmp_path_factory.mktemp("site")
    src = tmp_path_factory.mktemp("plugin") / "dmap-example-plugin"  # a copy: builds write next to sources
    shutil.copytree(repo / "examples" / "dmap-example-plugin", src,
                    ignore=shutil.ignore_patterns("*.egg-info", "build", "__pycache__"))
    out = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", str(site),
         str(src)],
        capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr
    return site


def test_third_party_plugin_listed_and_selectable(example_plugin_site, cli_env, tmp_path):
    env = dict(cli_env)
    env.pop("DMAP_DISABLE_PLUGIN_AUTOLOAD")
    env["PYTHONPATH"] = str(example_plugin_site)
    listing = run([script("dmap-plugins"), "--stage", "segmenter"], env)
    assert "color_key  [dmap-example-plugin]" in listing.stdout, listing.stdout + listing.stderr
    assert "threshold: float = 0.15" in listing.stdout
    cfg = run([script("dmap-reconstruct"), "segmenter=color_key", "segmenter.threshold=0.3", "--cfg", "job"],
              env, cwd=tmp_path)
    assert cfg.returncode == 0, cfg.stderr
    assert "name: color_key" in cfg.stdout and "threshold: 0.3" in cfg.stdout
    # and the main job runs with it (the other stages are oracles on a synthetic sample)
    from pathlib import Path

    sample = Path(__file__).resolve().parent / "fixtures" / "synth" / "skirt" / "000000.npz"
    out_dir = tmp_path / "out"
    full = run([script("dmap-reconstruct"), "segmenter=color_key", "segmenter.threshold=0.3", f"input={sample}",
                f"output_dir={out_dir}", f"hydra.run.dir={tmp_path / 'run'}"], env, cwd=tmp_path, timeout=300)
    assert full.returncode == 0, full.stderr[-2000:]
    assert (out_dir / "summary.json").is_file() and "color_key" in (out_dir / "config.yaml").read_text()
    # with autoload disabled the third-party name is unknown, and says so
    env["DMAP_DISABLE_PLUGIN_AUTOLOAD"] = "1"
    off = run([script("dmap-reconstruct"), "segmenter=color_key"], env, cwd=tmp_path)
    assert off.returncode == 2 and "unknown segmenter 'color_key'" in off.stderr


def test_plugin_authors_try_their_stage_on_the_shipped_example(example_plugin_site, cli_env, repo):
    """The snippet of docs/plugins.md section 6 runs as written, with the installed example plugin."""
    import ast
    import re

    text = (repo / "docs" / "plugins.md").read_text()
    snippet = re.search(r"## 6\. Try it.*?```python\n(.*?)```", text, flags=re.S).group(1)
    env = dict(cli_env)
    env.pop("DMAP_DISABLE_PLUGIN_AUTOLOAD")
    env["PYTHONPATH"] = str(example_plugin_site)
    out = run([sys.executable, "-c", snippet], env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    metrics = ast.literal_eval(out.stdout.strip().splitlines()[-1])  # the printed dict
    assert set(metrics) == {"chamfer_cm", "chamfer_points_cm", "iou", "normal_consistency"}


def test_sweep_writes_one_result_per_job(tmp_path, cli_env):
    # two cheap configurations that differ: the oracle prior, U~ read by each cell rule
    import numpy as np

    sweep = tmp_path / "sweep"
    out = run([script("dmap-reconstruct"), "-m", "garment_prior=oracle", "pipeline.uv_cell_rule=mean,linear",
               f"hydra.sweep.dir={sweep}"], cli_env, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    for job, rule in (("0", "mean"), ("1", "linear")):
        assert (sweep / job / "summary.json").is_file()
        assert f"uv_cell_rule: {rule}" in (sweep / job / "config.yaml").read_text()
    assert (sweep / "multirun.yaml").is_file()
    partial = [np.load(sweep / job / "maps.npz")["partial_uv"] for job in ("0", "1")]
    assert partial[0].shape == partial[1].shape and not np.array_equal(*partial)  # two configs, two results


FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"


def test_a_run_composes_its_config_once(tmp_path, cli_env):
    """The pre-flight check and the job share one composition (hydra.main alone composes twice)."""
    code = ("import sys; import hydra._internal.config_loader_impl as loader; calls = []; "
            "load = loader.ConfigLoaderImpl.load_configuration; "
            "loader.ConfigLoaderImpl.load_configuration = lambda self, *a, **k: calls.append(1) or load(self, *a, **k); "
            "from dmap.cli.reconstruct import main; main(sys.argv[1:]); print('compositions', len(calls))")
    out = run([sys.executable, "-c", code, "garment_prior=oracle", f"input={FIXTURE / 'skirt' / '000000.npz'}",
               f"output_dir={tmp_path / 'out'}", f"hydra.run.dir={tmp_path / 'run'}"], cli_env, cwd=tmp_path,
              timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "compositions 1" in out.stdout, out.stdout
    assert (tmp_path / "out" / "summary.json").is_file() and (tmp_path / "run" / "reconstruct.log").is_file()


def test_evaluate_takes_hydra_overrides(tmp_path, cli_env):
    out_dir = tmp_path / "results"
    out = run([script("dmap-evaluate"), f"data={FIXTURE}", "split=all", "categories=[skirt]", "garment_prior=oracle",
               "experiment=no_refine", "pipeline.uv_cell_rule=linear", f"output_dir={out_dir}",
               f"hydra.run.dir={tmp_path / 'run'}"],
              cli_env, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    saved = json.loads((out_dir / "results.json").read_text())
    assert [s["category"] for s in saved["samples"]] == ["skirt"]
    assert saved["config"]["overrides"] == ["garment_prior=oracle", "experiment=no_refine", "pipeline.uv_cell_rule=linear"]
    assert saved["config"]["stages"]["garment_prior"] == "oracle" and saved["config"]["split"] == "all"
    assert saved["config"]["stages"]["pipeline"]["uv_cell_rule"] == "linear"
    assert saved["summary"]["skirt"]["iou"] > 0.99  # the oracle prior, unrefined, reproduces the garment
    assert "| skirt | 1 |" in (out_dir / "results.md").read_text() and "| skirt | 1 |" in out.stdout


def test_evaluate_keeps_its_earlier_command_line(tmp_path, cli_env):
    out_dir = tmp_path / "results"
    title = "Oracle (the prior's upper bound), skirt = shirt"
    out = run([script("dmap-evaluate"), "--data", str(FIXTURE), "--split", "all", "--per-category", "1",
               "--categories", "shirt", "--out", str(out_dir), "--title", title, "--", "garment_prior=oracle",
               "experiment=no_refine"], cli_env, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    saved = json.loads((out_dir / "results.json").read_text())
    assert saved["title"] == title and saved["config"]["overrides"] == ["garment_prior=oracle", "experiment=no_refine"]
    assert [s["category"] for s in saved["samples"]] == ["shirt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # Hydra's log went with the results


@pytest.mark.parametrize("args,needle,code", [
    (["split=all"], "missing required value data", 2),
    ([f"data={FIXTURE}", "split=dev"], "split is 'dev'; use one of train, val, test, all", 2),
    ([f"data={FIXTURE}", "garment_prior=nope"], "unknown garment_prior 'nope'", 2),
    ([f"data={FIXTURE}", "experiment=nope"], "Could not find 'experiment/nope'; available: disp_free_space,", 2),
    ([f"data={FIXTURE}", "shard=2", "num_shards=2"], "shard=2 num_shards=2: the shard must be one of 0 ..", 2),
    (["data=plain"], "no samples in plain: it is not a dataset folder of a known format", 1),
    (["data=empty", "categories=[skirt]"], "no samples in empty for split 'test' and categories skirt", 1),
    (["data=missing"], "dataset folder missing does not exist", 1),
])
def test_evaluate_bad_settings_one_line_no_output(tmp_path, cli_env, args, needle, code):
    (tmp_path / "empty" / "skirt").mkdir(parents=True)  # a dataset folder without samples
    (tmp_path / "plain").mkdir()  # a folder that is no dataset
    out = run([script("dmap-evaluate"), *args, f"output_dir={tmp_path / 'out'}"], cli_env, cwd=tmp_path)
    assert out.returncode == code, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dmap: error:") and needle in lines[0], out.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "plain"]


def test_synth_resumes_an_existing_dataset(tmp_path, cli_env):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(FIXTURE, data)
    before = {p: p.read_bytes() for p in data.rglob("*.npz")}
    out = run([script("dmap-synth"), f"out_dir={data}", "categories=[skirt,shirt]", "count=1"], cli_env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "'generated': 0" in out.stdout and "'skipped_existing': 2" in out.stdout and "'failed': 0" in out.stdout
    assert {p: p.read_bytes() for p in data.rglob("*.npz")} == before  # the samples are kept as they are
    assert json.loads((data / "synth_config.json").read_text())["categories"] == ["skirt", "shirt"]


@pytest.mark.parametrize("args,needle", [
    (["count=-1"], "synth.count = -1 is invalid; it must be >= 0"),
    (["categories=[hat]"], "unknown category 'hat'"),
    (["--fixture"], "usage: dmap-synth --fixture <folder>"),
])
def test_synth_bad_settings_one_line_no_output(tmp_path, cli_env, args, needle):
    out = run([script("dmap-synth"), *args, f"out_dir={tmp_path / 'data'}"] if args[0] != "--fixture"
              else [script("dmap-synth"), *args], cli_env, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dmap: error:") and needle in lines[0], out.stderr
    assert list(tmp_path.iterdir()) == []
