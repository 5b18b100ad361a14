"""Texture editing (dmap.apps.texture, dmap-texture): the true-size panel canvas, a painting or a
tile mapped onto the garment through its panel UVs, the textured OBJ/GLB, and bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import script
from dmap.apps import texture
from dmap.errors import ConfigError, InputError
from dmap.io import load_context, write_reconstruction
from dmap.testing import oracle_pipeline

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"
RED = np.array([255, 0, 0])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A dmap-reconstruct run folder of the skirt fixture (oracle pipeline, about 2 s)."""
    result = oracle_pipeline().run(load_context(FIXTURE / "skirt" / "000000.npz"))
    return write_reconstruction(result, tmp_path_factory.mktemp("recon") / "skirt")


@pytest.fixture(scope="module")
def run(run_dir):
    return texture.load_run(run_dir)


@pytest.fixture(scope="module")
def drawn(run, tmp_path_factory):
    """The layout written to disk: (image, sidecar)."""
    png, sidecar = texture.write_layout(texture.layout(run), tmp_path_factory.mktemp("layout") / "layout.png")
    return texture.read_image(png), json.loads(sidecar.read_text())


def canvas_px(sidecar: dict, uv: np.ndarray, side: np.ndarray) -> np.ndarray:
    """Canvas pixels of panel points by the sidecar's documented formula (not the library's code)."""
    panels = {p["side"]: p for p in sidecar["panels"]}
    k = sidecar["px_per_uv"]
    origin = np.array([panels[int(s)]["origin_px"] for s in side])
    sign = np.array([panels[int(s)]["x_sign"] for s in side])
    return np.stack([origin[:, 0] + sign * uv[:, 0] * k, origin[:, 1] - uv[:, 1] * k], axis=1)


