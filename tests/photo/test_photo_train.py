"""``dmap-train task=photo``: training that resumes and learns, the best checkpoint, the bundle."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from dmap.errors import ConfigError

from .conftest import FIXTURE, SIZE, TINY, VIEWS


def _settings(cache, **kw):
    from dmap.mapping.views import ViewCacheSettings
    from dmap.photo.network import PhotoNetConfig
    from dmap.train.photo import PhotoTrainSettings

    base = dict(network=PhotoNetConfig(channels=TINY), views=ViewCacheSettings(**VIEWS), steps=20, batch_size=4,
                lr=3e-3, warmup_steps=5, log_every=1, checkpoint_every=10, val_every=10, progress=False,
                cache_root=str(cache.parent))
    base.update(kw)
    return PhotoTrainSettings(**base)


def test_training_learns_resumes_and_keeps_the_best_validation(photo_cache, tmp_path):
    from dmap.photo.data import AppearanceAugmentation
    from dmap.photo.network import PhotoNetConfig, load_photo_net
    from dmap.train.photo import train_photo

    quiet = lambda *_: None  # noqa: E731
    still = AppearanceAugmentation(background=0, recolour=0, pattern=0, skin=0, lighting=0, colour=0, scale=0,
                                   shift_px=0, flip=0, blur=0, noise=0, jpeg=0, grayscale=0)
    s = _settings(photo_cache, augmentation=still)
    res = train_photo(str(FIXTURE), tmp_path / "run", s, log=quiet)
    assert res.step == 20 and res.best_dir is not None
    logs = [json.loads(line) for line in (tmp_path / "run" / "loss.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logs] == list(range(1, 21))
    first, last = np.mean([r["total"] for r in logs[:5]]), np.mean([r["total"] for r in logs[-5:]])
    assert last < 0.9 * first, (first, last)
    vals = [json.loads(line) for line in (tmp_path / "run" / "val.jsonl").read_text().splitlines()]
    assert [v["step"] for v in vals] == [10, 20]
    best = json.loads((res.best_dir / "metrics.json").read_text())
    assert best["score"] == pytest.approx(max(v["score"] for v in vals), abs=1e-4)
    assert load_photo_net(res.best_dir).metadata["image_size"] == SIZE
    s.steps = 23
    res = train_photo(str(FIXTURE), tmp_path / "run", s, log=quiet)
    logs = [json.loads(line) for line in (tmp_path / "run" / "loss.jsonl").read_text().splitlines()]
    assert res.step == 23 and [r["step"] for r in logs] == list(range(1, 24))
    with pytest.raises(ConfigError, match="differs from photo.network"):
        train_photo(str(FIXTURE), tmp_path / "run", _settings(photo_cache, network=PhotoNetConfig(channels=[4] * 5),
                                                              steps=30), log=quiet)
    _check_bundle(tmp_path / "run", tmp_path / "photo-test")


def _check_bundle(run, bundle):
    """``task=photo_bundle`` of a run: fp16 weights with their checksums, val metrics of the stored file."""
    from dmap.disp.bundle import sha256_of
    from dmap.photo.predict import PhotoPredictor
    from dmap.train.photo_settings import PhotoBundleSettings
    from dmap.train.settings import Task, TrainSettings
    from dmap.train.tasks import run_task

    cmd = TrainSettings(task=Task.photo_bundle, out_dir=str(bundle),
                        photo_bundle=PhotoBundleSettings(run=str(run), name="photo-test"))
    cmd.data.root = str(FIXTURE)
    run_task(cmd)
    manifest = json.loads((bundle / "manifest.json").read_text())
    entry = manifest["models"]["photo_net"]
    assert entry["dtype"] == "float16" and entry["data"]["num_samples"] >= 1 and "garment_iou" in entry["val"]["all"]
    assert entry["step"] == json.loads((run / "best" / "metrics.json").read_text())["step"]
    for rel, digest in manifest["sha256"].items():
        assert sha256_of(bundle / rel) == digest
    from safetensors.torch import load_file

    assert {v.dtype for v in load_file(str(bundle / "photo_net" / "model.safetensors")).values()
            if v.is_floating_point()} == {__import__("torch").float16}
    assert PhotoPredictor(str(bundle / "photo_net")).image_size == SIZE
    assert not bundle.with_name(bundle.name + ".partial").exists()


def test_dmap_train_photo_refuses_bad_settings_on_one_line(capsys):
    from dmap.cli.train import main

    with pytest.raises(SystemExit) as e:
        main(["task=photo", f"data.root={FIXTURE}", "photo.steps=-1"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and err.count("\n") == 0 and "photo.steps must be >= 0" in err
    with pytest.raises(SystemExit) as e:
        main(["task=photo_bundle", f"data.root={FIXTURE}"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "needs photo_bundle.run=" in err


@pytest.mark.slow
def test_dmap_train_photo_trains_bundles_and_the_plugin_loads_the_bundle(photo_cache, tmp_path, cli_env):
    from dmap.disp.bundle import sha256_of
    from dmap.photo.predict import PhotoPredictor

    from conftest import script

    common = ["data.root=" + str(FIXTURE), f"photo.cache_root={photo_cache.parent}",
              f"photo.views.views_per_drape={VIEWS['views_per_drape']}", f"photo.views.resolution={SIZE}"]
    run = tmp_path / "run"
    out = subprocess.run([script("dmap-train"), "task=photo", f"out_dir={run}", "photo.steps=4", "photo.batch_size=2",
                          "photo.network.channels=[4,8,8,8,8]", "threads=1", "photo.progress=false", "photo.val_every=2", *common],
                         capture_output=True, text=True, env=cli_env, timeout=300)
    assert out.returncode == 0, out.stderr
    assert json.loads((run / "metrics.json").read_text())["step"] == 4 and (run / "train_config.yaml").is_file()
    bundle = tmp_path / "photo-test"
    out = subprocess.run([script("dmap-train"), "task=photo_bundle", f"photo_bundle.run={run}", f"out_dir={bundle}",
                          *common], capture_output=True, text=True, env=cli_env, timeout=300)
    assert out.returncode == 0, out.stderr
    manifest = json.loads((bundle / "manifest.json").read_text())
    entry = manifest["models"]["photo_net"]
    assert entry["dtype"] == "float16" and entry["data"]["num_samples"] >= 1 and "garment_iou" in entry["val"]["all"]
    for rel, digest in manifest["sha256"].items():
        assert sha256_of(bundle / rel) == digest
    assert PhotoPredictor(str(bundle / "photo_net")).image_size == SIZE
    bad = subprocess.run([script("dmap-train"), "task=photo", "photo.steps=-1", *common],
                         capture_output=True, text=True, env=cli_env, timeout=120)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "photo.steps must be >= 0" in bad.stderr
    assert not (tmp_path / "runs").exists()
