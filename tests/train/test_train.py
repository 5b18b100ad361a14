"""dmap-train: ISP and prior training through the CLI, resuming, bundles, one-line errors.

Runs on the 4-sample fixture with tiny networks (a few seconds per command once torch is imported).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, script

FIXTURE = REPO / "tests" / "fixtures" / "synth"

TINY_ISP = ["isp.model.width=32", "isp.model.depth=2", "isp.pool_size=256", "isp.points_per_garment=64",
            "isp.atlas_points_per_garment=32", "isp.extra_patterns_per_category=1", "isp.log_every=1",
            "isp.iou_garments_per_category=2", "data.uv_resolution=16", "isp.progress=false", "threads=1"]
TINY_PRIOR = ["prior.unet.block_out_channels=[8,16]", "prior.unet.norm_num_groups=8", "prior.unet.attention_head_dim=4",
              "prior.batch_size=2", "prior.log_every=1", "data.uv_resolution=16", "data.split=all",
              "prior.progress=false", "threads=1"]


def train(argv, capsys=None):
    """Runs ``dmap-train`` in-process; returns ``(exit code, stderr)``."""
    from dmap.cli.train import main

    code = 0
    try:
        main(list(argv))
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    err = capsys.readouterr().err if capsys is not None else ""
    return code, err


def steps_logged(path: Path) -> list[int]:
    return [json.loads(line)["step"] for line in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An ISP run and a prior run of 2 steps each on the fixture."""
    root = tmp_path_factory.mktemp("runs")
    isp, prior = root / "isp", root / "prior"
    code, _ = train(["task=isp", f"data.root={FIXTURE}", f"out_dir={isp}", "isp.steps=2", *TINY_ISP])
    assert code == 0
    code, _ = train(["task=prior", f"data.root={FIXTURE}", f"out_dir={prior}", "prior.steps=2", *TINY_PRIOR])
    assert code == 0
    return isp, prior


def test_isp_run_folder(runs):
    isp, _ = runs
    for name in ("checkpoint.safetensors", "checkpoint.json", "checkpoint_state.json", "losses.jsonl",
                 "run.json", "metrics.json", "train_config.yaml"):
        assert (isp / name).is_file(), name
    assert json.loads((isp / "checkpoint_state.json").read_text())["step"] == 2
    assert steps_logged(isp / "losses.jsonl") == [1, 2]
    run = json.loads((isp / "run.json").read_text())
    # the fixture's skirt is in the test split: 3 train samples, counted per category
    assert run["data"]["samples_per_category"] == {"skirt": 0, "trousers": 1, "shirt": 1, "open_shirt": 1}
    assert len(run["data"]["sha256"]) == 64
    metrics = json.loads((isp / "metrics.json").read_text())
    assert set(metrics["iou"]) == {"skirt", "trousers", "shirt", "open_shirt"}  # skirt: pattern-only
    # new runs learn rest positions relative to the body's anchor joint
    assert json.loads((isp / "checkpoint.json").read_text())["config"]["rest_anchor"] == "joint"
    # rest-mesh roughness of the garments with a rest map (a 2-step model may mesh none)
    assert set(metrics["rest_dihedral_deg"]) <= {"trousers", "shirt", "open_shirt"}
    assert all(0.0 <= d <= 180.0 for d in metrics["rest_dihedral_deg"].values())


def test_isp_resume_continues_the_step_counter(runs, tmp_path, capsys):
    isp = tmp_path / "isp"
    shutil.copytree(runs[0], isp)
    code, err = train(["task=isp", f"data.root={FIXTURE}", f"out_dir={isp}", "isp.steps=3", *TINY_ISP], capsys)
    assert code == 0, err
    assert "steps 2 -> 3" in err
    assert "no train sample of category 'skirt'" in err
    assert json.loads((isp / "checkpoint_state.json").read_text())["step"] == 3
    assert steps_logged(isp / "losses.jsonl") == [1, 2, 3]


