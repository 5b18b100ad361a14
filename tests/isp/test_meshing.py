"""Tests of the outline meshing of dmap.isp.meshing: contours, labels, sewing, the ISP path, settings."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from dmap.isp.meshing import (outline_mesh, rest_garment_from_latent, smooth_labels,
                              zero_level_contours)
from dmap.isp.sdf import PanelShape, grid_nodes, polygon_sdf_and_label
from dmap.physics import mesh_quality

WEIGHTS = Path(__file__).resolve().parents[2] / "plugins" / "assets" / "weights" / "disp-v4" / "isp.safetensors"
FREE, HEM, WAIST, SEAM_RIGHT, SEAM_LEFT = 0, 1, 2, 3, 4
SEAMS = (SEAM_RIGHT, SEAM_LEFT)


def trapezoid(top: float, hem: float = -0.7, top_half: float = 0.35, hem_half: float = 0.6) -> PanelShape:
    """CCW trapezoid; edges: hem (bottom), seam_right (u > 0), waist (top), seam_left."""
    poly = np.array([[-hem_half, hem], [hem_half, hem], [top_half, top], [-top_half, top]])
    return PanelShape((poly,), (np.array([HEM, SEAM_RIGHT, WAIST, SEAM_LEFT]),))


def analytic(panels: list[PanelShape], g: int):
    """The node SDF ``(2, G+1, G+1)`` of two analytic panels and their label function."""
    nodes = grid_nodes(g).reshape(-1, 2)
    sdf = np.stack([polygon_sdf_and_label(nodes, p)[0].reshape(g + 1, g + 1) for p in panels])

    def label_of(uv: np.ndarray, p: int) -> np.ndarray:
        return polygon_sdf_and_label(uv, panels[p])[1]

    return sdf, label_of


def flat_quality(uv, side, faces, vop) -> dict[str, float]:
    """mesh_quality of the sewn panels laid flat (the angles are those of the UV triangles)."""
    vertices = np.zeros((int(vop.max()) + 1, 3))
    vertices[vop, :2] = uv
    vertices[vop, 2] = 0.0
    return mesh_quality(vertices, vop[faces])


def boundary_loops(faces: np.ndarray) -> int:
    """Number of boundary loops (connected sets of boundary edges) of a welded mesh."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    b = uniq[count == 1]
    if len(b) == 0:
        return 0
    verts, idx = np.unique(b, return_inverse=True)
    idx = idx.reshape(-1, 2)
    graph = coo_matrix((np.ones(len(idx)), (idx[:, 0], idx[:, 1])), shape=(len(verts), len(verts)))
    return int(connected_components(graph, directed=False)[0])


def assert_clean(q: dict[str, float], min_angle: float = 20.0) -> None:
    assert q["components"] == 1
    assert q["nonmanifold_edges"] == 0 and q["nonmanifold_vertices"] == 0
    assert q["misoriented_edges"] == 0 and q["degenerate_faces"] == 0
    assert q["sliver_faces"] == 0 and q["min_angle_deg"] > min_angle
    assert q["unreferenced_vertices"] == 0


# ------------------------------------------------------------------------------ contours, labels
def test_contours_of_a_disk_and_an_annulus():
    g = 64
    r = np.linalg.norm(grid_nodes(g), axis=-1)
    (disk,) = zero_level_contours(r - 0.5)
    assert np.allclose(np.linalg.norm(disk, axis=1), 0.5, atol=2e-3)  # sub-cell: cell = 0.031
    x, y = disk[:, 0], disk[:, 1]
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    assert area == pytest.approx(np.pi * 0.25, rel=5e-3)                 # counter-clockwise
    loops = zero_level_contours(np.maximum(r - 0.5, 0.2 - r))
    areas = sorted(0.5 * np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1]) for c in loops)
    assert len(loops) == 2 and areas[0] == pytest.approx(-np.pi * 0.04, rel=2e-2)  # the hole runs clockwise
    # a panel reaching the border of the UV square is closed there
    (full,) = zero_level_contours(np.full((g + 1, g + 1), -1.0))
    assert np.abs(full).max() <= 1.0 + 2.0 / g
    with pytest.raises(ValueError, match="G\\+1"):
        zero_level_contours(np.zeros((3, 4)))


def test_smooth_labels_removes_flicker_and_keeps_runs():
    t = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    pts = np.stack([np.cos(t), np.sin(t)], 1)  # spacing ~0.079
    lab = np.where(t < np.pi, 1, 2)
    noisy = lab.copy()
    noisy[10] = 3            # one point of another label
    noisy[50:52] = 1         # two points of the neighbour's label
    out = smooth_labels(noisy, pts, 0.2)
    assert np.array_equal(out, lab)
    assert np.array_equal(smooth_labels(lab, pts, 0.2), lab)  # long runs stay


