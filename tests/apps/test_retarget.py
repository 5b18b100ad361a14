"""Retargeting (docs/retargeting.md): a run folder of the oracle pipeline on the fixture samples moved
onto other poses, shapes and motion frames, through the library and through ``dmap-retarget``."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import script
from dmap.apps._runfolder import open_run_folder, read_garment_obj
from dmap.apps.retarget import (RetargetSettings, SourceGarment, read_pose_file, retarget, write_animated_glb,
                                write_retarget)
from dmap.errors import InputError
from dmap.io import RUN_FORMAT_VERSION, load_context, write_reconstruction
from dmap.testing import oracle_pipeline

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "tests" / "fixtures" / "synth"
DATA = REPO / "data" / "synth"
POSE = {"upperleg01.L": [-0.5, 0.0, 0.0], "upperarm01.R": [0.0, 0.0, -0.5], "spine03": [0.2, 0.0, 0.0]}
"""A pose change: the left leg forward, the right arm raised, the spine bent."""


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Run folders of the oracle pipeline (the true garment and body) on the fixture samples."""
    root = tmp_path_factory.mktemp("runs")
    pipeline = oracle_pipeline()
    cache = {}

    def run(category: str) -> Path:
        if category not in cache:
            ctx = load_context(FIXTURE / category / "000000.npz")
            cache[category] = write_reconstruction(pipeline.run(ctx), root / category)
        return cache[category]

    return run


def obj_lines(path: Path, prefix: str) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.startswith(prefix)]


def synthetic_strain_range(category: str) -> float:
    """The largest mean |edge strain| of the category's synthetic drapes (``info.drape.stretch_mean``
    of every sample of data/synth: what the synthetic world accepted)."""
    values = []
    for path in sorted((DATA / category).glob("*.npz")):
        with np.load(path) as data:
            values.append(json.loads(str(data["meta"]))["info"]["drape"]["stretch_mean"])
    assert values, f"no synthetic samples of {category} under {DATA}"
    return float(np.max(values))


# -- the run folder -------------------------------------------------------------------------------


def test_a_run_folder_records_its_body_and_its_format(runs):
    from dmap.body import BodyModel
    from dmap.geometry.frames import fit_yaw_frame

    folder = runs("skirt")
    summary = json.loads((folder / "summary.json").read_text())
    record = json.loads((folder / "body.json").read_text())
    assert summary["format_version"] == record["format_version"] == RUN_FORMAT_VERSION
    assert record["model"] == "anny" and sorted(record["params"]) == ["pose", "resolution", "shape"]
    assert np.asarray(record["params"]["pose"]).shape == (17, 3) and len(record["params"]["shape"]) == 6
    # the parameters rebuild body.ply (up to the sample's view rotation)
    rebuilt = BodyModel.from_params(record["params"]).vertices
    frame = fit_yaw_frame(rebuilt, open_run_folder(folder).body_mesh[0])
    assert frame.residual < 1e-4 and abs(frame.yaw) > 0.01


def test_the_garment_obj_reads_back_with_its_pattern(runs):
    folder = runs("shirt")
    truth = load_context(FIXTURE / "shirt" / "000000.npz").ground_truth
    mesh = read_garment_obj(folder / "garment.obj", "shirt")
    g = truth.garment
    np.testing.assert_array_equal(mesh.faces, g.faces)
    np.testing.assert_array_equal(mesh.vertex_of_panel, g.vertex_of_panel)
    np.testing.assert_array_equal(mesh.panel_side, np.asarray(g.panel_side, np.int64))
    np.testing.assert_allclose(mesh.panel_uv, g.panel_uv, atol=1e-5)
    np.testing.assert_allclose(mesh.vertices, truth.garment_vertices, atol=1e-6)


# -- retargeting ----------------------------------------------------------------------------------


def test_a_retarget_to_the_same_body_moves_no_vertex_by_2_mm(runs, tmp_path):
    folder = runs("skirt")
    result = retarget(folder)
    moved = np.linalg.norm(result.garment.vertices - open_run_folder(folder).garment.vertices, axis=1)
    assert moved.max() < 0.002, moved.max()
    out = write_retarget(result, tmp_path / "same")
    assert obj_lines(out / "garment.obj", "vt ") == obj_lines(folder / "garment.obj", "vt ")
    assert obj_lines(out / "garment.obj", "f ") == obj_lines(folder / "garment.obj", "f ")