def test_isp_resume_drops_steps_logged_after_the_checkpoint(runs, tmp_path, capsys):
    """A run killed between checkpoints logged steps it will redo: they must not appear twice."""
    isp = tmp_path / "isp"
    shutil.copytree(runs[0], isp)
    with (isp / "losses.jsonl").open("a") as f:  # an interrupted run's line after checkpoint step 2
        f.write(json.dumps({"step": 3, "loss": 1.0, "elapsed_s": 999.0}) + "\n")
    code, err = train(["task=isp", f"data.root={FIXTURE}", f"out_dir={isp}", "isp.steps=3", *TINY_ISP], capsys)
    assert code == 0, err
    assert steps_logged(isp / "losses.jsonl") == [1, 2, 3]
    assert json.loads((isp / "losses.jsonl").read_text().splitlines()[-1])["elapsed_s"] < 999.0


def test_prior_run_and_resume(runs, tmp_path, capsys):
    prior = tmp_path / "prior"
    shutil.copytree(runs[1], prior)
    assert json.loads((prior / "checkpoint" / "state.json").read_text())["step"] == 2
    code, err = train(["task=prior", f"data.root={FIXTURE}", f"out_dir={prior}", "prior.steps=3", *TINY_PRIOR], capsys)
    assert code == 0, err
    assert json.loads((prior / "checkpoint" / "state.json").read_text())["step"] == 3
    assert steps_logged(prior / "loss.jsonl") == [1, 2, 3]
    meta = json.loads((prior / "checkpoint" / "config.json").read_text())["metadata"]
    assert meta["uv_resolution"] == 16 and len(meta["normaliser"]["scale"]) == 4
    assert meta["frame"] == "body"  # the default frame of a new prior run
    # A run keeps its frame: resuming it in the other frame is refused in one line.
    code, err = train(["task=prior", f"data.root={FIXTURE}", f"out_dir={prior}", "prior.steps=4", "prior.frame=world",
                       *TINY_PRIOR], capsys)
    assert code == 2 and "trained in the body frame" in err and len(err.strip().splitlines()) == 1, err
    assert json.loads((prior / "checkpoint" / "state.json").read_text())["step"] == 3


def test_residual_prior_run(tmp_path, capsys):
    """prior.target=residual trains on U minus the skinned rest garments: cached, recorded, kept on resume."""
    from dmap.train.data import residual_maps, select_samples, skinned_rest_maps, uv_maps

    out = tmp_path / "res"
    code, err = train(["task=prior", f"data.root={FIXTURE}", f"out_dir={out}", "prior.steps=2", "prior.target=residual",
                       *TINY_PRIOR], capsys)
    assert code == 0, err
    meta = json.loads((out / "checkpoint" / "config.json").read_text())["metadata"]
    assert meta["target"] == "residual" and meta["frame"] == "body"
    assert meta["skinning"] == {"k": 8, "smoothing": 50}
    # the normaliser was fitted on the residuals (a few cm), not on the positions (about a metre)
    samples = select_samples(FIXTURE, split="all").dataset()
    uv, masks, cats = uv_maps(samples, 16, frame="body")
    cached = np.load(out / "skinned_rest.npz")["maps"]
    np.testing.assert_allclose(cached, skinned_rest_maps(samples, 16, masks), atol=1e-6)
    res = residual_maps(uv, masks, cached)
    norm = meta["normaliser"]
    for c in set(cats.tolist()):
        cells = res[cats == c].transpose(0, 1, 3, 4, 2)[masks[cats == c]]
        positions = uv[cats == c].transpose(0, 1, 3, 4, 2)[masks[cats == c]]
        assert norm["scale"][c] < 0.5 * np.abs(positions).max()
        encoded = np.abs(cells - np.asarray(norm["centre"][c])) / norm["scale"][c]
        assert encoded.max() == pytest.approx(1 / 1.5, rel=1e-4)  # the wider margin of a residual prior
    # resumed as a position prior: refused in one line; resumed as it was: continues
    code, err = train(["task=prior", f"data.root={FIXTURE}", f"out_dir={out}", "prior.steps=3", *TINY_PRIOR], capsys)
    assert code == 2 and "prior.target=residual" in err and len(err.strip().splitlines()) == 1, err
    code, err = train(["task=prior", f"data.root={FIXTURE}", f"out_dir={out}", "prior.steps=3", "prior.target=residual",
                       "prior.skin_k=4", *TINY_PRIOR], capsys)
    assert code == 2 and "prior.skin_k=8 prior.skin_smoothing=50" in err and len(err.strip().splitlines()) == 1, err
    code, err = train(["task=prior", f"data.root={FIXTURE}", f"out_dir={out}", "prior.steps=3", "prior.target=residual",
                       *TINY_PRIOR], capsys)
    assert code == 0, err
    assert steps_logged(out / "loss.jsonl") == [1, 2, 3]


