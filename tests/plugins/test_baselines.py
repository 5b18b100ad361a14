"""The nearest-fill completion baseline."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dmap.errors import InputError
from dmap.evaluate import score
from dmap.io import load_context
from dmap.pipeline import PipelineSettings
from dmap.registry import build_registry
from dmap.testing import oracle_pipeline
from dmap_plugins.baselines import nearest_fill

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"


def test_nearest_fill_keeps_observed_and_fills_mask():
    R = 8
    uv = np.full((2, 3, R, R), -1.0, np.float32)
    observed = np.zeros((2, R, R), bool)
    observed[0, 2, 2] = observed[0, 5, 5] = True
    uv[0, :, 2, 2] = (1, 2, 3)
    uv[0, :, 5, 5] = (4, 5, 6)
    panel = np.zeros((2, R, R), bool)
    panel[:, 1:7, 1:7] = True
    out = nearest_fill(uv, observed, panel)
    assert np.array_equal(out[0, :, 2, 2], [1, 2, 3]) and np.array_equal(out[0, :, 6, 6], [4, 5, 6])
    assert np.array_equal(out[1, :, 1, 1], [1, 2, 3])  # the unobserved back borrows from the front
    assert np.all(out[:, :, ~panel[0]] == -1)
    with pytest.raises(InputError, match="empty"):
        nearest_fill(uv, np.zeros_like(observed), panel)


@pytest.mark.parametrize("use_back_view", [True, False])
def test_nearest_fill_in_the_pipeline(use_back_view):
    pipeline = oracle_pipeline(PipelineSettings(use_back_view=use_back_view), build_registry(autoload=False),
                               garment_prior="nearest_fill")
    run = load_context(FIXTURE / "skirt" / "000000.npz")
    metrics = score(pipeline.run(run).garment.mesh, run.ground_truth)
    assert np.isfinite(list(metrics.values())).all()
    assert metrics["chamfer_cm"] < (1.5 if use_back_view else 6.0)
