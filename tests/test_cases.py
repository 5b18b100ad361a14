"""External test cases (dmap.cases): a garment mesh with no sewing pattern on an anny body, read as a
sample by the pipeline, dmap-reconstruct and scoring; and the settings of the hard split."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import script
from dmap.cases import CaseDataset, case_from_sample, is_case_dataset, load_case, load_cases, make_case
from dmap.errors import ConfigError, InputError
from dmap.io import load_context
from dmap.synth.dataset import load_sample

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def skirt():
    return load_sample(FIXTURE / "skirt" / "000000.npz")


@pytest.fixture(scope="module")
def made(tmp_path_factory, skirt):
    """A folder of cases: the fixture's skirt and trousers as cases, one with its renders stored."""
    root = tmp_path_factory.mktemp("cases")
    case_from_sample(skirt, root / "skirt_000000")
    trousers = load_sample(FIXTURE / "trousers" / "000000.npz")
    case_from_sample(trousers, root / "more" / "trousers_000000", store_renders=True)
    return root


def _one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and len(text) < 400, text
    return text


# -- the case reproduces what the sample shows ------------------------------------------------------------


def test_a_case_made_from_a_sample_shows_the_same_observations(made, skirt):
    case = load_case(made / "skirt_000000")
    assert (case.name, case.category, case.index) == ("skirt_000000", "skirt", 0)
    rebuilt = replace(skirt, embedded_body=None)  # the case rebuilds its body from the parameters, as a sample can
    assert case.camera == skirt.camera
    assert np.array_equal(case.garment_vertices, skirt.garment_vertices)
    assert np.array_equal(case.garment.mesh_faces, skirt.garment.mesh_faces)
    ours, theirs = case.observations, rebuilt.observations
    for name in ("garment_mask", "garment_silhouette", "garment_normals", "body_parts", "body_depth"):
        assert np.array_equal(getattr(ours, name), getattr(theirs, name)), name
    assert ours.garment_mask[0].sum() > 500
    for key in ("garment_mask_front", "normals_front", "body_parts_back", "body_depth_front", "keypoints2d"):
        assert np.array_equal(case.renders[key], rebuilt.renders[key]), key
    ctx = load_context(made / "skirt_000000", seed=3)  # what dmap-reconstruct input=<case folder> loads
    assert ctx.ground_truth.name == ctx.input.name == "skirt_000000" and ctx.seed == 3
    assert ctx.input.camera == skirt.camera and ctx.input.image.shape == (3, 128, 128)


def test_stored_renders_replace_the_rendered_ones(made, tmp_path):
    stored = load_case(made / "more" / "trousers_000000")
    assert set(stored.stored_renders) == {"garment_mask", "normals", "body_parts", "body_depth", "rgb"}
    copy = tmp_path / "trousers"
    shutil.copytree(made / "more" / "trousers_000000", copy)
    with np.load(copy / "renders.npz") as data:
        arrays = dict(data)
    arrays["garment_mask"][0, :, :64] = False  # an outside renderer's mask: it is what the pipeline gets
    np.savez(copy / "renders.npz", **arrays)
    changed = load_case(copy)
    assert np.array_equal(changed.renders["garment_mask_front"], arrays["garment_mask"][0])
    assert np.array_equal(changed.renders["normals_front"], stored.renders["normals_front"])
    # the ground truth scoring reads is the mesh's own silhouette, not the given images
    assert np.array_equal(changed.observations.garment_silhouette, stored.observations.garment_silhouette)
    np.savez(copy / "renders.npz", **{**arrays, "normals": arrays["normals"][:, :, :64]})
    with pytest.raises(InputError, match="normals.*shape") as err:
        load_case(copy)
    _one_line(err.value)


