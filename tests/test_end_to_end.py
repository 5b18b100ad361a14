"""End to end: the main job on the shipped example and on the fixture, through the console script."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import script
from dmap.errors import NumericalError
from dmap.io import load_context, write_reconstruction
from dmap.registry import build_registry
from dmap.testing import oracle_pipeline
from dmap.types import GarmentEstimate, GarmentMeshData, PosedGarment

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"

PINNED_EXAMPLE_METRICS = {
    # the main command's result on the shipped example with the shipped weights (image models
    # mapping-v5 and the UV prior of disp-v4 run by onnxruntime, each image model averaged with its
    # prediction of the mirrored scene, the garment depths fused with the normals, DISP started from the skinned ISP garment and meshed on the 96 grid, then the body and
    # garment refiners), measured on the 2-core CPU machine with torch 2.13.0 and onnxruntime 1.32
    "chamfer_cm": 0.7392313088896905,
    "chamfer_points_cm": 1.0296970503368281,
    "iou": 0.994730370630599,
    "normal_consistency": 0.9276258006958924,
}


def test_main_job_reconstructs_the_shipped_example(tmp_path, cli_env):
    out = tmp_path / "example"
    run = subprocess.run([script("dmap-reconstruct"), f"output_dir={out}", f"hydra.run.dir={tmp_path / 'run'}"],
                         env=cli_env, cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    names = sorted(p.name for p in out.iterdir())
    assert names == ["body.json", "body.ply", "config.yaml", "garment.glb", "garment.obj", "garment_rest.obj", "maps.npz",
                     "pattern.json", "pattern.svg", "summary.json", "summary.png"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["category"] == "skirt"
    # front normals and body from the sample, back normals and mapping from the shipped networks
    # (ONNX, exported into the cache on first use), the garment from the shipped DISP prior, refined
    # with the body (docs/results.md has the test split). The metrics are pinned: a change of a
    # result fails here.
    config = (out / "config.yaml").read_text()
    assert "name: disp" in config and config.count("name: onnx") == 2 and "denoiser: onnx" in config and "kind: skinned_rest" in config
    assert "name: anny_fit" in config and "name: displacement_field" in config
    assert summary["metrics"] == pytest.approx(PINNED_EXAMPLE_METRICS, abs=1e-5), summary["metrics"]
    obj = (out / "garment.obj").read_text().splitlines()
    assert sum(line.startswith("v ") for line in obj) == summary["num_vertices"]
    assert any(line.startswith("vt ") for line in obj) and any(line.startswith("f ") for line in obj)
    maps = np.load(out / "maps.npz")
    assert maps["partial_mask"].any() and maps["partial_uv"].shape[:2] == (2, 3)


@pytest.fixture(scope="module")
def registry():
    return build_registry(autoload=False)


@pytest.mark.parametrize("category", ["skirt", "trousers", "shirt", "open_shirt"])
def test_partial_uv_map_from_ground_truth_mapping(registry, category):
    """Back-projection of the true mapping fills most of the true panel mask, at the true positions."""
    run = load_context(FIXTURE / category / "000000.npz")
    result = oracle_pipeline(registry=registry).run(run)
    partial = result.observations.partial_uv
    gt_uv, gt_mask = run.ground_truth.uv_map(partial.resolution)
    observed = np.asarray(partial.mask)
    from scipy.ndimage import binary_dilation

    near = np.stack([binary_dilation(m) for m in gt_mask])  # pixels at a panel edge may land one cell out
    assert (observed & ~near).sum() <= 0.01 * observed.sum()  # observed cells lie on the pattern
    assert observed.sum() >= 0.5 * gt_mask.sum()  # front and back together see most of it
    both = observed & gt_mask
    err = np.linalg.norm(np.asarray(partial.positions) - gt_uv, axis=1)[both]
    assert np.median(err) < 0.01  # within a centimetre (a pixel is ~0.5-1 cm here)


def test_nan_during_refinement_fails_cleanly(registry, tmp_path):
    class NaNRefiner:  # a refiner whose optimisation diverged
        def refine(self, garment, observations, ctx):
            return GarmentEstimate(garment.rest, PosedGarment(_nan_mesh(garment.posed.mesh)))

    pipeline = oracle_pipeline(registry=registry)
    pipeline.stages["garment_refiner"] = NaNRefiner()
    with pytest.raises(NumericalError, match="NaN or infinite vertices"):
        pipeline.run(load_context(FIXTURE / "skirt" / "000000.npz"))


def _nan_mesh(m):
    # GarmentMeshData rejects NaN on construction, so bypass its check the way a buggy plugin might
    out = object.__new__(GarmentMeshData)
    for name in ("category", "panel_uv", "panel_side", "faces", "vertex_of_panel"):
        object.__setattr__(out, name, getattr(m, name))
    object.__setattr__(out, "vertices", np.full(np.asarray(m.vertices).shape, np.nan, np.float32))
    return out


def test_failed_write_leaves_nothing(registry, tmp_path, monkeypatch):
    result = oracle_pipeline(registry=registry).run(load_context(FIXTURE / "shirt" / "000000.npz"))
    import dmap.io as io

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(io.np, "savez_compressed", boom)
    with pytest.raises(OSError):
        write_reconstruction(result, tmp_path / "out")
    assert list(tmp_path.iterdir()) == []
