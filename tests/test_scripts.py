"""The DISP figure, study and benchmark scripts run end to end on the fixture with a tiny bundle.

``examples/completion_figure.py`` and ``benchmarks/disp_prior.py`` are scripts, not modules of the
package: they are loaded from their files and their ``main(argv)`` is called. The bundle
(``tests/tiny_bundle.py``) is an ISP trained for a few dozen steps on the 4 fixture patterns and an
untrained UV prior at R = 16, so the numbers are finite but meaningless.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest
from tiny_bundle import build_tiny_bundle

REPO = Path(__file__).resolve().parents[1]
FIXTURE = REPO / "tests" / "fixtures" / "synth"
R = 16  # UV resolution of the tiny bundle
FAST = ["--iterations", "8", "--grid-resolution", "24", "--threads", "1", "--device", "cpu"]


def _load(relpath: str):
    path = REPO / relpath
    spec = importlib.util.spec_from_file_location(path.stem.replace("-", "_") + "_script", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return build_tiny_bundle(tmp_path_factory.mktemp("bundles") / "disp-tiny", tmp_path_factory.mktemp("work"), R)


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


def test_completion_figure(bundle, tmp_path):
    from PIL import Image

    script = _load("examples/completion_figure.py")
    out = tmp_path / "images" / "completion.png"
    payload = script.main(["--data", str(FIXTURE), "--weights", str(bundle), "--out", str(out),
                           "--split", "all", "--categories", "skirt", "trousers", "--steps", "2", *FAST])
    assert out.is_file()
    with Image.open(out) as img:
        assert img.width > 600 and img.height > 2 * 64
    saved = json.loads(out.with_suffix(".json").read_text())
    assert saved == json.loads(json.dumps(payload))
    assert [s["category"] for s in saved["samples"]] == ["skirt", "trousers"]
    for s in saved["samples"]:
        assert s["observed_cells"] > 0 and s["panel_cells"] > 0
        for key in ("nearest_fill", "disp"):
            assert _finite(s[key]["chamfer_cm"]) and s[key]["chamfer_cm"] > 0
            assert _finite(s[key]["vertex_error_mean_cm"])
    assert all(_finite(v) for v in saved["median_chamfer_cm"].values())


def test_disp_error_budget(bundle, tmp_path):
    script = _load("examples/disp_error_budget.py")
    out = tmp_path / "budget.json"
    summary = script.main(["--weights", str(bundle), "--data", str(FIXTURE), "--split", "all",
                           "--per-category", "1", "--json", str(out)])
    assert summary["n"] == 4 and json.loads(out.read_text())["n"] == 4
    assert 0 <= summary["median_panel_iou"] <= 1
    assert _finite(summary["median_true_uv_on_isp_mesh"]["chamfer_cm"])
    per = summary["per_category"]
    assert sum(m["n"] for m in per.values()) == 4
    assert all(0 <= m["true_uv_on_isp_mesh_iou"] <= 1 and 0 <= m["panel_iou"] <= 1 for m in per.values())
    errors = summary["median_prior_position_error_cm"]
    assert set(errors) == {"50", "200", "500", "800"} and all(_finite(v) and v >= 0 for v in errors.values())


def test_mesh_quality_study(bundle, tmp_path):
    script = _load("examples/mesh_quality.py")
    out = tmp_path / "quality.json"
    summary = script.main(["--data", str(FIXTURE), "--split", "all", "--per-category", "1",
                           "--categories", "skirt", "shirt", "--json", str(out), "--",
                           "garment_prior=disp", f"garment_prior.weights={bundle}", "garment_prior.latent_fit.iterations=8",
                           "garment_prior.grid_resolution=24", "garment_prior.sampler.num_steps=2", "garment_prior.threads=1",
                           f"pipeline.uv_resolution={R}", "body_refiner=none", "garment_refiner=none"])
    assert json.loads(out.read_text())["split"] == "all"
    assert set(summary["per_category"]) == {"skirt", "shirt"}
    for row in summary["samples"]:
        truth, rec = row["truth"], row["reconstruction"]
        # The synthetic garments are clean meshes: one piece, manifold, consistently wound.
        assert truth["components"] == 1 and truth["nonmanifold_edges"] == 0 and truth["misoriented_edges"] == 0
        assert truth["sliver_faces"] == 0 and truth["min_angle_deg"] > 5
        assert rec["faces"] > 0 and rec["components"] >= 1
        # the ISP meshing drops collapsed triangles: slivers may remain, degenerate faces may not
        assert rec["degenerate_faces"] == 0 and rec["min_angle_deg"] > 0, rec
        assert (rec["sliver_faces"] > 0) == (rec["min_angle_deg"] < 5.0) and rec["min_angle_deg"] <= rec["min_angle_p1_deg"]


def test_uv_cell_rule_study(tmp_path):
    """The linear cell rule reads the fixture garments' true maps more closely than the mean."""
    script = _load("examples/uv_cell_rule.py")
    out = tmp_path / "rule.json"
    summary = script.main(["--data", str(FIXTURE), "--split", "all", "--per-category", "1",
                           "--resolution", "32", "--sigmas", "0.35", "--json", str(out)])
    assert set(summary) == {"mean", "linear 0.35"} and len(json.loads(out.read_text())["samples"]) == 8
    for category, mean in summary["mean"].items():
        linear = summary["linear 0.35"][category]
        assert linear["error_p50_cm"] < 0.7 * mean["error_p50_cm"], category
        assert 0.5 < linear["iou"] <= 1 and 0.5 < mean["iou"] <= 1