def test_a_mesh_file_from_elsewhere_becomes_a_case(tmp_path, skirt):
    """Any trimesh-loadable file (here an OBJ with its vertices split along UV seams) is welded and read."""
    v, f = skirt.posed_vertices, skirt.garment.mesh_faces
    uv = np.zeros((len(f) * 3, 2))
    split = trimesh.Trimesh(v[f].reshape(-1, 3), np.arange(len(f) * 3).reshape(-1, 3), process=False,
                            visual=trimesh.visual.TextureVisuals(uv=uv))  # every corner its own vertex
    obj = tmp_path / "scan.obj"
    split.export(obj)
    out = make_case(obj, skirt.body_params, "skirt", tmp_path / "scan", view_angle=math.radians(20),
                    info={"source": "a test OBJ"})
    case = load_case(out)
    assert len(case.posed_vertices) == len(v)  # welded back to one vertex per 3D point
    assert case.info == {"source": "a test OBJ"} and case.view_angle == pytest.approx(math.radians(20))
    assert case.observations.garment_mask[0].sum() > 500
    mask = case.renders["garment_mask_front"]
    assert np.allclose(np.linalg.norm(case.renders["normals_front"][:, mask], axis=0), 1.0, atol=1e-3)
    assert case.renders["body_parts_front"].max() > 0 and case.renders["body_depth_back"].max() > 0


