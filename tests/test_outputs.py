"""The files of a run (docs/outputs.md): GLB scene, sewing pattern (JSON, SVG), summary image, and
that a run writes them atomically and nothing outside its output folder."""

from __future__ import annotations

import json
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from conftest import script
from dmap.io import _texture_uv, load_context, write_reconstruction
from dmap.output.pattern import extract_pattern
from dmap.testing import oracle_pipeline, true_rest_garment

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"
SVG = "{http://www.w3.org/2000/svg}"
FILES = ["body.json", "body.ply", "config.yaml", "garment.glb", "garment.obj", "garment_rest.obj", "maps.npz", "pattern.json",
         "pattern.svg", "summary.json", "summary.png"]


@pytest.fixture(scope="module")
def result():
    return oracle_pipeline().run(load_context(FIXTURE / "skirt" / "000000.npz"))


@pytest.fixture(scope="module")
def written(result, tmp_path_factory):
    return write_reconstruction(result, tmp_path_factory.mktemp("run") / "out", config_yaml="seed: 0\n")


def test_a_run_writes_every_file(written):
    assert sorted(p.name for p in written.iterdir()) == FILES
    assert not [p for p in written.parent.iterdir() if p.name.startswith(".")]  # no partial folder left


def test_glb_holds_the_garment_with_its_uvs_and_the_body(result, written):
    import trimesh

    scene = trimesh.load(written / "garment.glb", force="scene")
    assert sorted(scene.geometry) == ["body", "garment"]
    mesh, body = result.garment.mesh, result.body
    garment = scene.geometry["garment"]
    assert garment.vertices.shape == (len(mesh.panel_uv), 3) and len(garment.faces) == len(mesh.faces)
    np.testing.assert_allclose(garment.vertices, mesh.vertices[mesh.vertex_of_panel], atol=1e-6)
    np.testing.assert_allclose(garment.visual.uv, _texture_uv(mesh.panel_uv, mesh.panel_side), atol=1e-6)
    assert scene.geometry["body"].vertices.shape == body.vertices.shape


def test_svg_draws_one_outline_per_panel_and_labels_its_seams(written):
    root = ET.parse(written / "pattern.svg").getroot()
    assert root.get("width", "").endswith("cm") and root.get("viewBox").startswith("0 0 ")
    panels = [g for g in root.iter(f"{SVG}g") if g.get("class") == "panel"]
    assert [g.get("id") for g in panels] == ["panel-front", "panel-back"]
    for g in panels:
        assert len([p for p in g.iter(f"{SVG}polygon") if p.get("class") == "outline"]) == 1
        assert len([p for p in g.iter(f"{SVG}polyline") if p.get("class") == "grain-line"]) == 1
        seams = {p.get("data-label") for p in g.iter(f"{SVG}polyline") if p.get("class") == "seam"}
        assert seams == {"seam_side_left", "seam_side_right"}
    texts = {t.text for t in root.iter(f"{SVG}text")}
    assert {"seam_side_left", "seam_side_right"} <= texts  # named along the seams and in the legend


def test_pattern_json_is_at_the_rest_garments_true_size(result, written):
    """The outlines in cm measure G_rest's boundary edges in 3D, the areas its panels' areas."""
    pattern = json.loads((written / "pattern.json").read_text())
    mesh = result.rest.mesh
    assert pattern["category"] == "skirt" and pattern["scale_m_per_uv"] == pytest.approx(0.7)
    assert pattern["measured_scale_m_per_uv"] == pytest.approx(pattern["scale_m_per_uv"], rel=0.03)
    for panel in pattern["panels"]:
        side = panel["side"]
        own = np.flatnonzero(mesh.panel_side == side)
        for outline in panel["outlines"]:
            uv, cm = np.array(outline["uv"]), np.array(outline["cm"])
            np.testing.assert_allclose(cm, uv * pattern["scale_m_per_uv"] * 100, atol=1e-2)
            nearest = own[np.argmin(np.linalg.norm(mesh.panel_uv[own][None] - uv[:, None], axis=2), axis=1)]
            xyz = mesh.vertices[mesh.vertex_of_panel[nearest]]
            true_cm = 100 * np.linalg.norm(xyz - np.roll(xyz, -1, axis=0), axis=1)
            drawn_cm = np.linalg.norm(cm - np.roll(cm, -1, axis=0), axis=1)
            assert drawn_cm.sum() == pytest.approx(true_cm.sum(), rel=0.03)
            assert sum(s["count"] for s in outline["segments"]) == len(uv)
        assert panel["area_cm2"] == pytest.approx(panel["rest_area_cm2"], rel=0.03)
    segment = {(name, s["label"]): s for p, name in zip(pattern["panels"], ("front", "back"))
               for o in p["outlines"] for s in o["segments"] if s["kind"] == "seam"}
    for seam in pattern["seams"]:  # the two sides of a seam are equally long
        assert seam["front"] and seam["back"]
        front, back = segment[("front", seam["label"])], segment[("back", seam["label"])]
        assert front["length_cm"] == pytest.approx(back["length_cm"], rel=0.05)


