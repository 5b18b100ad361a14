"""dmap-evaluate on a folder of test cases without sewing patterns (dmap.cases): the learned mapping
scores them, a broken case is counted as unreadable while the run goes on, and a case folder has no
training or validation split."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest

from conftest import script
from dmap.cases import case_from_sample
from dmap.io import load_context

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"
CHEAP = ["garment_prior=nearest_fill", "garment_prior.rest_from=isp", "body_refiner=none", "garment_refiner=none"]


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    root = tmp_path_factory.mktemp("cases")
    case_from_sample(load_context(FIXTURE / "skirt" / "000000.npz").ground_truth, root / "skirt_000000")
    broken = root / "broken"
    broken.mkdir()
    (broken / "case.json").write_text("{not json")
    return root


def test_dmap_evaluate_scores_a_case_folder_and_counts_a_broken_case(cases, tmp_path, cli_env):
    out = tmp_path / "eval"
    run = subprocess.run([script("dmap-evaluate"), f"data={cases}", "split=all", *CHEAP, f"output_dir={out}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    counts = json.loads((out / "results.json").read_text())["counts"]
    assert counts["chosen"] == 2 and counts["ok"] == 1 and counts["unreadable"] == 1, counts
    rows = {r["category"]: r for r in csv.DictReader((out / "samples.csv").open())}
    assert rows["skirt"]["status"] == "ok" and float(rows["skirt"]["iou"]) > 0.9
    assert rows["unknown"]["status"] == "unreadable" and "case.json" in rows["unknown"]["error"]


def test_a_case_folder_has_no_validation_split(cases, tmp_path, cli_env):
    run = subprocess.run([script("dmap-evaluate"), f"data={cases}", "split=val", *CHEAP, f"output_dir={tmp_path / 'e'}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    lines = run.stderr.strip().splitlines()
    assert run.returncode != 0 and len(lines) == 1 and "split=all" in lines[0], run.stderr[-1500:]
    assert not (tmp_path / "e").exists()