def test_disp_prior_benchmark(bundle, tmp_path, capsys):
    script = _load("benchmarks/disp_prior.py")
    out = tmp_path / "bench.md"
    table = script.main(["--data", str(FIXTURE), "--weights", str(bundle), "--split", "all",
                         "--per-category", "1", "--categories", "shirt", "--ddim-steps", "2", "3",
                         "--full", "--ddpm-steps", "2", "--fit-iterations", "4", "8",
                         "--out", str(out), "--json", str(tmp_path / "bench.json"), *FAST])
    assert table in capsys.readouterr().out
    assert out.read_text() == table
    lines = table.splitlines()
    assert any(line.startswith("Machine:") and "torch" in line and "threads" in line for line in lines)
    rows = [line for line in lines if line.startswith("| ") and not line.startswith("| setting")]
    settings = [r.split("|")[1].strip() for r in rows]
    assert settings == ["DDPM 2, exact", "DDPM 2, Jacobian-free", "DDIM 2, exact", "DDIM 2, Jacobian-free",
                        "DDIM 3, exact", "DDIM 3, Jacobian-free", "latent fit 4 it.", "latent fit 8 it."]
    data = json.loads((tmp_path / "bench.json").read_text())
    for row in data["rows"]:
        assert _finite(row["seconds"]) and row["seconds"] > 0
        if row["kind"] == "sampler":
            for key in ("chamfer_cm", "iou", "normal_consistency"):
                assert _finite(row[key])
            assert 0 <= row["iou"] <= 1
        assert _finite(row["panel_iou"])


@pytest.mark.parametrize("relpath", ["examples/completion_figure.py", "benchmarks/disp_prior.py"])
def test_missing_bundle_is_a_one_line_error(relpath, tmp_path):
    from dmap.errors import ModelFileError

    script = _load(relpath)
    argv = ["--data", str(FIXTURE), "--weights", str(tmp_path / "nowhere"), "--split", "all", "--device", "cpu"]
    if relpath.startswith("examples"):
        argv += ["--out", str(tmp_path / "x.png")]
    with pytest.raises(ModelFileError, match="no DISP weights at") as e:
        script.main(argv)
    assert "\n" not in str(e.value)
    assert not (tmp_path / "x.png").exists()


def test_parse_settings_types_values_and_rejects_unknown_keys():
    from dmap.errors import ConfigError
    from dmap.evaluate import parse_settings
    from dmap_plugins.disp import DISPConfig

    got = parse_settings(DISPConfig, ["start.kind=nearest_fill", "start.strength=0.25", "keep_observed=true",
                                      "sampler.num_steps=7"])
    assert got == {"start": {"kind": "nearest_fill", "strength": 0.25}, "keep_observed": True,
                   "sampler": {"num_steps": 7}}
    for bad, needle in (("nope=1", "KEY one of"), ("sampler.num_steps=many", "takes a int"),
                        ("keep_observed=maybe", "bool"), ("steps", "KEY=VALUE"), ("start.kind=xx", "Start")):
        with pytest.raises(ConfigError, match=needle):
            parse_settings(DISPConfig, [bad])


