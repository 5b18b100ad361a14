"""Tests of dmap.synth.drape: the wrapped start (fast) and one short simulation (slow)."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.synth.body import BodyModel, BodyShape, measurements
from dmap.synth.drape import DrapeSettings, drape, quality, wrap_garment, wrap_panels
from dmap.synth.motion import sample_motion
from dmap.synth.patterns import make_pattern, sample_params
from dmap.synth.sewing import triangulate_pattern


@pytest.fixture(scope="module")
def model() -> BodyModel:
    return BodyModel("low")


@pytest.fixture(scope="module")
def rest(model):
    return model.forward(BodyShape())


def _garment(category: str, body, seed: int = 0, edge: float = 0.03):
    rng = np.random.default_rng(seed)
    return triangulate_pattern(make_pattern(category, sample_params(category, rng, measurements(body))), edge)


def test_settings_material():
    s = DrapeSettings()
    mu, lam = s.lame
    assert mu == pytest.approx(23569, rel=1e-3) and lam == pytest.approx(44392, rel=1e-3)
    assert s.area_density == pytest.approx(0.2002, rel=1e-3)


@pytest.mark.parametrize("category", ["skirt", "trousers", "shirt", "open_shirt"])
def test_wrapped_start(rest, category):
    garment = _garment(category, rest)
    panels = wrap_panels(garment, rest)
    vop = garment.vertex_of_panel
    # seam points: the front and back panel vertices of one mesh vertex start (nearly) together
    order = np.argsort(vop, kind="stable")
    sorted_v = vop[order]
    same = sorted_v[1:] == sorted_v[:-1]
    gaps = np.linalg.norm(panels[order[1:]][same] - panels[order[:-1]][same], axis=1)
    assert gaps.size > 0 and float(np.percentile(gaps, 95)) < 0.01
    start = wrap_garment(garment, rest)
    assert start.shape == (garment.num_vertices, 3) and start.dtype == np.float32
    q = quality(start, garment, rest)
    assert q["inside_fraction"] == 0.0  # no vertex starts inside the body
    edges, lengths = garment.rest_edge_lengths()
    strain = np.linalg.norm(start[edges[:, 0]] - start[edges[:, 1]], axis=1) / lengths - 1
    assert abs(float(np.median(strain))) < 0.15  # close to the rest shape, seams closed


def test_wrapped_skirt_hangs_from_the_waist(rest):
    garment = _garment("skirt", rest)
    start = wrap_garment(garment, rest)
    waist = garment.boundary_vertices("waist")
    hem = garment.boundary_vertices("hem")
    m = measurements(rest)
    waist_h = m["waist_height"] if isinstance(m, dict) else m.waist_height
    assert abs(float(np.median(start[waist, 1])) - waist_h) < 0.03
    assert start[hem, 1].max() < start[waist, 1].min()


@pytest.mark.slow
def test_drape_skirt_on_a_walk(model):
    shape = BodyShape()
    body = model.forward(shape)
    garment = _garment("skirt", body, edge=0.025)
    motion = sample_motion(np.random.default_rng(1), "walk", 60)
    settings = DrapeSettings(settle_frames=30)
    result = drape(garment, model, shape, motion, 20, settings, np.random.default_rng(0))
    assert result.frames_simulated == 50
    assert result.vertices.shape == (garment.num_vertices, 3)
    assert np.isfinite(result.vertices).all()
    assert result.stats["inside_fraction"] < 0.01
    assert result.stats["waist_drop_m"] < 0.02  # the waistband stays up
    assert result.stats["stretch_mean"] < 0.05