@pytest.mark.parametrize("category,seams", [
    ("skirt", {"side"}), ("trousers", {"side", "inseam"}), ("shirt", {"side", "shoulder"}),
    ("open_shirt", {"side", "shoulder", "sleeve"}),
])
def test_seams_are_named_from_their_geometry(category, seams):
    truth = load_context(FIXTURE / category / "000000.npz").ground_truth
    pattern = extract_pattern(true_rest_garment(truth, 64).mesh)
    expected = {f"seam_{kind}_{side}" for kind in seams for side in ("left", "right")}
    assert sorted(s.label for s in pattern.seams) == sorted(expected)
    assert all(s.front is not None and s.back is not None for s in pattern.seams)
    assert [len(p.outlines) for p in pattern.panels] == ([2, 1] if category == "open_shirt" else [1, 1])


def test_summary_png_shows_the_run(written):
    import cv2

    from dmap.output.summary import TILE

    image = cv2.imread(str(written / "summary.png"))
    assert image.shape == (2 * TILE + 3 * TILE // 2, 4 * TILE, 3)
    assert image.std() > 20  # not blank


def test_a_failed_write_writes_nothing(result, tmp_path, monkeypatch):
    import dmap.output

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(dmap.output, "write_summary", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        write_reconstruction(result, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "kept").mkdir()
    (tmp_path / "kept" / "summary.json").write_text("{}")
    with pytest.raises(RuntimeError, match="disk full"):
        write_reconstruction(result, tmp_path / "kept")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kept"]
    assert [p.name for p in (tmp_path / "kept").iterdir()] == ["summary.json"]


def test_the_log_goes_into_the_chosen_output_folder(tmp_path, cli_env):
    out = subprocess.run([script("dmap-reconstruct"), "garment_prior=oracle", f"input={FIXTURE / 'shirt' / '000000.npz'}",
                          f"output_dir={tmp_path / 'results' / 'shirt'}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert [p.name for p in tmp_path.iterdir()] == ["results"]  # no outputs/<date>/<time>/ in the working directory
    assert sorted(p.name for p in (tmp_path / "results" / "shirt").iterdir()) == sorted([*FILES, "reconstruct.log"])


def test_a_failed_run_leaves_no_folder_behind(tmp_path, cli_env):
    bad = tmp_path / "photo.png"
    bad.write_bytes(b"not a png")
    out = subprocess.run([script("dmap-reconstruct"), f"input={bad}", f"output_dir={tmp_path / 'a' / 'b' / 'out'}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert out.returncode == 1 and "cannot read" in out.stderr, out.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["photo.png"]


def test_the_run_dir_follows_output_dir_only_when_chosen():
    from dmap.cli.reconstruct import with_run_dir_in_output_dir as add

    assert add(["output_dir=out"]) == ["output_dir=out", "hydra.run.dir=${output_dir}"]
    assert add(["input=x.png"]) == ["input=x.png"]
    assert add(["output_dir=out", "hydra.run.dir=run"]) == ["output_dir=out", "hydra.run.dir=run"]
    assert add(["-m", "output_dir=out"]) == ["-m", "output_dir=out"]


def test_a_photo_input_adds_the_overlay_and_other_inputs_do_not(result, written, tmp_path):
    from dmap.frontend.types import PhotoInput

    assert not (written / "overlay.png").exists()  # a synthetic sample: no photo to draw on
    image = np.asarray(result.observations.framing.input.image, np.float32)
    photo = PhotoInput(image=image, name="photo", original_size=image.shape[1:])
    out = write_reconstruction(result, tmp_path / "photo", photo=photo)
    overlay = cv2_read(out / "overlay.png")
    assert overlay.shape == (*image.shape[1:], 3)
    drawn = np.abs(overlay.astype(np.float32) / 255 - image.transpose(1, 2, 0)[..., ::-1]).max(axis=2) > 0.05
    garment = np.asarray(result.observations.segmentation.garment_mask, bool)
    assert drawn[garment].mean() > 0.5 and drawn[~garment].mean() < drawn[garment].mean()


def cv2_read(path):
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, path
    return image