def test_make_results_keeps_the_tables_it_does_not_rerun():
    script = _load("examples/make_results.py")
    text = ("# Results\n\nheader\n\n### Row A\n\n| a |\n\n`cmd a`\n\n### Row B\n\n| b |\n\n`cmd b`\n\n"
            f"{script.NOTES_HEADING}\n\n- ### not a table\n")
    kept = script.previous_sections(text)
    assert list(kept) == ["Row A", "Row B"]
    assert kept["Row A"] == "### Row A\n\n| a |\n\n`cmd a`\n"
    assert kept["Row B"] == "### Row B\n\n| b |\n\n`cmd b`\n"
    assert script.previous_sections("") == {}
    # the script's own sections after the last row (shared garments, spread, image models) are not
    # the row's: kept with it they would be written twice
    generated = text.replace(f"{script.NOTES_HEADING}", "## Shared garments\n\n| s |\n\n### Image models\n\n| i |\n\n"
                             f"{script.NOTES_HEADING}")
    assert script.previous_sections(generated)["Row B"] == kept["Row B"]
    titles = [title for title, _ in script.CONFIGS]
    assert len(set(titles)) == len(titles)  # --only and the kept tables are keyed by title
    rows = dict(script.CONFIGS)
    for derived, source in script.PRIOR_OF.items():  # read from the source's runs before refinement
        assert rows[derived] == ["experiment=no_refine"] and source in rows and "body_refiner=none" not in rows[source]


def test_make_results_marks_a_kept_learned_table_that_this_run_did_not_measure(tmp_path):
    script = _load("examples/make_results.py")
    table = "### Learned mapping: row\n\n| a |"
    missing = [tmp_path / "skirt"]
    marked = script.mark_kept(table, "Learned mapping: row", missing)
    assert marked.endswith(script.KEPT_NOTE)
    assert script.mark_kept(marked, "Learned mapping: row", missing) == marked  # once, however often kept
    missing[0].mkdir()
    (missing[0] / "results.json").write_text("{}")
    assert script.mark_kept(marked, "Learned mapping: row", missing) == table  # measured: the note goes
    assert script.mark_kept("### GT row\n\n| g |", "GT row", [tmp_path / "none"]) == "### GT row\n\n| g |"
    (missing[0] / "results.json").write_text('{"run_key": "old"}')  # measured, but by another default
    assert script.mark_kept(marked, "Learned mapping: row", missing, "new") == marked
    assert script.mark_kept(marked, "Learned mapping: row", missing, "old") == table
    earlier = table + "\n\n" + script._OLD_KEPT_NOTES[0]
    assert script.mark_kept(earlier, "Learned mapping: row", missing, "new") == marked  # one note, today's wording


def test_make_results_keys_a_row_by_its_composed_settings(tmp_path):
    """A changed default changes a row's run key (so a finished folder of the old default is run
    again), where the folder name, which hashes the overrides and the bundles, stays."""
    import argparse

    script = _load("examples/make_results.py")
    args = argparse.Namespace(data=str(tmp_path))
    learned = script.current_key(["experiment=no_refine"], args)
    assert learned == script.current_key(["experiment=no_refine"], args)
    assert learned != script.current_key(["experiment=no_refine", "mapping_model.inference.mirror_average=false"], args)
    oracle = ["back_normal_model=oracle", "mapping_model=oracle"]
    assert script.current_key(oracle, args) != learned
    folder = tmp_path / "row" / "skirt"
    folder.mkdir(parents=True)
    (folder / "results.json").write_text('{"run_key": "0123456789abcdef"}')
    kept = script.set_aside(folder, script.stored_key(folder))
    assert not folder.exists() and kept.name == "skirt.0123456789ab" and (kept / "results.json").is_file()