def _check_retarget(folder: Path, category: str, method: str, tmp_path: Path) -> dict:
    result = retarget(folder, pose=POSE, shape={"weight": 0.8}, method=method)
    stats = result.frames[0].stats
    assert stats["penetration_fraction"] < 0.01, stats
    assert stats["stretch_abs_mean"] <= synthetic_strain_range(category), stats
    out = write_retarget(result, tmp_path / f"{category}_{method}")
    assert obj_lines(out / "garment.obj", "vt ") == obj_lines(folder / "garment.obj", "vt ")
    assert obj_lines(out / "garment.obj", "f ") == obj_lines(folder / "garment.obj", "f ")
    moved = np.linalg.norm(result.garment.vertices - open_run_folder(folder).garment.vertices, axis=1)
    assert np.median(moved) > 0.01  # the garment did move with the body
    return stats


def test_a_new_pose_and_shape_keep_the_garment_outside_the_body_and_its_strain_in_range(runs, tmp_path):
    folder = runs("skirt")
    relaxed = _check_retarget(folder, "skirt", "relax", tmp_path)
    skinned = retarget(folder, pose=POSE, shape={"weight": 0.8}, method="skin").frames[0].stats
    # skinning alone pushes the thigh through the skirt and stretches it; the relaxation resolves both
    assert skinned["penetration_fraction"] > 0.01 and skinned["stretch_abs_mean"] > 2 * relaxed["stretch_abs_mean"]


