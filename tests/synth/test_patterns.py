"""Tests of dmap.synth.patterns (parametric sewing patterns) and dmap.synth.sewing (sewn meshes)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest
import trimesh

from dmap.synth import patterns as P
from dmap.synth.sewing import GarmentMesh, flat_rest_vertices, resample_polyline, triangulate_pattern

SEEDS = (0, 1, 2)
EXPECTED_LOOPS = {"skirt": 2, "trousers": 3, "shirt": 4, "open_shirt": 3}
CASES = [(c, s) for c in P.CATEGORIES for s in (None, *SEEDS)]  # None: default parameters


@functools.lru_cache(maxsize=None)
def pattern_of(category: str, seed: int | None) -> P.Pattern:
    if seed is None:
        return P.make_pattern(category)
    return P.sample_pattern(category, np.random.default_rng(seed))


@functools.lru_cache(maxsize=None)
def mesh_of(category: str, seed: int | None) -> GarmentMesh:
    return triangulate_pattern(pattern_of(category, seed))


def segments_cross(poly: np.ndarray) -> bool:
    """Whether any two non-adjacent edges of the closed polygon ``poly (N, 2)`` intersect (touching
    included): an independent brute-force check of simplicity."""
    a, b = poly, np.roll(poly, -1, axis=0)
    n = len(poly)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))
    i, j = i[keep], j[keep]

    def orient(p, q, r):
        return np.sign((q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0]))

    def on_segment(p, q, r):  # r on segment pq, given collinear
        return ((np.minimum(p[:, 0], q[:, 0]) <= r[:, 0]) & (r[:, 0] <= np.maximum(p[:, 0], q[:, 0]))
                & (np.minimum(p[:, 1], q[:, 1]) <= r[:, 1]) & (r[:, 1] <= np.maximum(p[:, 1], q[:, 1])))

    p1, q1, p2, q2 = a[i], b[i], a[j], b[j]
    o1, o2, o3, o4 = orient(p1, q1, p2), orient(p1, q1, q2), orient(p2, q2, p1), orient(p2, q2, q1)
    proper = (o1 != o2) & (o3 != o4) & (o1 != 0) & (o2 != 0) & (o3 != 0) & (o4 != 0)
    touch = (((o1 == 0) & on_segment(p1, q1, p2)) | ((o2 == 0) & on_segment(p1, q1, q2))
             | ((o3 == 0) & on_segment(p2, q2, p1)) | ((o4 == 0) & on_segment(p2, q2, q1)))
    return bool(np.any(proper | touch))


def test_segments_cross_detects_a_bow_tie():
    assert segments_cross(np.array([[0, 0], [1, 1], [1, 0], [0, 1]], dtype=float))
    assert not segments_cross(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float))


# ---- patterns ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("category,seed", CASES)
def test_outlines_closed_simple_ccw_inside_uv_square(category, seed):
    pat = pattern_of(category, seed)
    assert pat.category == category and len(pat.front) >= 1 and len(pat.back) == 1
    assert len(pat.front) == (2 if category == "open_shirt" else 1)
    for outlines in pat.panels:
        labels = [s.label for o in outlines for s in o.segments]
        assert len(labels) == len(set(labels))
        for o in outlines:
            for s0, s1 in zip(o.segments, o.segments[1:] + o.segments[:1]):
                np.testing.assert_allclose(s0.points[-1], s1.points[0], atol=1e-12)
            pts = o.points()
            assert o.signed_area() > 0
            assert np.all(np.abs(pts) < 1.0)
            assert not segments_cross(pts)
            # densely resampled, as the mesher sees it
            dense = np.concatenate([resample_polyline(s.points, 40)[:-1] for s in o.segments])
            assert not segments_cross(dense)


@pytest.mark.parametrize("category,seed", CASES)
def test_partner_seams_have_equal_length(category, seed):
    pat = pattern_of(category, seed)
    front, back = pat.segments(0), pat.segments(1)
    seams = pat.seam_labels()
    assert seams and set(seams) == {k for k in back if k.startswith(P.SEAM_PREFIX)}
    for label in seams:
        lf, lb = front[label].length(), back[label].length()
        assert lf == pytest.approx(lb, rel=1e-9)
        rf, rb = resample_polyline(front[label].points, 50), resample_polyline(back[label].points, 50)
        len_f = np.linalg.norm(np.diff(rf, axis=0), axis=1).sum()
        len_b = np.linalg.norm(np.diff(rb, axis=0), axis=1).sum()
        assert len_f == pytest.approx(len_b, rel=1e-6)


def test_expected_seams_per_category():
    assert set(pattern_of("skirt", None).seam_labels()) == {"seam_side_left", "seam_side_right"}
    assert set(pattern_of("trousers", None).seam_labels()) == {
        "seam_side_left", "seam_side_right", "seam_inseam_left", "seam_inseam_right"}
    sleeved = {"seam_side_left", "seam_side_right", "seam_shoulder_left", "seam_shoulder_right",
               "seam_sleeve_left", "seam_sleeve_right"}
    assert set(pattern_of("shirt", None).seam_labels()) == sleeved
    sleeveless = P.make_pattern("shirt", dataclasses.replace(P.ShirtParams(), sleeve_length=0.0))
    assert set(sleeveless.seam_labels()) == sleeved - {"seam_sleeve_left", "seam_sleeve_right"}
    assert "armhole_left" in sleeveless.segments(0)
    front = pattern_of("open_shirt", None).segments(0)
    assert {"opening_left", "opening_right", "neckline_left", "hem_right"} <= set(front)


def test_sampling_is_deterministic_and_varied():
    a = P.sample_params("trousers", np.random.default_rng(7))
    b = P.sample_params("trousers", np.random.default_rng(7))
    assert a == b
    lengths = {round(P.sample_params("skirt", np.random.default_rng(s)).length, 6) for s in range(6)}
    assert len(lengths) == 6


@pytest.mark.parametrize("body", [P.BodyMeasurements(),
                                  P.BodyMeasurements(waist_circumference=1.0, hip_circumference=1.15,
                                                     chest_circumference=1.12, thigh_circumference=0.64,
                                                     shoulder_width=0.44)])
def test_sampled_sizes_fit_the_body(body):
    rng = np.random.default_rng(3)
    for _ in range(3):
        s = P.sample_params("skirt", rng, body)
        assert s.waist_circumference > body.waist_circumference
        assert s.hip_circumference > body.hip_circumference
        t = P.sample_params("trousers", rng, body)
        assert t.waist_circumference > body.waist_circumference
        assert t.hip_circumference > body.hip_circumference
        assert t.hip_circumference / 4 > body.thigh_circumference / 2  # one leg's width per panel
        assert t.knee_width > body.knee_circumference / 2
        for cat in ("shirt", "open_shirt"):
            sh = P.sample_params(cat, rng, body)
            assert sh.chest_circumference > body.chest_circumference
            assert sh.hem_circumference > body.waist_circumference


def test_json_round_trip():
    for category in P.CATEGORIES:
        pat = pattern_of(category, 1)
        back = P.Pattern.from_json(pat.to_json())
        assert back.category == pat.category and back.params == pat.params
        for o1, o2 in zip([o for ps in pat.panels for o in ps], [o for ps in back.panels for o in ps]):
            assert [s.label for s in o1.segments] == [s.label for s in o2.segments]
            for s1, s2 in zip(o1.segments, o2.segments):
                np.testing.assert_array_equal(s1.points, s2.points)
        m1, m2 = mesh_of(category, 1), triangulate_pattern(back)
        np.testing.assert_array_equal(m1.faces, m2.faces)
        np.testing.assert_array_equal(m1.vertex_of_panel, m2.vertex_of_panel)


def test_svg_written(tmp_path):
    path = pattern_of("open_shirt", 0).to_svg(tmp_path / "p.svg")
    text = path.read_text()
    assert text.startswith("<svg") and "opening_left" in text and "seam_side_right" in text


# ---- parameter validation ---------------------------------------------------------------------------


def test_unknown_category_lists_known_ones():
    with pytest.raises(ValueError, match="unknown garment category 'dress'.*skirt, trousers, shirt, open_shirt"):
        P.make_pattern("dress")
    with pytest.raises(ValueError, match="skirt"):
        P.sample_params("dress", np.random.default_rng(0))


@pytest.mark.parametrize("cls,name,value", [
    (P.SkirtParams, "length", -0.5),
    (P.SkirtParams, "waist_circumference", 3.0),
    (P.TrousersParams, "rise", -0.1),
    (P.TrousersParams, "hem_width", 0.0),
    (P.ShirtParams, "sleeve_length", 0.02),
    (P.ShirtParams, "sleeve_angle_deg", 90.0),
    (P.OpenShirtParams, "opening_gap", -0.01),
    (P.OpenShirtParams, "length", float("nan")),
])
def test_out_of_range_parameter_is_named(cls, name, value):
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{name} = .*\[") as info:
        cls(**{name: value})
    assert "\n" not in str(info.value)


def test_inconsistent_parameters_are_rejected():
    with pytest.raises(ValueError, match="hip_circumference"):
        P.SkirtParams(waist_circumference=1.0, hip_circumference=0.9)
    with pytest.raises(ValueError, match="knee_width"):
        P.TrousersParams(hip_circumference=0.9, knee_width=0.3)
    with pytest.raises(ValueError, match="ShirtParams"):
        P.make_pattern("shirt", P.SkirtParams())
    with pytest.raises(ValueError, match="front_neck_depth"):
        P.make_pattern("shirt", {"front_neck_depth": 0.25, "length": 0.42})
    assert P.make_pattern("shirt", {"sleeve_length": 0.0}).params.has_sleeves is False


# ---- sewn meshes ------------------------------------------------------------------------------------


def edge_face_counts(faces: np.ndarray) -> np.ndarray:
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0, return_counts=True)[1]


@pytest.mark.parametrize("category,seed", CASES)
def test_sewn_mesh_is_a_consistent_manifold(category, seed):
    m = mesh_of(category, seed)
    P_ = m.num_panel_vertices
    assert m.panel_uv.shape == (P_, 2) and m.panel_uv.dtype == np.float32
    assert m.panel_side.dtype == np.int8 and set(np.unique(m.panel_side)) == {-1, 1}
    assert m.faces.dtype == np.int64 and m.faces.shape[1] == 3
    assert m.vertex_of_panel.shape == (P_,) and m.vertex_of_panel.dtype == np.int64
    assert m.vertex_of_panel.max() == m.num_vertices - 1 and len(np.unique(m.vertex_of_panel)) == m.num_vertices
    # every face in one panel, none collapsed by welding
    sides = m.panel_side[m.faces]
    assert np.all(sides == sides[:, :1])
    mf = m.mesh_faces
    assert np.all((mf[:, 0] != mf[:, 1]) & (mf[:, 1] != mf[:, 2]) & (mf[:, 2] != mf[:, 0]))
    counts = edge_face_counts(mf)
    assert counts.max() <= 2
    verts = flat_rest_vertices(m)
    tm = m.to_trimesh(verts)
    assert isinstance(tm, trimesh.Trimesh) and tm.is_winding_consistent
    # outward: front faces look to +z, back faces to -z (flat placement)
    nz = tm.face_normals[:, 2]
    assert np.mean(nz[m.face_side == 1]) > 0.5 and np.mean(nz[m.face_side == -1]) < -0.5
    loops = m.boundary_loops()
    assert len(loops) == EXPECTED_LOOPS[category]
    assert sum(len(lp) for lp in loops) == int((counts == 1).sum())
    assert 1000 < m.num_vertices < 9000


@pytest.mark.parametrize("category,seed", CASES)
def test_seams_weld_matching_points(category, seed):
    m = mesh_of(category, seed)
    for label in pattern_of(category, seed).seam_labels():
        f, b = m.panel_boundary_labels[f"front/{label}"], m.panel_boundary_labels[f"back/{label}"]
        assert len(f) == len(b) >= 3
        np.testing.assert_array_equal(m.vertex_of_panel[f], m.vertex_of_panel[b])
        # same seam geometry on both panels (the back is drawn as seen from the front)
        np.testing.assert_allclose(m.panel_uv[f], m.panel_uv[b], atol=1e-6)
        step = np.linalg.norm(np.diff(m.panel_uv[f].astype(np.float64), axis=0), axis=1) * m.scale
        assert step.max() <= 0.015 * 1.001
    # open edges are not welded to anything
    for key, idx in m.panel_boundary_labels.items():
        if not key.split("/", 1)[1].startswith(P.SEAM_PREFIX):
            inner = m.vertex_of_panel[idx[1:-1]]
            assert np.all(np.bincount(m.vertex_of_panel)[inner] == 1)


def test_rest_geometry_and_helpers():
    m = mesh_of("trousers", None)
    edges, lengths = m.rest_edge_lengths()
    assert edges.shape[1] == 2 and np.all(edges[:, 0] < edges[:, 1]) and lengths.shape == (len(edges),)
    assert 0.008 < float(np.median(lengths)) < 0.02
    areas = m.rest_face_areas()
    assert np.all(areas > 0) and areas.shape == (len(m.faces),)
    np.testing.assert_allclose(m.panel_positions_m, m.panel_uv * m.scale, rtol=1e-6)
    waist = m.boundary_vertices("waist")
    hems = m.boundary_vertices("hem")
    assert waist.size > 20 and hems.size > 20 and np.intersect1d(waist, hems).size == 0
    loops = {frozenset(lp.tolist()) for lp in m.boundary_loops()}
    assert frozenset(waist.tolist()) in loops
    rep = m.representative_panel_vertex()
    np.testing.assert_array_equal(m.vertex_of_panel[rep], np.arange(m.num_vertices))
    with pytest.raises(ValueError, match="edge_length"):
        triangulate_pattern(pattern_of("skirt", None), edge_length=-1.0)
    coarse = triangulate_pattern(pattern_of("skirt", None), edge_length=0.03)
    assert coarse.num_vertices < m.num_vertices and len(coarse.boundary_loops()) == 2