def test_make_results_runs_the_costly_rows_on_fewer_garments_and_pairs_them(tmp_path):
    import argparse
    import json

    script = _load("examples/make_results.py")
    paper = next(t for t in script.FEW_SAMPLES)
    whole = script.LEARNED_ROWS[0][0]
    assert paper in dict(script.CONFIGS)
    args = argparse.Namespace(per_category=5)
    assert script.samples_per_category(whole, args) == 0
    assert script.samples_per_category(paper, args) == script.FEW_SAMPLES[paper] <= 5
    assert script.samples_per_category(script.LEARNED_ROWS[4][0], args) == 5
    assert script.samples_per_category(paper, argparse.Namespace(per_category=1)) == 1

    def folder(name: str, records: list[tuple[int, float, float]]) -> list:
        f = tmp_path / name
        f.mkdir()
        samples = [{"category": "skirt", "index": i, "seconds": sec, "chamfer_cm": cd, "chamfer_points_cm": cd,
                    "iou": 0.9, "normal_consistency": 0.8} for i, cd, sec in records]
        (f / "results.json").write_text(json.dumps({"samples": samples}))
        return [f]

    table = script.shared_garments_section(
        [(whole, folder("whole", [(0, 1.0, 10.0), (1, 2.0, 20.0), (2, 3.0, 30.0)])),
         (paper, folder("paper", [(1, 1.5, 200.0), (2, 4.0, 300.0)]))], "the pair")
    assert "## the pair" in table and "The 2 garments" in table
    whole_line, paper_line = [line for line in table.splitlines() if line.startswith("| ") and "CD" not in line]
    assert "2.500 (2.500)" in whole_line and whole_line.endswith("| - | 25.0 |")  # only the shared garments
    assert "2.750 (2.750)" in paper_line and paper_line.endswith("| 1/2 | 250.0 |")


def test_mapping_error_budget_swaps_in_the_truth_only_where_both_masks_hold():
    from dmap.types import MappingOutput

    script = _load("examples/mapping_error_budget.py")
    h = w = 4

    def output(value: float, mask) -> MappingOutput:
        return MappingOutput(np.full((3, h, w), value, np.float32), np.full((3, h, w), value, np.float32),
                             np.full((h, w), value, np.float32), np.full((h, w), value, np.float32),
                             mask.copy(), mask.copy())

    learned_mask = np.zeros((h, w), bool)
    learned_mask[:, :3] = True
    true_mask = np.zeros((h, w), bool)
    true_mask[:, 1:] = True

    class Stage:
        def __init__(self, out):
            self.out = out

        def predict(self, normals, body, category, ctx):
            return self.out

    learned, truth = Stage(output(1.0, learned_mask)), Stage(output(2.0, true_mask))
    both = learned_mask & true_mask
    coords = script.MixedMapping(learned, truth, coords=True, depth=False).predict(None, None, "skirt", None)
    assert (coords.coords_front[:, both] == 2).all() and (coords.coords_front[:, ~both] == 1).all()
    assert (coords.depth_back == 1).all() and (coords.mask_front == learned_mask).all()
    depth = script.MixedMapping(learned, truth, coords=False, depth=True).predict(None, None, "skirt", None)
    assert (depth.depth_back[both] == 2).all() and (depth.depth_back[~both] == 1).all() and (depth.coords_back == 1).all()
    assert script.MixedMapping(learned, truth, False, False).predict(None, None, "skirt", None) is learned.out
    rows = [{"category": "skirt", "index": 0, "mode": m, "chamfer_cm": float(i), "chamfer_points_cm": 1.0,
             "iou": 0.9, "normal_consistency": 0.8} for i, m in enumerate(script.MODES)]
    table = script.summary(rows)
    assert table["all"]["true D^g"]["chamfer_cm"] == 2.0 and table["skirt"]["learned"]["n"] == 1
    assert "| skirt | true C | 1 |" in script.markdown(table)


def test_compare_runs_counts_wins_per_metric_and_prints_both_means(tmp_path, capsys):
    script = _load("examples/compare_runs.py")

    def run(name: str, cds: list[float], nc: float, prior: bool = False) -> Path:
        folder = tmp_path / name / ("prior" if prior else "")
        folder.mkdir(parents=True, exist_ok=True)
        samples = [{"category": "skirt", "index": i, "chamfer_cm": cd, "chamfer_points_cm": cd + 0.2,
                    "iou": 0.9, "normal_consistency": nc} for i, cd in enumerate(cds)]
        (folder / "results.json").write_text(json.dumps({"samples": samples}))
        return tmp_path / name

    a = run("a", [1.0, 2.0, 3.0], 0.9)
    run("a", [4.0, 4.0, 4.0], 0.5, prior=True)
    b = run("b", [2.0, 1.0, 4.0], 0.8)
    assert script.main([str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "skirt: CD lower in A 2/3, CD pts lower 2/3, IoU higher 0/3, NC higher 3/3" in out
    assert "IoU fine" not in out  # neither run has it
    assert "CD 2.0000 (2.0000) / 2.3333 (2.0000)" in out
    script.main([str(a), str(b), "--a-prior"])  # A's garments before refinement: worse on every CD
    assert "CD lower in A 0/3" in capsys.readouterr().out
