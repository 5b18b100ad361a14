"""Synthetic samples: storage, renders that agree with each other and with the mesh, the batch run."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dmap.errors import ConfigError, InputError
from dmap.synth import generate
from dmap.synth.dataset import QUANT_STEP, SyntheticDataset, load_sample, split_of
from dmap.types import CATEGORIES

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"


@pytest.fixture(scope="module")
def samples():
    ds = SyntheticDataset(FIXTURE)
    assert sorted(c for c, _, _ in ds.items) == sorted(CATEGORIES)
    return {s.category: s for s in ds}


def test_fixture_covers_every_category(samples):
    assert set(samples) == set(CATEGORIES)


@pytest.mark.parametrize("category", CATEGORIES)
def test_mask_equals_pixels_with_pattern_coordinates(samples, category):
    r = samples[category].renders
    for view in ("front", "back"):
        mask = r[f"garment_mask_{view}"]
        assert mask.sum() > 50
        assert np.array_equal(mask, r[f"coords_{view}"][2] != 0)
        assert np.all(np.abs(r[f"coords_{view}"][:2][:, mask]) <= 1.0)
        assert np.allclose(np.linalg.norm(r[f"normals_{view}"][:, mask], axis=0), 1.0, atol=1e-3)


@pytest.mark.parametrize("category", CATEGORIES)
def test_back_projected_depth_lands_on_the_mesh(samples, category):
    s = samples[category]
    cam, r = s.camera, s.renders
    mesh = trimesh.Trimesh(s.garment_vertices, s.garment.mesh_faces, process=False)
    for view in ("front", "back"):
        mask = r[f"garment_mask_{view}"]
        rows, cols = np.nonzero(mask)
        pix = np.stack([cols + 0.5, rows + 0.5], axis=1)
        pts = cam.unproject(pix, r[f"garment_depth_{view}"][mask], view)
        _, dist, _ = trimesh.proximity.closest_point(mesh, pts)
        assert np.percentile(dist, 99) < cam.pixel_size, (view, np.percentile(dist, 99), cam.pixel_size)


@pytest.mark.parametrize("category", CATEGORIES)
def test_drape_penetrates_under_one_percent(samples, category):
    from dmap.physics import drape_quality

    s = samples[category]
    q = drape_quality(s.garment_vertices, s.garment.mesh_faces, s.body_vertices, s.body_faces)
    assert q["penetration_fraction"] < 0.01
    assert s.info["drape"]["inside_fraction"] < 0.01


@pytest.mark.parametrize("category", CATEGORIES)
def test_uv_maps_hold_the_garment(samples, category):
    s = samples[category]
    uv, mask = s.uv_map(32)
    assert uv.shape == (2, 3, 32, 32) and mask.shape == (2, 32, 32)
    assert mask[0].any() and mask[1].any()
    assert np.all(uv[:, :, ~mask[0]][0] == -1)
    inside = uv.transpose(0, 2, 3, 1)[mask]
    lo, hi = s.garment_vertices.min(0), s.garment_vertices.max(0)
    assert np.all(inside >= lo - 1e-4) and np.all(inside <= hi + 1e-4)
    rest, rest_mask = s.uv_map(32, rest=True)
    assert np.array_equal(rest_mask, mask)  # same pattern, so the same panel mask


def test_save_load_round_trip(samples, tmp_path):
    s = samples["skirt"]
    path = s.save(tmp_path / "skirt" / "000000.npz")
    t = load_sample(path)
    assert np.abs(t.posed_vertices - s.posed_vertices).max() <= QUANT_STEP
    assert t.pattern_json == s.pattern_json and t.view_angle == s.view_angle
    assert oct(path.stat().st_mode)[-3:] == "644"
    assert not list(path.parent.glob(".*partial"))


def test_interrupted_write_leaves_no_sample(samples, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(KeyboardInterrupt):
        samples["skirt"].save(tmp_path / "skirt" / "000001.npz")
    assert list((tmp_path / "skirt").iterdir()) == []


def test_bad_files_give_clear_errors(tmp_path):
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"garbage")
    with pytest.raises(InputError, match="cannot read .* as a dmap sample"):
        load_sample(bad)
    np.savez(tmp_path / "y.npz", a=np.zeros(3))
    with pytest.raises(InputError, match="not a dmap sample"):
        load_sample(tmp_path / "y.npz")
    with pytest.raises(InputError, match="does not exist"):
        SyntheticDataset(tmp_path / "missing")
    with pytest.raises(InputError, match="unknown split"):
        SyntheticDataset(FIXTURE, split="holdout")


def test_splits_are_deterministic_and_balanced():
    splits = [split_of("skirt", i) for i in range(2000)]
    assert splits == [split_of("skirt", i) for i in range(2000)]
    frac = {k: splits.count(k) / len(splits) for k in ("train", "val", "test")}
    assert 0.75 < frac["train"] < 0.85 and 0.07 < frac["val"] < 0.13


@pytest.mark.parametrize("override,needle", [
    ({"categories": ["dress"]}, "unknown category 'dress'"),
    ({"count": -1}, "synth.count = -1"),
    ({"edge_length": -0.01}, "synth.edge_length"),
    ({"body_resolution": "huge"}, "body_resolution"),
])
def test_bad_synth_settings(override, needle):
    with pytest.raises(ConfigError, match=needle):
        replace(generate.SynthConfig(), **override).validate()


def test_batch_resumes_and_records_failures(samples, tmp_path, monkeypatch):
    """A rerun skips existing files; a failing sample is logged and the rest go on."""
    calls = []

    def fake_generate(category, index, config, log=None):
        calls.append((category, index))
        if index == 1:
            raise RuntimeError("no acceptable drape")
        return replace(samples[category], index=index)

    monkeypatch.setattr(generate, "generate_sample", fake_generate)
    cfg = generate.SynthConfig(out_dir=str(tmp_path), categories=["skirt", "shirt"], count=3)
    first = generate.run_batch(cfg, progress=False)
    assert first["generated"] == 4 and first["failed"] == 2
    failures = [json.loads(line) for line in (tmp_path / "failures.jsonl").read_text().splitlines()]
    assert {(f["category"], f["index"]) for f in failures} == {("skirt", 1), ("shirt", 1)}
    calls.clear()
    second = generate.run_batch(cfg, progress=False)
    assert sorted(calls) == [("shirt", 1), ("skirt", 1)]  # only the missing ones
    assert second["skipped_existing"] == 4
    assert load_sample(tmp_path / "shirt" / "000002.npz").index == 2


@pytest.mark.slow
def test_generate_one_sample_end_to_end(tmp_path):
    """The real chain: body, pattern, drape on the low-res body, save, load, render."""
    cfg = generate.fixture_config(tmp_path, categories=["skirt"])
    summary = generate.run_batch(cfg, progress=False)
    assert summary["generated"] == 1
    s = load_sample(tmp_path / "skirt" / "000000.npz")
    assert s.renders["garment_mask_front"].sum() > 100
    assert s.info["drape"]["inside_fraction"] < 0.01