def test_resume_false_starts_afresh(runs, tmp_path, capsys):
    isp = tmp_path / "isp"
    shutil.copytree(runs[0], isp)
    code, err = train(["task=isp", f"data.root={FIXTURE}", f"out_dir={isp}", "isp.steps=1", "resume=false",
                       *TINY_ISP], capsys)
    assert code == 0, err
    assert steps_logged(isp / "losses.jsonl") == [1]


def test_bundle_verifies_and_loads(runs, tmp_path, capsys):
    from dmap.diffusion.unet import load_denoiser
    from dmap.isp.networks import load_isp
    from dmap.disp.bundle import open_bundle

    out = tmp_path / "weights" / "disp-test"
    code, err = train(["task=bundle", f"bundle.isp_run={runs[0]}", f"bundle.prior_run={runs[1]}",
                       "bundle.name=disp-test", f"out_dir={out}"], capsys)
    assert code == 0, err
    bundle = open_bundle(out)
    m = bundle.manifest
    assert m["name"] == "disp-test" and m["contains"] == ["isp", "prior"]
    assert set(m["files"]) == {"isp.safetensors", "isp.json", "prior/model.safetensors", "prior/config.json"}
    assert {"root", "synth_config", "samples_per_category", "sha256", "split"} <= set(m["data"])
    assert m["metrics"]["isp"]["step"] == 2 and m["metrics"]["prior"]["step"] == 2
    prior_losses = [json.loads(line)["loss"] for line in (runs[1] / "loss.jsonl").read_text().splitlines()]
    assert m["metrics"]["prior"]["loss_mean_last_10_logs"] == pytest.approx(sum(prior_losses[-10:]) / len(prior_losses[-10:]))
    assert m["configs"]["isp"]["model"]["conditioning"] == "embedding"
    assert m["prior"]["uv_resolution"] == 16 and m["prior"]["weights_source"] == "ema"
    assert m["prior"]["dtype"] == "float16"
    from safetensors.torch import load_file

    assert {v.dtype for v in load_file(str(out / "prior" / "model.safetensors")).values()} == {__import__("torch").float16}
    assert not list(out.parent.glob(".*half*"))  # the temporary float16 copy is gone
    isp = load_isp(bundle.path("isp.safetensors"))
    assert isp.config.categories == ("skirt", "trousers", "shirt", "open_shirt")
    model, meta = load_denoiser(out / "prior")
    assert meta["normaliser"]["scale"] and model.config.num_class_embeds == 4
    assert next(model.parameters()).dtype == __import__("torch").float32  # cast back on loading
    assert model.config.sample_size == (16, 32)


def test_bundle_with_isp_only(runs, tmp_path, capsys):
    from dmap.disp.bundle import open_bundle

    out = tmp_path / "b"
    code, err = train(["task=bundle", f"bundle.isp_run={runs[0]}", f"out_dir={out}"], capsys)
    assert code == 0, err
    m = open_bundle(out).manifest
    assert m["contains"] == ["isp"] and "prior" not in m and set(m["files"]) == {"isp.safetensors", "isp.json"}


