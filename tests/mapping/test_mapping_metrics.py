"""The image-model metrics: the garment depth error split into each view's offset and the rest."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.mapping import conditions as C
from dmap.mapping import evaluate as E


def test_a_constant_depth_offset_is_all_offset_and_a_relief_error_none(monkeypatch):
    h = w = 8
    rng = np.random.default_rng(0)
    mask = np.zeros((2, h, w), bool)
    mask[:, 2:6, 2:6] = True
    depth = rng.uniform(-0.5, 0.5, (2, h, w)).astype(np.float32)  # encoded, as the view cache stores it
    view = {"mask": mask, "normals": np.zeros((2, 3, h, w), np.float32), "coords": np.zeros((2, 3, h, w), np.float32),
            "garment_depth": depth, "parts": np.zeros((2, h, w), np.int64),
            "body_depth": np.zeros((2, h, w), np.float32), "ref": np.zeros(2, np.float32)}
    metres = depth * np.float32(C.DEPTH_SCALE)
    relief = np.where(np.indices((h, w)).sum(0) % 2 == 0, 0.01, -0.01).astype(np.float32)  # +-1 cm, mean 0 on the mask
    cases = {"offset": (metres[0] + 0.02, metres[1] - 0.03), "relief": (metres[0] + relief, metres[1] + relief)}
    for name, (front, back) in cases.items():
        pred = {"coords_front": np.zeros((3, h, w), np.float32), "coords_back": np.zeros((3, h, w), np.float32),
                "depth_front": front, "depth_back": back}
        monkeypatch.setattr(E, "run_mirror_averaged", lambda *a, **k: None)
        monkeypatch.setattr(E.C, "decode_mapping", lambda *a, _p=pred: _p)
        out = E.evaluate_view(view, "skirt", None, object())
        if name == "offset":
            assert out["depth_error_cm"] == pytest.approx(2.5, abs=1e-3)
            assert out["depth_offset_cm"] == pytest.approx(2.5, abs=1e-3)
            assert out["depth_shape_error_cm"] == pytest.approx(0.0, abs=1e-3)
        else:
            assert out["depth_error_cm"] == pytest.approx(1.0, abs=1e-3)
            assert out["depth_offset_cm"] == pytest.approx(0.0, abs=1e-3)
            assert out["depth_shape_error_cm"] == pytest.approx(1.0, abs=1e-3)