@pytest.mark.slow
@pytest.mark.parametrize("category", ["trousers", "shirt", "open_shirt"])
def test_every_category_retargets_with_the_relaxation(runs, tmp_path, category):
    _check_retarget(runs(category), category, "relax", tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("category", ["skirt", "shirt"])
def test_the_short_simulation_retargets_too(runs, tmp_path, category):
    _check_retarget(runs(category), category, "simulate", tmp_path)


def test_a_motion_gives_a_numbered_sequence_and_an_animated_glb(runs, tmp_path, cli_env):
    import trimesh

    folder = runs("shirt")
    out = tmp_path / "turn"
    proc = subprocess.run([script("dmap-retarget"), f"run={folder}", f"output_dir={out}", "motion.kind=turn",
                           "motion.num_frames=60", "motion.frames=[30,45,59]", "relax.iterations=40"],
                          env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = sorted(p.name for p in out.iterdir())
    assert names == ["body_0030.ply", "body_0045.ply", "body_0059.ply", "config.yaml", "garment.glb",
                     "garment_0030.obj", "garment_0045.obj", "garment_0059.obj", "retarget.json", "retarget.log"]
    summary = json.loads((out / "retarget.json").read_text())
    assert [f["frame"] for f in summary["frames"]] == [30, 45, 59] and summary["motion"]["kind"] == "turn"
    assert all(f["penetration_fraction"] < 0.01 for f in summary["frames"])
    frames = [read_garment_obj(out / f"garment_{k:04d}.obj", "shirt") for k in (30, 45, 59)]
    assert np.linalg.norm(frames[2].vertices - frames[0].vertices, axis=1).min() > 0.01  # the body turned
    # the animated GLB: trimesh sees its first frame with the run's UVs; each morph target is a frame
    scene = trimesh.load(out / "garment.glb", force="scene")
    source = trimesh.load(folder / "garment.glb", force="scene")
    np.testing.assert_allclose(scene.geometry["garment"].visual.uv, source.geometry["garment"].visual.uv, atol=1e-6)
    vop = frames[0].vertex_of_panel
    np.testing.assert_allclose(scene.geometry["garment"].vertices, frames[0].vertices[vop], atol=1e-5)
    document, binary = _read_glb(out / "garment.glb")
    primitive = document["meshes"][0]["primitives"][0]
    assert len(primitive["targets"]) == 2 and document["animations"][0]["channels"][0]["target"]["path"] == "weights"
    base = _accessor(document, binary, primitive["attributes"]["POSITION"])
    for k, target in enumerate(primitive["targets"], start=1):
        np.testing.assert_allclose(base + _accessor(document, binary, target["POSITION"]), frames[k].vertices[vop],
                                   atol=1e-5)


def _read_glb(path: Path) -> tuple[dict, bytes]:
    data = path.read_bytes()
    assert data[:4] == b"glTF" and struct.unpack("<I", data[8:12])[0] == len(data)
    length = struct.unpack("<I", data[12:16])[0]
    document = json.loads(data[20:20 + length])
    return document, data[20 + length + 8:]


def _accessor(document: dict, binary: bytes, index: int) -> np.ndarray:
    accessor = document["accessors"][index]
    view = document["bufferViews"][accessor["bufferView"]]
    flat = np.frombuffer(binary, np.float32, count=accessor["count"] * 3, offset=view["byteOffset"])
    return flat.reshape(-1, 3)


def test_an_animated_glb_of_one_frame_has_no_animation(runs, tmp_path):
    mesh = open_run_folder(runs("skirt")).garment
    body = open_run_folder(runs("skirt")).body_mesh
    write_animated_glb(tmp_path / "one.glb", [mesh], [body[0]], body[1])
    document, _ = _read_glb(tmp_path / "one.glb")
    assert "animations" not in document and "targets" in document["meshes"][0]["primitives"][0]


# -- bad input ------------------------------------------------------------------------------------


def _fails_in_one_line(args: list[str], cwd: Path, env: dict, *needles: str) -> str:
    proc = subprocess.run([script("dmap-retarget"), *args], env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=300)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode != 0 and len(lines) == 1 and lines[0].startswith("dmap: error:"), proc.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


def test_a_pose_file_with_unknown_bones_names_them_and_writes_nothing(runs, tmp_path, cli_env):
    pose = tmp_path / "pose.json"
    pose.write_text(json.dumps({"upperleg01.L": [-0.4, 0, 0], "knee.L": [0.3, 0, 0], "elbow": [0, 0, 1]}))
    out = tmp_path / "out"
    _fails_in_one_line([f"run={runs('skirt')}", f"output_dir={out}", f"pose={pose}"], tmp_path, cli_env,
                       "knee.L, elbow", "POSE_BONES", "upperleg01.L")
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["pose.json"]
    with pytest.raises(InputError, match="unknown bones knee"):
        read_pose_file(pose)


def test_a_run_folder_of_an_earlier_dmap_asks_to_rerun_the_reconstruction(runs, tmp_path, cli_env):
    old = tmp_path / "old"
    shutil.copytree(runs("skirt"), old)
    (old / "body.json").unlink()
    summary = json.loads((old / "summary.json").read_text())
    del summary["format_version"]
    (old / "summary.json").write_text(json.dumps(summary))
    out = tmp_path / "out"
    _fails_in_one_line([f"run={old}", f"output_dir={out}"], tmp_path, cli_env, "earlier dmap", "re-run dmap-reconstruct")
    assert not out.exists()
    # a folder of another format version, or with the version but without body.json
    summary["format_version"] = RUN_FORMAT_VERSION + 1
    (old / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(InputError, match="re-run dmap-reconstruct"):
        SourceGarment.load(old)
    summary["format_version"] = RUN_FORMAT_VERSION
    (old / "summary.json").write_text(json.dumps(summary))
    with pytest.raises(InputError, match="no body.json.*re-run dmap-reconstruct"):
        SourceGarment.load(old)


@pytest.mark.parametrize("missing", ["garment.obj", "garment_rest.obj", "body.ply", "summary.json"])
def test_a_missing_file_is_named(runs, tmp_path, missing):
    folder = tmp_path / "run"
    shutil.copytree(runs("skirt"), folder)
    (folder / missing).unlink()
    with pytest.raises(InputError, match=missing.replace(".", r"\.")):
        SourceGarment.load(folder)


def test_bad_targets_fail_in_one_line(runs, tmp_path):
    from dmap.synth.motion import make_motion

    source = SourceGarment.load(runs("skirt"))
    with pytest.raises(InputError, match="unknown shape parameters belly"):
        retarget(source, shape={"belly": 0.4})
    with pytest.raises(InputError, match="either a pose or a motion"):
        retarget(source, pose=POSE, motion=make_motion("walk", 10))
    with pytest.raises(InputError, match="frame 12 is outside"):
        retarget(source, motion=make_motion("walk", 10), frames=[2, 12])
    with pytest.raises(InputError, match="3 numbers"):
        retarget(source, pose={"root": [0, 1]})


def test_a_failed_write_leaves_nothing(runs, tmp_path, monkeypatch):
    import dmap.io

    result = retarget(runs("skirt"), method="skin")

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(dmap.io, "write_obj_with_pattern", broken)
    with pytest.raises(OSError):
        write_retarget(result, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


def test_settings_reject_bad_values():
    from dmap.errors import ConfigError

    with pytest.raises(ConfigError, match="method='simlate' is not one of skin, relax, simulate"):
        RetargetSettings(method="simlate")
    with pytest.raises(ConfigError, match="relax.iterations"):
        RetargetSettings(relax={"iterations": -1})


@pytest.mark.slow
def test_the_simulation_follows_a_motion_frame_by_frame(runs):
    from dmap.synth.motion import make_motion

    settings = RetargetSettings(method="simulate", simulate={"frames": 5})
    result = retarget(runs("shirt"), motion=make_motion("turn", 40), frames=[30, 33], settings=settings)
    first, second = result.frames
    assert [f.target.frame for f in result.frames] == [30, 33]
    assert first.stats["penetration_fraction"] < 0.01 and second.stats["penetration_fraction"] < 0.01
    # the second frame is three simulated frames after the first, not a fresh settle: it is cheaper
    assert second.seconds["simulate"] < first.seconds["simulate"]
    assert np.linalg.norm(second.garment.vertices - first.garment.vertices, axis=1).max() > 0.002