def test_bundle_takes_a_part_from_another_bundle(runs, tmp_path, capsys):
    """A retrained ISP paired with the prior of an existing bundle: files, hashes and records carried."""
    from dmap.disp.bundle import open_bundle

    full = tmp_path / "full"
    assert train(["task=bundle", f"bundle.isp_run={runs[0]}", f"bundle.prior_run={runs[1]}", f"out_dir={full}"],
                 capsys)[0] == 0
    out = tmp_path / "paired"
    code, err = train(["task=bundle", f"bundle.isp_run={runs[0]}", f"bundle.prior_bundle={full}",
                       "bundle.name=disp-paired", f"out_dir={out}"], capsys)
    assert code == 0, err
    src, m = open_bundle(full).manifest, open_bundle(out).manifest
    assert m["contains"] == ["isp", "prior"] and m["files"] == src["files"]
    assert m["configs"]["prior"] == src["configs"]["prior"] and m["metrics"]["prior"] == src["metrics"]["prior"]
    assert m["prior"]["from_bundle"]["name"] == src["name"]
    assert m["prior"]["uv_resolution"] == src["prior"]["uv_resolution"]
    assert m["data"]["sha256"] == src["data"]["sha256"]
    # the other way round, and a bundle without the part asked for
    isp_only = tmp_path / "isp-only"
    assert train(["task=bundle", f"bundle.isp_run={runs[0]}", f"out_dir={isp_only}"], capsys)[0] == 0
    code, err = train(["task=bundle", f"bundle.isp_bundle={full}", f"bundle.prior_bundle={isp_only}",
                       f"out_dir={tmp_path / 'bad'}"], capsys)
    assert code != 0 and "holds no prior" in err and not (tmp_path / "bad").exists()
    code, err = train(["task=bundle", f"bundle.isp_bundle={full}", f"out_dir={tmp_path / 'isp-copy'}"], capsys)
    assert code == 0, err
    assert open_bundle(tmp_path / "isp-copy").manifest["contains"] == ["isp"]