def sample(image: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Texture colours ``(N, 3)`` at texture coordinates ``(N, 2)`` (``(0, 0)`` bottom left), nearest texel."""
    h, w = image.shape[:2]
    col = np.clip(np.floor(st[:, 0] * w).astype(int), 0, w - 1)
    row = np.clip(np.floor((1.0 - st[:, 1]) * h).astype(int), 0, h - 1)
    return image[row, col].astype(int)


def is_red(colours: np.ndarray) -> np.ndarray:
    return (colours[:, 0] > 200) & (colours[:, 1] < 60) & (colours[:, 2] < 60)


# --- the canvas ------------------------------------------------------------------------------------------------


def test_layout_is_at_true_size_with_the_sidecar_geometry(run, drawn):
    image, sidecar = drawn
    pattern = run.pattern
    ppc = sidecar["px_per_cm"]
    assert image.shape == (sidecar["height_px"], sidecar["width_px"], 3)
    assert sidecar["px_per_uv"] == pytest.approx(pattern["scale_m_per_uv"] * 100 * ppc)
    boxes = []
    for panel in pattern["panels"]:
        outline = panel["outlines"][0]
        px = canvas_px(sidecar, np.array(outline["uv"]), np.full(len(outline["uv"]), panel["side"]))
        cm = np.array(outline["cm"])
        # widths and heights in pixels are the pattern's centimetres times px_per_cm
        assert np.ptp(px[:, 0]) == pytest.approx(np.ptp(cm[:, 0]) * ppc, rel=1e-3)
        assert np.ptp(px[:, 1]) == pytest.approx(np.ptp(cm[:, 1]) * ppc, rel=1e-3)
        boxes.append((px[:, 0].min(), px[:, 0].max(), px[:, 1].min(), px[:, 1].max()))
        # v up: the outline's highest point is the smallest row
        assert px[np.argmax(cm[:, 1]), 1] == pytest.approx(px[:, 1].min())
    (f0, f1, _, _), (b0, b1, _, _) = boxes
    assert f1 < b0 and (b0 - f1) / ppc == pytest.approx(sidecar["gap_cm"], abs=0.2)  # front left, gap between
    assert f0 / ppc == pytest.approx(sidecar["margin_cm"], abs=0.2)
    assert all(0 <= b[0] and b[1] <= image.shape[1] and 0 <= b[2] and b[3] <= image.shape[0] for b in boxes)


def test_layout_draws_seams_in_their_colours_outside_the_panels(run, drawn):
    from dmap.output.pattern import seam_colour

    image, sidecar = drawn
    labels = [s["label"] for s in run.pattern["seams"]]
    assert sorted(labels) == ["seam_side_left", "seam_side_right"]
    mesh = run.garment
    px = canvas_px(sidecar, mesh.panel_uv.astype(np.float64), mesh.panel_side)
    for panel in run.pattern["panels"]:
        outline = panel["outlines"][0]
        pts = canvas_px(sidecar, np.array(outline["uv"]), np.full(len(outline["uv"]), panel["side"]))
        for seg in outline["segments"]:
            if seg["label"] is None:
                continue
            colour = np.array([int(seam_colour(labels, seg["label"])[k:k + 2], 16) for k in (1, 3, 5)])
            mid = pts[(seg["start"] + seg["count"] // 2) % len(pts)]
            window = image[int(mid[1]) - 12:int(mid[1]) + 12, int(mid[0]) - 12:int(mid[0]) + 12].reshape(-1, 3)
            assert (np.abs(window.astype(int) - colour).max(axis=1) < 30).sum() > 20, seg["label"]
    # inside the panels (the centroid of each face, away from the grain line and the name) only the fill
    centroids = px[mesh.faces].mean(axis=1).astype(int)
    colours = image[centroids[:, 1], centroids[:, 0]].astype(int)
    fill = (np.abs(colours - np.array([244, 239, 230])).max(axis=1) < 8).mean()
    assert fill > 0.9


def test_an_unpainted_layout_leaves_no_guide_line_on_the_garment_edges(run, drawn):
    """Outlines and seams lie outside the panels and apply() pads the texture: the garment's boundary
    vertices see the panel fill, not the black outline or a seam colour."""
    image, _ = drawn
    textured = texture.apply(run, image=image)
    mesh = run.garment
    faces = np.asarray(mesh.faces)
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = np.unique(unique[counts == 1])
    colours = sample(textured.texture, textured.texcoords["garment"][boundary])
    assert np.abs(colours - np.array([244, 239, 230])).max() < 12


# --- painting ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def square(run, drawn, tmp_path_factory):
    """A red 16 cm square painted in the middle of the front panel, applied and written; the GLB reloaded."""
    import trimesh

    image, sidecar = drawn
    ppc = sidecar["px_per_cm"]
    mesh = run.garment
    front = mesh.panel_side > 0
    centre = canvas_px(sidecar, mesh.panel_uv[front].astype(np.float64), mesh.panel_side[front]).mean(axis=0)
    x0, y0 = np.round(centre - 8 * ppc).astype(int)
    x1, y1 = np.round(centre + 8 * ppc).astype(int)
    painted = image.copy()
    painted[y0:y1, x0:x1] = RED
    out = texture.write_textured(texture.apply(run, image=painted), tmp_path_factory.mktemp("tex") / "out")
    scene = trimesh.load(out / "garment.glb", force="scene")
    return (x0, y0, x1, y1), sidecar, out, scene


def test_textured_glb_loads_back_with_its_texture_and_uvs(run, square):
    from PIL import Image

    (_, _, _, _), sidecar, out, scene = square
    assert sorted(p.name for p in out.iterdir()) == ["garment.glb", "garment.obj", "garment_rest.obj",
                                                    "texture.json", "texture.mtl", "texture.png"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no partial folder left
    assert sorted(scene.geometry) == ["body", "garment"]
    garment = scene.geometry["garment"]
    mesh = run.garment
    expected = canvas_px(sidecar, mesh.panel_uv.astype(np.float64), mesh.panel_side)
    expected = np.stack([expected[:, 0] / sidecar["width_px"], 1 - expected[:, 1] / sidecar["height_px"]], axis=1)
    assert garment.vertices.shape == (len(mesh.panel_uv), 3) and len(garment.faces) == len(mesh.faces)
    np.testing.assert_allclose(garment.visual.uv, expected, atol=1e-5)
    np.testing.assert_allclose(garment.vertices, mesh.vertices[mesh.vertex_of_panel], atol=1e-6)
    glb_image = np.asarray(garment.visual.material.baseColorTexture.convert("RGB"))
    assert glb_image.shape == (sidecar["height_px"], sidecar["width_px"], 3)
    np.testing.assert_array_equal(glb_image, np.asarray(Image.open(out / "texture.png").convert("RGB")))
    # the OBJ: mtllib, one vt per panel vertex (the same UVs), faces v/vt as garment.obj's
    obj = (out / "garment.obj").read_text().splitlines()
    assert "mtllib texture.mtl" in obj and "usemtl texture" in obj
    vt = np.array([line.split()[1:] for line in obj if line.startswith("vt ")], np.float64)
    np.testing.assert_allclose(vt, expected, atol=1e-6)
    original = [line for line in (run.folder / "garment.obj").read_text().splitlines() if line.startswith("f ")]
    assert [line for line in obj if line.startswith("f ")] == original
    assert "map_Kd texture.png" in (out / "texture.mtl").read_text()
    assert json.loads((out / "texture.json").read_text())["canvas"]["width_px"] == sidecar["width_px"]


def test_a_square_painted_on_the_front_appears_there_and_nowhere_else(run, square):
    (x0, y0, x1, y1), sidecar, _, scene = square
    garment = scene.geometry["garment"]
    image = np.asarray(garment.visual.material.baseColorTexture.convert("RGB"))
    mesh = run.garment
    faces = np.asarray(mesh.faces)
    corners = canvas_px(sidecar, mesh.panel_uv.astype(np.float64), mesh.panel_side)[faces]  # (F, 3, 2)
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    front = mesh.panel_side[faces[:, 0]] > 0
    inside = front & (lo[:, 0] >= x0 + 2) & (hi[:, 0] <= x1 - 2) & (lo[:, 1] >= y0 + 2) & (hi[:, 1] <= y1 - 2)
    outside = ~front | (hi[:, 0] <= x0 - 2) | (lo[:, 0] >= x1 + 2) | (hi[:, 1] <= y0 - 2) | (lo[:, 1] >= y1 + 2)
    assert inside.sum() > 30 and (~front).sum() > 1000
    uv = garment.visual.uv[garment.faces]  # the reloaded mesh's own UVs, as a viewer samples them
    for st in (uv.mean(axis=1), uv[:, 0], uv[:, 1], uv[:, 2]):
        red = is_red(sample(image, st))
        assert red[inside].all()
        assert not red[outside].any()
    # in 3D the red faces lie on the front of the garment: their normals face the camera's way (+z)
    v = garment.vertices[garment.faces]
    normals = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert normals[inside, 2].sum() > 0.8 * np.linalg.norm(normals[inside], axis=1).sum()


def test_the_back_panel_is_painted_as_seen_from_behind(run, drawn):
    """On the canvas's back panel the left is the person's left (a painting reads right from behind);
    on the front panel the left is the person's right. Checked on the rest garment (facing +z)."""
    image, sidecar = drawn
    ppc = sidecar["px_per_cm"]
    painted = image.copy()
    rest = run.rest
    px = canvas_px(sidecar, rest.panel_uv.astype(np.float64), rest.panel_side)
    marks = {}
    for side, colour in ((1, (0, 200, 0)), (-1, (0, 0, 255))):
        own = px[rest.panel_side == side]
        x = own[:, 0].min() + 0.2 * np.ptp(own[:, 0])  # the left fifth of the panel on the canvas
        y = own[:, 1].mean()
        painted[int(y - 5 * ppc):int(y + 5 * ppc), int(x - 5 * ppc):int(x + 5 * ppc)] = colour
        marks[side] = np.array(colour)
    textured = texture.apply(run, image=painted)
    faces = np.asarray(rest.faces)
    colours = sample(textured.texture, textured.texcoords["garment_rest"][faces].mean(axis=1))
    centroids = rest.vertices[rest.vertex_of_panel[faces]].mean(axis=1)
    centre = rest.vertices.mean(axis=0)
    for side, colour in marks.items():
        hit = np.abs(colours - colour).max(axis=1) < 40
        assert hit.sum() > 10
        assert (rest.panel_side[faces[hit, 0]] == side).all()
        assert np.all(centroids[hit, 2] > centre[2]) if side > 0 else np.all(centroids[hit, 2] < centre[2])
        # front: the canvas's left is the person's right (-x); back, seen from behind: the person's left (+x)
        assert np.all(centroids[hit, 0] < centre[0]) if side > 0 else np.all(centroids[hit, 0] > centre[0])


def test_a_painting_at_another_resolution_with_the_layouts_aspect_is_resampled(run, drawn):
    import cv2

    image, sidecar = drawn
    painted = image.copy()
    painted[:, : sidecar["width_px"] // 2, 1] = 0  # magenta-ish over the front half
    full = texture.apply(run, image=painted, pad=False).texture
    for factor in (0.5, 2.0):
        size = (round(sidecar["width_px"] * factor), round(sidecar["height_px"] * factor))
        resized = cv2.resize(painted, size, interpolation=cv2.INTER_AREA if factor < 1 else cv2.INTER_NEAREST)
        again = texture.apply(run, image=resized, pad=False).texture
        assert again.shape == full.shape
        assert np.median(np.abs(again.astype(int) - full.astype(int))) <= 1


# --- tiles -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("tile_cm", [7.0, 12.5])
def test_one_tile_spans_tile_cm_of_the_rest_garment(run, tile_cm):
    """The tile's period, read off the texture, against the rest garment's 3D edge lengths."""
    tile = np.full((40, 40, 3), 255, np.uint8)
    tile[:, :3] = RED  # a red line along the tile's left edge and its top edge
    tile[:3, :] = RED
    textured = texture.apply(run, tile=tile, tile_cm=tile_cm)
    tex = textured.texture
    canvas = textured.canvas
    periods = []
    half = int(0.5 * tile_cm * canvas.px_per_cm)  # half a tile off the lines that cross the panel origin
    for axis in (0, 1):  # along a row through the front panel (x), along a column (y)
        if axis == 0:
            line = tex[int(canvas.origins_px[0, 1]) + half, : int(canvas.split_px)]
        else:
            line = tex[:, int(canvas.origins_px[0, 0]) + half]
        red = is_red(line.astype(int))
        starts = np.flatnonzero(red[1:] & ~red[:-1]) + 1
        assert len(starts) >= 3
        periods.append(float(np.median(np.diff(starts))))
    # the period in texture coordinates, then the rest garment's edges measured in periods
    period_st = np.array([periods[0] / canvas.width, periods[1] / canvas.height])
    rest = run.rest
    st = textured.texcoords["garment_rest"].astype(np.float64)
    faces = np.asarray(rest.faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    in_periods = np.linalg.norm((st[e[:, 0]] - st[e[:, 1]]) / period_st, axis=1)
    length_cm = 100 * np.linalg.norm(rest.vertices[rest.vertex_of_panel[e[:, 0]]]
                                     - rest.vertices[rest.vertex_of_panel[e[:, 1]]], axis=1)
    ok = in_periods > 1e-6
    assert np.median(length_cm[ok] / in_periods[ok]) == pytest.approx(tile_cm, rel=0.03)


def test_a_tile_under_a_few_pixels_is_refused(run):
    with pytest.raises(ConfigError, match="tile_cm=0.1 covers under"):
        texture.apply(run, tile=np.zeros((8, 8, 3), np.uint8), tile_cm=0.1)


# --- bad input ---------------------------------------------------------------------------------------------


def test_library_refuses_bad_input_in_one_line(run, run_dir, tmp_path):
    with pytest.raises(InputError) as info:
        texture.apply(run, image=np.zeros((100, 100, 3), np.uint8))
    c = texture.canvas_for(run)
    expected = f"is 100 x 100 pixels (aspect 1.000) but this run's layout is {c.width} x {c.height} pixels"
    assert expected in str(info.value)
    assert "\n" not in str(info.value)
    for bad in (0, -2.0, float("nan")):
        with pytest.raises(ConfigError, match="must be > 0"):
            texture.apply(run, tile=np.zeros((8, 8, 3), np.uint8), tile_cm=bad)
    with pytest.raises(ConfigError, match="one of them"):
        texture.apply(run, image=np.zeros((8, 8, 3), np.uint8), tile=np.zeros((8, 8, 3), np.uint8))
    sidecar = texture.canvas_for(run).to_json()
    sidecar["width_px"] += 40
    with pytest.raises(InputError, match="was not made for the run"):
        texture.apply(run, image=np.zeros((c.height, c.width, 3), np.uint8), layout=sidecar)
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(run_dir / "garment.obj", old)
    pattern = json.loads((run_dir / "pattern.json").read_text())
    del pattern["scale_m_per_uv"]
    (old / "pattern.json").write_text(json.dumps(pattern))
    with pytest.raises(InputError, match="has no 'scale_m_per_uv'.*rerun dmap-reconstruct"):
        texture.load_run(old)
    (old / "garment.obj").write_text("\n".join(line for line in (run_dir / "garment.obj").read_text().splitlines()
                                               if not line.startswith("vt")).replace("/", "//") + "\n")
    (old / "pattern.json").write_text((run_dir / "pattern.json").read_text())
    with pytest.raises(InputError, match="without texture coordinates|no texture coordinates"):
        texture.load_run(old)


@pytest.fixture
def broken(run_dir, tmp_path):
    """Inputs for the bad-input cases: a run folder without garment.obj, one without pattern.json,
    an image of another aspect and a file that is no image."""
    from PIL import Image

    no_obj, no_pattern = tmp_path / "no_obj", tmp_path / "no_pattern"
    for folder, missing in ((no_obj, "garment.obj"), (no_pattern, "pattern.json")):
        shutil.copytree(run_dir, folder)
        (folder / missing).unlink()
    Image.fromarray(np.zeros((300, 300, 3), np.uint8)).save(tmp_path / "square.png")
    (tmp_path / "notes.png").write_text("not an image")
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(tmp_path / "tile.png")
    return tmp_path


@pytest.mark.parametrize("args,needle,code", [
    ("apply run={run} image={tmp}/square.png", "is 300 x 300 pixels (aspect 1.000) but this run's layout is", 1),
    ("apply run={run} image={tmp}/notes.png", "cannot read image=", 1),
    ("apply run={run} image={tmp}/nothing.png", "does not exist", 1),
    ("apply run={tmp}/no_obj image={tmp}/square.png", "has no garment.obj; run dmap-reconstruct", 1),
    ("layout run={tmp}/no_pattern", "has no pattern.json; run dmap-reconstruct", 1),
    ("apply run={run} tile={tmp}/tile.png tile_cm=0", "tile_cm=0 must be > 0", 2),
    ("apply run={run} tile={tmp}/tile.png tile_cm=-5", "tile_cm=-5 must be > 0", 2),
    ("apply run={run} tile={tmp}/tile.png image={tmp}/square.png", "one of them", 2),
    ("apply run={run}", "one of them", 2),
    ("paint run={run}", "unknown command 'paint'", 2),
    ("layout run={run} canvas.px_per_cm=0", "canvas.px_per_cm=0.0 must be > 0", 2),
    ("layout run={run} canvas.back_view=inside", "expected one of [outside, as_pattern]", 2),
])
def test_cli_bad_input_is_one_line_and_writes_nothing(run_dir, broken, capsys, args, needle, code):
    from dmap.cli.texture import main

    out = broken / "out"
    argv = args.format(run=run_dir, tmp=broken).split()
    argv += [f"out_dir={out}"] if argv[0] == "apply" else [f"out={out / 'layout.png'}"]
    before = sorted(p.name for p in run_dir.iterdir())
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert info.value.code == code, err
    assert err.count("\n") == 0 and needle in err, err
    assert not out.exists() and not [p for p in broken.iterdir() if p.name.startswith(".")]
    assert sorted(p.name for p in run_dir.iterdir()) == before


def test_layout_never_overwrites_a_painting(run, tmp_path):
    png = tmp_path / "layout.png"
    texture.write_layout(texture.layout(run), png)
    png.write_bytes(b"my painting")
    with pytest.raises(ConfigError, match="exists"):
        texture.write_layout(texture.layout(run), png)
    assert png.read_bytes() == b"my painting"


def test_console_script_lays_out_and_applies(run_dir, tmp_path, cli_env):
    """dmap-texture layout, then apply of the layout (as painted) through the console script, and of a
    tile through main(): the files asked for and nothing else."""
    from PIL import Image

    from dmap.cli.texture import main

    layout = subprocess.run([script("dmap-texture"), "layout", f"run={run_dir}", f"out={tmp_path / 'l.png'}",
                             "canvas.px_per_cm=5"], env=cli_env, cwd=tmp_path, capture_output=True, text=True)
    assert layout.returncode == 0, layout.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l.json", "l.png"]
    sidecar = json.loads((tmp_path / "l.json").read_text())
    assert Image.open(tmp_path / "l.png").size == (sidecar["width_px"], sidecar["height_px"])
    assert sidecar["px_per_cm"] == 5.0
    out = subprocess.run([script("dmap-texture"), "apply", f"run={run_dir}", f"out_dir={tmp_path / 'painted'}",
                          f"image={tmp_path / 'l.png'}", f"layout={tmp_path / 'l.json'}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    Image.fromarray(np.zeros((32, 32, 3), np.uint8)).save(tmp_path / "tile.png")
    main(["apply", f"run={run_dir}", f"out_dir={tmp_path / 'tiled'}", f"tile={tmp_path / 'tile.png'}", "tile_cm=8",
          "body=false", "canvas.px_per_cm=4"])
    for name, px_per_cm, body in (("painted", 5.0, True), ("tiled", 4.0, False)):
        assert (tmp_path / name / "garment.glb").is_file() and (tmp_path / name / "texture.png").is_file()
        info = json.loads((tmp_path / name / "texture.json").read_text())
        assert info["body_in_glb"] is body and info["canvas"]["px_per_cm"] == px_per_cm
    assert info["source"]["tile_cm"] == 8.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["l.json", "l.png", "painted", "tile.png", "tiled"]


@pytest.mark.slow
def test_the_example_makes_the_pictures_of_the_docs(tmp_path):
    """examples/texture.py (about 15 s: two fixture reconstructions and their renders)."""
    import importlib.util

    path = Path(__file__).resolve().parents[2] / "examples" / "texture.py"
    spec = importlib.util.spec_from_file_location("texture_example", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    result = example.main(["--out", str(tmp_path)])
    for name in ("texture_layout.png", "texture_painted.png", "texture_tiled.png"):
        assert 0 < (tmp_path / name).stat().st_size < 150_000 and result["bytes"][name] < 150_000