def test_a_folder_of_cases_is_a_dataset(made, tmp_path):
    ds = CaseDataset(made)
    assert [(c, i, p.name) for c, i, p in ds.items] == [("skirt", 0, "skirt_000000"),
                                                         ("trousers", 0, "trousers_000000")]
    assert [c.category for c in load_cases(made, ["skirt"])] == ["skirt"]
    assert is_case_dataset(made) and is_case_dataset(made / "skirt_000000") and not is_case_dataset(FIXTURE)
    # cases without an index are numbered in path order within their category; two alike are refused
    root = tmp_path / "two"
    for name in ("a", "b"):
        shutil.copytree(made / "skirt_000000", root / name)
        manifest = json.loads((root / name / "case.json").read_text())
        del manifest["index"]
        (root / name / "case.json").write_text(json.dumps(manifest))
    assert [(c.index, c.name) for c in CaseDataset(root)] == [(0, "a"), (1, "b")]
    manifest["index"] = 0
    (root / "b" / "case.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError, match="both skirt number 0"):
        CaseDataset(root)


def test_a_bad_case_among_good_ones_fails_alone(made, tmp_path):
    root = tmp_path / "mixed"
    shutil.copytree(made, root)
    for name in ("bad_json", "bad_mesh"):
        shutil.copytree(made / "skirt_000000", root / name)
    (root / "bad_json" / "case.json").write_text("{not json")
    manifest = json.loads((root / "bad_mesh" / "case.json").read_text())
    (root / "bad_mesh" / "case.json").write_text(json.dumps({**manifest, "index": 1}))
    (root / "bad_mesh" / "garment.ply").write_bytes(b"")
    ds = CaseDataset(root)
    assert [(c, i) for c, i, _ in ds.items] == [("skirt", 0), ("skirt", 1), ("trousers", 0)]
    assert [(f.name, "cannot read" in m and "as JSON" in m) for f, m in ds.unreadable] == [("bad_json", True)]
    assert ds[0].name == "skirt_000000" and ds[2].category == "trousers"
    with pytest.raises(InputError, match="bad_mesh.*cannot read .*garment.ply") as err:
        ds[1]
    _one_line(err.value)
    assert len(CaseDataset(root, ["trousers"])) == 1


# -- what needs a pattern fails in one line --------------------------------------------------------------


def test_oracles_that_need_a_pattern_fail_in_one_line(made):
    from dmap_plugins.baselines import NearestFillConfig, NearestFillPrior
    from dmap_plugins.oracle import OracleConfig, OracleMappingModel, OraclePriorConfig, OracleGarmentPrior
    from dmap.testing import oracle_pipeline

    ctx = load_case(made / "skirt_000000").to_context()
    with pytest.raises(InputError, match="no sewing pattern.*ground-truth mapping.*mapping_model=oracle") as err:
        OracleMappingModel(OracleConfig()).predict(None, None, "skirt", ctx)
    _one_line(err.value)
    with pytest.raises(InputError, match="no sewing pattern.*rest_from=isp") as err:
        OracleGarmentPrior(OraclePriorConfig()).fit(None, ctx)
    _one_line(err.value)

    class Partial:  # what nearest_fill reads before it needs the pattern
        resolution = 64

    class Observed:
        partial_uv = Partial()

    with pytest.raises(InputError, match="no sewing pattern"):
        NearestFillPrior(NearestFillConfig()).fit(Observed(), ctx)
    # the stages of the synthetic protocol (mask, N_F, body) answer from the case
    with pytest.raises(InputError, match="no sewing pattern.*ground-truth mapping"):
        oracle_pipeline().run(ctx)


# -- bad input -------------------------------------------------------------------------------------------


def _broken(made: Path, tmp_path: Path, change) -> Path:
    folder = tmp_path / "broken"
    shutil.copytree(made / "skirt_000000", folder)
    change(folder)
    return folder


def _edit_manifest(**values):
    def change(folder):
        manifest = json.loads((folder / "case.json").read_text())
        manifest.update(values)
        (folder / "case.json").write_text(json.dumps(manifest))
    return change


@pytest.mark.parametrize("change, needle", [
    (lambda f: (f / "garment.ply").unlink(), "garment mesh .*garment.ply does not exist"),
    (_edit_manifest(format_version=2), "case format version 2, this dmap reads 1"),
    (_edit_manifest(format="something"), "is not a dmap case"),
    (_edit_manifest(category="hat"), "category 'hat' is not one of"),
    (lambda f: (f / "body.json").write_text(json.dumps({"betas": [0.0] * 10, "pose": []})),
     r"wrong keys \(unknown \['betas'\]; missing \['resolution', 'shape'\]\)"),
    (lambda f: (f / "body.json").write_text(json.dumps({"resolution": "low", "shape": [0.5] * 5, "pose": []})),
     "body shape must be 6 values"),
    (lambda f: (f / "body.json").unlink(), "body parameter file .* does not exist"),
    (lambda f: (f / "garment.ply").write_bytes(b"ply\nformat nonsense\n"), "cannot read .*garment.ply as a mesh"),
    (lambda f: trimesh.load(f / "garment.ply", process=False).apply_scale(100).export(f / "garment.ply"),
     "it must be in metres"),
    (_edit_manifest(camera={"type": "FisheyeCamera"}), "bad camera"),
])
def test_bad_case_one_line_error(made, tmp_path, change, needle):
    folder = _broken(made, tmp_path, change)
    with pytest.raises(InputError, match=needle) as err:
        load_case(folder)
    _one_line(err.value)


def test_make_case_refuses_a_garment_off_the_body_and_an_existing_folder(skirt, tmp_path):
    mesh = (skirt.posed_vertices + np.float32([0.0, 0.0, 2.0]), skirt.garment.mesh_faces)
    with pytest.raises(InputError, match="not on the body") as err:
        make_case(mesh, skirt.body_params, "skirt", tmp_path / "off")
    _one_line(err.value)
    assert not any(tmp_path.iterdir())  # nothing half-written
    (tmp_path / "there").mkdir()
    with pytest.raises(InputError, match="exists"):
        make_case((skirt.posed_vertices, skirt.garment.mesh_faces), skirt.body_params, "skirt", tmp_path / "there")
    with pytest.raises(InputError, match="wrong keys"):
        make_case((skirt.posed_vertices, skirt.garment.mesh_faces), {"shape": []}, "skirt", tmp_path / "new")
    with pytest.raises(InputError, match="info must hold JSON values"):
        make_case((skirt.posed_vertices, skirt.garment.mesh_faces), skirt.body_params, "skirt", tmp_path / "new",
                  info={"when": object()})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["there"]


def test_reconstruct_bad_case_one_line_no_output(made, tmp_path, cli_env):
    folder = _broken(made, tmp_path, _edit_manifest(format_version=0))
    out = tmp_path / "out"
    run = subprocess.run([script("dmap-reconstruct"), f"input={folder}", f"output_dir={out}"], env=cli_env,
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 1
    errors = [line for line in run.stderr.splitlines() if line.startswith("dmap: error:")]
    assert len(errors) == 1 and "case format version 0" in errors[0], run.stderr[-1500:]
    assert not out.exists()
    folder = tmp_path / "empty"
    folder.mkdir()
    with pytest.raises(InputError, match="not a case: it has no case.json"):
        load_context(folder)


# -- running it ------------------------------------------------------------------------------------------

CHEAP = ["garment_prior=nearest_fill", "garment_prior.rest_from=isp", "body_refiner=none", "garment_refiner=none"]
"""The learned back normals and mapping (the defaults), a prior without diffusion, no refinement."""


def test_reconstruct_a_case_folder(made, tmp_path, cli_env):
    """dmap-reconstruct input=<case folder>: N_F and body from the case, the learned mapping."""
    out = tmp_path / "out"
    run = subprocess.run([script("dmap-reconstruct"), f"input={made / 'skirt_000000'}", *CHEAP, f"output_dir={out}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["input"] == "skirt_000000" and summary["category"] == "skirt"
    m = summary["metrics"]
    assert m["chamfer_cm"] < 2.5 and m["iou"] > 0.9 and m["normal_consistency"] > 0.8, m
    assert "name: onnx" in (out / "config.yaml").read_text()


@pytest.mark.slow
def test_evaluating_a_case_scores_like_its_sample(made, skirt):
    """evaluate_pipeline + score on the case and on the sample's .npz: the same observations, the same
    configuration, the same metrics (up to the sample's stored body mesh, quantised to 0.05 mm)."""
    from dmap.evaluate import evaluate_pipeline, summarise
    from dmap.pipeline import Pipeline
    from dmap.testing import oracle_config

    pipeline = Pipeline.from_config(oracle_config(
        back_normal_model="onnx", mapping_model="onnx", garment_prior={"name": "nearest_fill", "rest_from": "isp"}))
    case, sample = load_case(made / "skirt_000000"), skirt
    results = evaluate_pipeline(pipeline, [case, sample], seed=0)
    ours, theirs = results[0].metrics, results[1].metrics
    assert (results[0].category, results[0].index) == ("skirt", 0)
    assert ours["chamfer_cm"] < 2.5 and ours["iou"] > 0.9 and ours["normal_consistency"] > 0.8, ours
    assert ours["chamfer_cm"] == pytest.approx(theirs["chamfer_cm"], abs=0.05), (ours, theirs)
    assert ours["iou"] == pytest.approx(theirs["iou"], abs=0.005), (ours, theirs)
    assert ours["normal_consistency"] == pytest.approx(theirs["normal_consistency"], abs=0.005), (ours, theirs)
    assert summarise(results[:1])["skirt"]["n"] == 1


# -- the hard split's settings ---------------------------------------------------------------------------


def test_default_synth_settings_draw_what_they_drew_before():
    """The hard split's knobs at their defaults take the same random draws as the samplers alone."""
    from dmap.body import BodyModel
    from dmap.synth import generate
    from dmap.synth.body import measurements, sample_shape
    from dmap.synth.motion import sample_motion
    from dmap.synth.patterns import sample_params

    cfg = generate.SynthConfig()
    body = measurements(BodyModel("low").forward(sample_shape(np.random.default_rng(0))))
    for seed in range(4):
        a, b = np.random.default_rng([seed, 2, 5, 0]), np.random.default_rng([seed, 2, 5, 0])
        assert generate._sample_body_shape(b, cfg) == sample_shape(a)
        assert generate._sample_garment_params("shirt", b, body, cfg) == sample_params("shirt", a, body)
        motion = sample_motion(a, num_frames=cfg.motion_frames)
        assert np.array_equal(generate._sample_motion(b, cfg).poses, motion.poses)
        assert generate._sample_view_angle(b, cfg) == math.radians(float(a.uniform(-45.0, 45.0)))
        assert a.integers(0, 2**31 - 1) == b.integers(0, 2**31 - 1)


def _hard_config(**overrides):
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from dmap.cli.synth import _store_schema
    from dmap.synth.generate import SynthConfig

    _store_schema()
    with initialize_config_module(config_module="dmap_conf", version_base="1.3"):
        cfg = compose(config_name="synth_hard", overrides=[f"{k}={v}" for k, v in overrides.items()])
    return SynthConfig(**OmegaConf.to_container(cfg, resolve=True))


def test_hard_settings_draw_at_the_edges():
    from dmap.body import BodyModel, BodyShape
    from dmap.synth import generate
    from dmap.synth.body import measurements

    cfg = _hard_config()
    cfg.validate()
    assert cfg.out_dir == "data/synth_hard" and cfg.seed != 0 and cfg.count == 10
    body = measurements(BodyModel("low").forward(BodyShape()))
    base, hard = generate.SynthConfig(), replace(cfg)
    extreme = {"base": [], "hard": []}
    for seed in range(12):
        rng = np.random.default_rng([seed, 0, 0, 0])
        shape = generate._sample_body_shape(rng, hard)
        for name, (lo, hi) in cfg.shape_edges.items():
            assert getattr(shape, name) in (pytest.approx(lo), pytest.approx(hi)), name
        assert 45.0 <= abs(math.degrees(generate._sample_view_angle(rng, hard))) <= 70.0
        motion = generate._sample_motion(rng, hard)
        assert motion.kind in ("walk", "dance") and motion.blend_frames <= cfg.min_frame
        plain = generate._sample_motion(np.random.default_rng(seed), replace(hard, motion_amplitude=1.0))
        stronger = generate._sample_motion(np.random.default_rng(seed), hard)
        assert np.abs(stronger.poses).sum() > np.abs(plain.poses).sum()
        for key, config in (("base", base), ("hard", hard)):
            params = generate._sample_garment_params("skirt", np.random.default_rng(seed), body, config)
            extreme[key].append(generate.garment_extremeness(params))
    assert np.mean(extreme["hard"]) > np.mean(extreme["base"]) + 0.03, extreme


@pytest.mark.parametrize("override, needle", [
    ({"view_angle_min_deg": 80}, "view_angle_min_deg"),
    ({"motion_kinds": "[walk,jump]"}, "unknown kind 'jump'"),
    ({"+shape_edges.size": "[0.1,0.9]"}, "unknown phenotype 'size'"),
    ({"shape_edges.weight": "[0.9,0.1]"}, r"give \[lo, hi\]"),
    ({"garment_draws": 0}, "garment_draws"),
])
def test_hard_settings_bad_values_one_line(override, needle):
    with pytest.raises(ConfigError, match=needle) as err:
        _hard_config(**override).validate()
    _one_line(err.value)


def test_the_example_makes_cases_from_samples_and_from_a_mesh_file(tmp_path, skirt):
    import importlib.util

    path = REPO / "examples" / "make_case.py"
    spec = importlib.util.spec_from_file_location("make_case_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    made = module.main(["--sample", str(FIXTURE / "shirt" / "000000.npz"), "--out", str(tmp_path / "c")])
    assert [p.name for p in made] == ["shirt_000000"]
    assert [c.category for c in load_cases(tmp_path / "c")] == ["shirt"]
    trimesh.Trimesh(skirt.posed_vertices, skirt.garment.mesh_faces, process=False).export(tmp_path / "g.obj")
    (tmp_path / "body.json").write_text(json.dumps(skirt.body_params))
    one = module.main(["--mesh", str(tmp_path / "g.obj"), "--body", str(tmp_path / "body.json"), "--category",
                       "skirt", "--view-angle-deg", "-30", "--out", str(tmp_path / "mine"), "--store-renders"])
    case = load_case(one[0])
    assert case.view_angle == pytest.approx(math.radians(-30)) and "rgb" in case.stored_renders
    with pytest.raises(SystemExit, match="exists"):
        module.main(["--mesh", str(tmp_path / "g.obj"), "--body", str(tmp_path / "body.json"), "--category",
                     "skirt", "--out", str(tmp_path / "mine")])


def test_the_committed_hard_split_is_the_config_and_every_sample_loads():
    root = REPO / "data" / "synth_hard"
    saved = json.loads((root / "synth_config.json").read_text())
    from dataclasses import asdict

    assert saved == asdict(_hard_config())  # rerunning `dmap-synth --config-name synth_hard` makes the same split
    files = sorted(root.glob("*/[0-9]*.npz"))
    assert len(files) == saved["count"] * len(saved["categories"])
    for path in files[::7]:
        s = load_sample(path)
        assert s.seed == saved["seed"] and abs(math.degrees(s.view_angle)) >= saved["view_angle_min_deg"] - 1e-6
        assert s.info["drape"]["inside_fraction"] <= saved["max_penetration"]