@pytest.mark.parametrize("argv,needle", [
    (["task=paint"], "unknown task"),
    (["task=isp", f"data.root={FIXTURE}", "isp.steps=abc"], "wrong type for isp.steps"),
    (["task=prior", f"data.root={FIXTURE}", "prior.batch_size=1.5"], "wrong type for prior.batch_size"),
    (["task=isp"], "missing required value data.root"),
    ([], "missing required value task"),
    (["task=prior", f"data.root={FIXTURE}", "data.uv_resolution=20"], "divisible by 8"),
    (["task=bundle"], "bundle.isp_run"),
    (["task=bundle", "bundle.isp_run=a", "bundle.isp_bundle=b"], "not both"),
    (["task=bundle", "bundle.prior_run=a", "bundle.prior_bundle=b"], "not both"),
    (["task=prior", f"data.root={FIXTURE}", "prior.frame=camera"], "unknown prior.frame: Invalid value 'camera'"),
    (["task=prior", f"data.root={FIXTURE}", "prior.target=offsets"], "unknown prior.target: Invalid value 'offsets'"),
    (["task=prior", f"data.root={FIXTURE}", "prior.target=residual", "prior.frame=world"], "needs prior.frame=body"),
    (["task=isp", f"data.root={FIXTURE}", "isp.atlas_jitter=1.5"], "isp.atlas_jitter must be in [0, 1]"),
    (["task=isp", f"data.root={FIXTURE}", "isp.model.rest_anchor=pelvis"], "rest_anchor must be 'none' or 'joint'"),
    (["task=isp", f"data.root={FIXTURE}", "isp.init_from=/nonexistent/isp.safetensors"], "isp.init_from"),
    (["task=mapping", f"data.root={FIXTURE}", "mapping.objective=x0"], "add mapping.variant=diffusion"),
    (["task=back_normals", f"data.root={FIXTURE}", "back_normals.variant=diffusion", "back_normals.objective=v"],
     "back_normals.objective"),
])
def test_bad_override_one_line_writes_nothing(argv, needle, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, err = train([*argv, f"out_dir={tmp_path / 'out'}"], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dmap: error:") and needle in lines[0], err
    assert list(tmp_path.iterdir()) == []


def test_empty_dataset_folder(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data").mkdir()
    code, err = train(["task=prior", f"data.root={tmp_path / 'data'}", f"out_dir={tmp_path / 'out'}"], capsys)
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no train samples" in lines[0] and "dmap-synth" in lines[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]


def test_foreign_out_dir_is_refused(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("mine")
    code, err = train(["task=isp", f"data.root={FIXTURE}", "data.split=all", f"out_dir={tmp_path}", *TINY_ISP],
                      capsys)
    assert code == 2 and "no dmap-train run folder" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_console_script_installed(cli_env, tmp_path):
    out = subprocess.run([script("dmap-train"), "task=nope"], env=cli_env, cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 2 and out.stderr.startswith("dmap: error: unknown task"), out.stderr
    assert list(tmp_path.iterdir()) == []


def test_data_adapters_on_the_fixture():
    import torch

    from dmap.train.data import PriorDataset, fit_normaliser, isp_garments, select_samples, uv_maps

    samples = select_samples(FIXTURE, split="all")
    assert [c for c, *_ in samples.items] == ["skirt", "trousers", "shirt", "open_shirt"]
    assert samples.sha256() == select_samples(FIXTURE, split="all").sha256()
    ds = samples.dataset()
    maps = uv_maps(ds, 16)
    assert maps[0].shape == (4, 2, 3, 16, 16) and maps[1].dtype == bool
    norm = fit_normaliser(ds, 16, maps=maps)
    prior = PriorDataset(ds, 16, norm, maps=maps)
    item = prior[2]
    assert item["x0"].shape == (4, 16, 32) and int(item["category"]) == 2
    assert float(item["x0"].abs().max()) <= 1.0 + 1e-6 and torch.isfinite(prior.x0).all()
    garments = isp_garments(ds, 16, extra_patterns_per_category=2, seed=0)
    assert len(garments) == 4 + 8
    assert garments[0].rest_uv_map.shape == (2, 3, 16, 16) and garments[-1].rest_uv_map is None
    assert np.asarray(garments[0].rest_mask).any()


def test_sample_list_trains_on_the_samples_of_another_run(runs, tmp_path, capsys):
    isp, _ = runs
    frozen = json.loads((isp / "run.json").read_text())["samples"]["items"]
    out = tmp_path / "again"
    code, err = train(["task=isp", f"data.root={FIXTURE}", f"out_dir={out}", "isp.steps=1", "data.split=all",
                       f"data.sample_list={isp / 'run.json'}", *TINY_ISP], capsys)
    assert code == 0, err
    assert json.loads((out / "run.json").read_text())["samples"]["items"] == frozen   # not split=all
    code, err = train(["task=isp", f"data.root={tmp_path}", f"out_dir={tmp_path / 'x'}", "isp.steps=1",
                       f"data.sample_list={isp / 'run.json'}", *TINY_ISP], capsys)
    assert code == 1 and "are not in data.root" in err.strip().splitlines()[-1]
    assert not (tmp_path / "x").exists()


def test_tasks_run_without_hydra(runs, tmp_path):
    """dmap.train.tasks.run_task takes settings built in Python: the task table needs no Hydra."""
    from dataclasses import replace

    from dmap.disp.bundle import open_bundle
    from dmap.train.settings import DataSettings, ISPTask, Task, TrainSettings
    from dmap.train.tasks import TASKS, run_task

    assert set(TASKS) == set(Task)
    isp = ISPTask(steps=1, pool_size=256, points_per_garment=64, atlas_points_per_garment=32,
                  extra_patterns_per_category=1, iou_garments_per_category=2, progress=False)
    isp = replace(isp, model=replace(isp.model, width=32, depth=2))
    s = TrainSettings(task=Task.isp, out_dir=str(tmp_path / "isp"), threads=1,
                      data=DataSettings(root=str(FIXTURE), uv_resolution=16), isp=isp)
    metrics = run_task(s)
    assert metrics["step"] == 1 and (tmp_path / "isp" / "run.json").is_file()
    out = run_task(TrainSettings(task=Task.bundle, out_dir=str(tmp_path / "b"),
                                 bundle=replace(TrainSettings().bundle, isp_run=str(runs[0]))))
    assert open_bundle(out).manifest["contains"] == ["isp"]