# ------------------------------------------------------------------------------ analytic panels
@pytest.mark.parametrize("g,edge", [(64, 0.03), (128, 0.02), (48, 0.05)])
def test_outline_mesh_of_trapezoids_is_simulation_ready(g, edge):
    # the back is lower at the waist and wider at the hem: its seams are not the front's
    panels = [trapezoid(0.7), trapezoid(0.62, hem=-0.72, hem_half=0.62)]
    sdf, label_of = analytic(panels, g)
    uv, side, faces, vop, label = outline_mesh(sdf, label_of, SEAMS, edge)
    q = flat_quality(uv, side, faces, vop)
    assert_clean(q, 25.0)
    # seams welded one to one: the two sides of a seam share their points
    sewn = np.bincount(vop)[vop] > 1
    pairs = {}
    for i in np.flatnonzero(sewn):
        pairs.setdefault(int(vop[i]), []).append(i)
    assert all(len(p) == 2 and side[p[0]] != side[p[1]] for p in pairs.values())
    assert all(np.array_equal(uv[p[0]], uv[p[1]]) for p in pairs.values())
    assert np.sum(~np.isin(label[sewn], SEAMS)) <= 4   # the corners that start the hem and the waist
    # openings only at the hem and the waist: two loops, seam points all sewn
    assert boundary_loops(vop[faces]) == 2
    open_labels = label[(label >= 0) & ~sewn]
    assert set(open_labels) <= {HEM, WAIST}
    assert not np.isin(label[~sewn], SEAMS).any()
    # boundary spacing near the target, and about the truth's face density
    e = np.linalg.norm(uv[faces] - uv[np.roll(faces, 1, axis=1)], axis=-1)
    assert 0.6 * edge < np.median(e) < 1.3 * edge
    # front counter-clockwise in UV, back clockwise (it is seen from behind)
    a, b, c = (uv[faces[:, k]] for k in range(3))
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    assert np.all((cross > 0) == (side[faces[:, 0]] > 0))


def test_outline_mesh_sews_a_front_of_two_halves():
    # an open shirt's front: two halves with a gap between them, each sewn to the back at its side
    left = np.array([[-0.6, -0.7], [-0.03, -0.7], [-0.03, 0.6], [-0.6, 0.6]])
    right = np.array([[0.03, -0.7], [0.6, -0.7], [0.6, 0.6], [0.03, 0.6]])
    front = PanelShape((left, right), (np.array([HEM, FREE, WAIST, SEAM_LEFT]),
                                       np.array([HEM, SEAM_RIGHT, WAIST, FREE])))
    back = PanelShape((np.array([[-0.6, -0.7], [0.6, -0.7], [0.6, 0.6], [-0.6, 0.6]]),),
                      (np.array([HEM, SEAM_RIGHT, WAIST, SEAM_LEFT]),))
    sdf, label_of = analytic([front, back], 96)
    uv, side, faces, vop, label = outline_mesh(sdf, label_of, SEAMS, 0.03)
    q = flat_quality(uv, side, faces, vop)
    assert_clean(q, 25.0)
    assert boundary_loops(vop[faces]) == 1   # hem, opening and waist make one opening


def test_outline_mesh_without_an_outline_raises():
    g = 32
    sdf = np.full((2, g + 1, g + 1), 1.0)
    sdf[0, 16, 16] = -0.01   # one inside node: below the smallest outline kept
    with pytest.raises(ValueError, match="front panel has no outline"):
        outline_mesh(sdf, lambda uv, p: np.zeros(len(uv), int), SEAMS, 0.05)
    with pytest.raises(ValueError, match="edge_length"):
        outline_mesh(sdf, lambda uv, p: np.zeros(len(uv), int), SEAMS, 0.0)


# ------------------------------------------------------------------------------ through a model
class AnalyticISP(torch.nn.Module):
    """Stands in for an ISPModel: analytic panels and labels, the atlas a flat sheet per side."""

    def __init__(self, panels: list[PanelShape]) -> None:
        super().__init__()
        self.panels = panels
        self.register_buffer("position_mean", torch.zeros(1, 3))
        self.config = type("Config", (), {"seam_label_ids": SEAMS})()

    def pattern(self, uv, z, category=None):
        out = [polygon_sdf_and_label(uv.double(), p) for p in self.panels]
        sdf = torch.stack([s for s, _ in out], 1).float()
        logits = torch.stack([torch.nn.functional.one_hot(lab, 5) for _, lab in out], 1).float()
        return sdf, logits

    def atlas(self, uv, side, z, category=None):
        return torch.cat([0.5 * uv, 0.02 * side.reshape(-1, 1)], 1)


def test_rest_garment_from_latent_outline_and_its_fallback(caplog):
    model = AnalyticISP([trapezoid(0.7), trapezoid(0.65)])
    z = torch.zeros(4)
    mesh = rest_garment_from_latent(model, z, grid_resolution=48, meshing="outline", edge_length=0.04,
                                    anchor=np.array([0.0, 1.0, 0.0]))
    assert mesh.meshing == "outline"
    q = mesh_quality(mesh.vertices, mesh.mesh_faces)
    assert q["components"] == 1 and q["nonmanifold_vertices"] == 0 and q["misoriented_edges"] == 0
    assert q["sliver_faces"] == 0
    assert mesh.vertices[:, 1].mean() == pytest.approx(1.0, abs=0.05)   # the anchor is added
    sewn = np.bincount(mesh.vertex_of_panel)[mesh.vertex_of_panel] > 1
    assert np.allclose(mesh.vertices[mesh.vertex_of_panel[sewn], 2], 0.0, atol=1e-6)  # mean of both sides
    grid = rest_garment_from_latent(model, z, grid_resolution=48)
    assert grid.meshing == "grid" and len(grid.faces) != len(mesh.faces)
    # a pattern whose outline is too small to keep falls back to the grid, with a warning
    tiny = AnalyticISP([trapezoid(-0.66, hem=-0.7, top_half=0.03, hem_half=0.04), trapezoid(0.6)])
    with caplog.at_level(logging.WARNING, logger="dmap.isp.meshing"):
        fallback = rest_garment_from_latent(tiny, z, grid_resolution=48, meshing="outline", edge_length=0.04)
    assert fallback.meshing == "grid" and "outline method failed" in caplog.text
    with pytest.raises(ValueError, match="meshing='bogus'"):
        rest_garment_from_latent(model, z, grid_resolution=48, meshing="bogus")


@pytest.fixture(scope="module")
def shipped_isp():
    from dmap.isp import load_isp

    torch.set_num_threads(1)
    return load_isp(WEIGHTS)


# openings of the sewn garment: waist + hem; waist + two leg hems; neckline + hem + two cuffs or
# armholes; the open shirt's hem, opening and neckline in one + two cuffs or armholes
OPENINGS = {"skirt": 2, "trousers": 3, "shirt": 4, "open_shirt": 3}


@pytest.mark.parametrize("category", list(OPENINGS))
def test_shipped_isp_latent_meshes_cleanly(shipped_isp, category):
    model = shipped_isp
    first = int(np.flatnonzero(model.garment_category.numpy() == model.config.categories.index(category))[0])
    z = model.latents.weight[first].detach()
    mesh = rest_garment_from_latent(model, z, category, 64, meshing="outline", edge_length=0.03)
    assert mesh.meshing == "outline"
    faces = mesh.mesh_faces
    q = mesh_quality(mesh.vertices, faces)
    assert q["components"] == 1 and q["nonmanifold_edges"] == 0 and q["nonmanifold_vertices"] == 0
    assert q["misoriented_edges"] == 0 and q["degenerate_faces"] == 0
    assert boundary_loops(faces) == OPENINGS[category]
    # every triangle is a quality one in the pattern (30 degrees but at outline corners) ...
    panel = np.arange(len(mesh.panel_uv))
    flat = flat_quality(mesh.panel_uv.astype(np.float64), mesh.panel_side, mesh.faces, panel)
    assert flat["min_angle_p1_deg"] > 29.0 and flat["min_angle_deg"] > 15.0
    # ... and in 3D the slivers are the atlas's own (those of the unsewn panels it lifts; the first
    # skirt latent folds near its sides, 29 faces)
    with torch.no_grad():
        own = model.atlas(torch.as_tensor(mesh.panel_uv), torch.as_tensor(mesh.panel_side).float(), z, category)
    atlas_slivers = mesh_quality(own.numpy(), mesh.faces)["sliver_faces"]
    assert q["sliver_faces"] <= atlas_slivers + 2


# ------------------------------------------------------------------------------ settings
def test_disp_settings_meshing():
    from dmap.disp.fit import mesh_options
    from dmap.disp.settings import DISPSettings, Meshing
    from dmap.errors import ConfigError

    assert DISPSettings().meshing == Meshing.grid          # the default stays the grid
    s = DISPSettings(meshing="outline", edge_length=0.02)
    assert mesh_options(s) == {"meshing": "outline", "edge_length": 0.02}
    with pytest.raises(ConfigError, match="meshing='bogus' is not one of grid, outline"):
        DISPSettings(meshing="bogus")
    with pytest.raises(ConfigError, match="edge_length=-0.1 must be >= 0"):
        DISPSettings(edge_length=-0.1)


def test_split_pinched_vertices_gives_each_fan_its_vertex():
    from dmap.isp.meshing import split_pinched_vertices

    # a square of two panels sewn along the diagonal 1-3, and a triangle touching its corner 0
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [-1, 0], [0, -1], [1, 0], [0, 1]], float)
    faces = np.array([[0, 1, 3], [6, 2, 7], [0, 4, 5]])
    vop = np.array([0, 1, 2, 3, 4, 5, 1, 3])       # panel vertices 6, 7 are sewn to 1, 3
    vertices = np.c_[uv[:6], np.zeros(6)]
    assert mesh_quality(vertices, vop[faces])["nonmanifold_vertices"] == 1
    f, v, panel_source, vertex_source = split_pinched_vertices(faces, vop)
    q = mesh_quality(vertices[vertex_source], v[f])
    assert q["nonmanifold_vertices"] == 0 and q["components"] == 2 and len(vertex_source) == 7
    assert np.array_equal(uv[panel_source][f], uv[faces])          # nothing moved
    assert np.array_equal(vertex_source[v[f]], vop[faces])         # same vertices, split
    same = split_pinched_vertices(faces[:2], vop)   # nothing pinched: unchanged
    assert np.array_equal(same[0], faces[:2]) and len(same[3]) == 6
