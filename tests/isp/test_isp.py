"""Tests of dmap.isp (SDF targets, ISP training, Eq. (z) latent fit, meshing, storage)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dmap.isp import (ISPCheckpointError, ISPConfig, ISPModel, LatentFitConfig, PanelShape,
                      cell_centres, clip_grid_mesh, fit_latent_to_mask, grid_nodes, load_isp,
                      panel_iou, polygon_sdf, polygon_sdf_and_label, rasterise_panel,
                      rest_garment_from_latent, save_isp)
from dmap.isp.meshing import boundary_vertex_mask
from dmap.train.isp import ISPGarment, ISPTrainConfig, train_isp

LABELS = ("free", "hem", "waist", "seam_left", "seam_right")
R = 32


def trapezoid(top_half: float, bottom_half: float, top: float, bottom: float) -> PanelShape:
    """CCW trapezoid; edges: hem (bottom), seam_right (u > 0), waist (top), seam_left."""
    poly = np.array([[-bottom_half, bottom], [bottom_half, bottom], [top_half, top],
                     [-top_half, top]])
    return PanelShape((poly,), (np.array([1, 4, 2, 3]),))


def garment(top_half, bottom_half, top, bottom) -> ISPGarment:
    front = trapezoid(top_half, bottom_half, top, bottom)
    back = trapezoid(top_half, bottom_half, top - 0.05, bottom)
    mask = np.stack([rasterise_panel(front, R), rasterise_panel(back, R)])
    uv_map = np.full((2, 3, R, R), -1.0)
    c = cell_centres(R)
    for p, sign in ((0, 1.0), (1, -1.0)):
        xyz = np.stack([0.3 * c[..., 0], 1.0 + 0.4 * c[..., 1],
                        sign * 0.1 * np.cos(1.5 * c[..., 0])])
        uv_map[p][:, mask[p]] = xyz[:, mask[p]]
    return ISPGarment(front, back, "skirt", uv_map, mask)


def full_mask(g: ISPGarment) -> np.ndarray:
    return np.stack([rasterise_panel(g.front, R), rasterise_panel(g.back, R)])


@pytest.fixture(scope="module")
def dataset():
    return [garment(0.3, 0.6, 0.7, -0.7), garment(0.4, 0.4, 0.6, -0.8),
            garment(0.25, 0.8, 0.8, -0.5), garment(0.5, 0.7, 0.5, -0.6)]


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("isp")
    cfg = ISPTrainConfig(
        model=ISPConfig(latent_dim=8, width=64, depth=3, num_frequencies=4, label_names=LABELS,
                        rest_anchor="none"),
        steps=300, garments_per_step=4, points_per_garment=512, atlas_points_per_garment=128,
        pool_size=4096, lr_net=3e-3, lr_latent=1e-2, log_every=100, progress=False)
    model = train_isp(dataset, cfg, out, resume=False)
    return model, out, cfg


# ---------------------------------------------------------------------------------------- sdf
class TestSDF:
    def test_unit_square(self):
        sq = PanelShape((np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]),))
        rng = np.random.default_rng(0)
        p = rng.uniform(-1, 1, (2000, 2))
        q = np.abs(p) - 0.5
        exact = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
        np.testing.assert_allclose(polygon_sdf(p, sq), exact, atol=1e-12)

    def test_circle_and_clockwise(self):
        t = np.linspace(0, 2 * np.pi, 500, endpoint=False)[::-1]      # clockwise
        circle = PanelShape((0.6 * np.stack([np.cos(t), np.sin(t)], 1),))
        p = np.random.default_rng(1).uniform(-1, 1, (1000, 2))
        exact = np.linalg.norm(p, axis=1) - 0.6
        np.testing.assert_allclose(polygon_sdf(p, circle), exact, atol=2e-5)

    def test_labels_torch_and_hole(self):
        sq = trapezoid(0.5, 0.5, 0.5, -0.5)
        pts = torch.tensor([[0.0, -0.45], [0.45, 0.0], [0.0, 0.9], [-0.7, 0.1]])
        sdf, lab = polygon_sdf_and_label(pts, sq)
        assert isinstance(sdf, torch.Tensor) and sdf.shape == (4,)
        assert lab.tolist() == [1, 4, 2, 3]
        ring = PanelShape((np.array([[-.8, -.8], [.8, -.8], [.8, .8], [-.8, .8]]),
                           np.array([[-.2, -.2], [.2, -.2], [.2, .2], [-.2, .2]])))
        s = polygon_sdf(np.array([[0.0, 0.0], [0.5, 0.0]]), ring)
        np.testing.assert_allclose(s, [0.2, -0.3], atol=1e-12)

    def test_bad_inputs(self):
        with pytest.raises(ValueError):
            PanelShape((np.zeros((2, 2)),))
        with pytest.raises(ValueError):
            PanelShape((np.zeros((4, 2)),), (np.zeros(3),))


# ------------------------------------------------------------------------------ networks/io
class TestModel:
    def test_shapes(self):
        cfg = ISPConfig(latent_dim=4, width=16, depth=2, num_frequencies=2, label_names=LABELS,
                        num_garments=3)
        m = ISPModel(cfg)
        for n in (1, 7):
            sdf, logits = m.pattern(torch.rand(n, 2) * 2 - 1, torch.zeros(4))
            assert sdf.shape == (n, 2) and logits.shape == (n, 2, len(LABELS))
            x = m.atlas(torch.rand(n, 2), torch.ones(n), torch.zeros(n, 4))
            assert x.shape == (n, 3)
        s, lg = m.pattern_grid(torch.zeros(4), 8)
        assert s.shape == (2, 8, 8) and lg.shape == (2, len(LABELS), 8, 8)
        assert cfg.seam_label_ids == (3, 4)

    def test_embedding_conditioning(self):
        cfg = ISPConfig(latent_dim=4, width=16, depth=2, num_frequencies=2, num_garments=2,
                        categories=("skirt", "shirt"), conditioning="embedding")
        m = ISPModel(cfg)
        sdf, _ = m.pattern(torch.zeros(3, 2), torch.zeros(4), "shirt")
        assert sdf.shape == (3, 2)
        with pytest.raises(ValueError, match="category"):
            m.pattern(torch.zeros(3, 2), torch.zeros(4))
        with pytest.raises(ValueError, match="per_category"):
            ISPConfig(categories=("skirt", "shirt"))

    def test_save_load_roundtrip_and_errors(self, tmp_path):
        from safetensors.torch import load_file, save_file
        cfg = ISPConfig(latent_dim=4, width=16, depth=2, num_frequencies=2, num_garments=3)
        m = ISPModel(cfg)
        w, c = save_isp(m, tmp_path / "isp.safetensors")
        m2 = load_isp(w)
        assert m2.config == cfg
        uv = torch.rand(5, 2)
        z = m.latents.weight[1]
        torch.testing.assert_close(m.pattern(uv, z)[0], m2.pattern(uv, z)[0])
        # a tensor of the wrong shape
        state = load_file(str(w))
        state["latents.weight"] = torch.zeros(5, 4)
        save_file(state, str(w))
        with pytest.raises(ISPCheckpointError) as err:
            load_isp(w)
        msg = str(err.value)
        assert "\n" not in msg and "isp.safetensors" in msg and "latents.weight" in msg
        assert "(5, 4)" in msg and "(3, 4)" in msg
        # a config that does not match the weights
        meta = json.loads(c.read_text())
        meta["config"]["width"] = 32
        c.write_text(json.dumps(meta))
        with pytest.raises(ISPCheckpointError, match="shape"):
            load_isp(w)
        with pytest.raises(ISPCheckpointError, match="not found"):
            load_isp(tmp_path / "nothing.safetensors")


# ----------------------------------------------------------------------------------- meshing
def test_mesh_circle_boundary_within_half_cell():
    g = 40
    nodes = grid_nodes(g)
    radius = 0.63
    sdf = np.linalg.norm(nodes, axis=-1) - radius
    uv, faces = clip_grid_mesh(sdf)
    assert len(faces) > 0 and faces.max() < len(uv)
    bnd = boundary_vertex_mask(faces, len(uv))
    err = np.abs(np.linalg.norm(uv[bnd], axis=1) - radius)
    assert err.max() < 0.5 * (2.0 / g)
    # counter-clockwise and the area matches the disc
    p = uv[faces]
    a2 = ((p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1])
          - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0]))
    assert (a2 > 0).all()
    assert abs(a2.sum() / 2 - np.pi * radius ** 2) < 0.01
    # the boundary is a single closed loop: every boundary vertex has two boundary edges
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    u, cnt = np.unique(e, axis=0, return_counts=True)
    deg = np.bincount(u[cnt == 1].ravel(), minlength=len(uv))
    assert set(deg[bnd].tolist()) == {2}


# ------------------------------------------------------------------------ training and fitting
def test_training_fits_patterns(trained, dataset):
    model, out, _ = trained
    assert (out / "isp.safetensors").is_file() and (out / "isp.json").is_file()
    logs = [json.loads(x) for x in (out / "losses.jsonl").read_text().splitlines()]
    assert logs[-1]["step"] == 300 and logs[-1]["sdf"] < logs[0]["sdf"]
    with torch.no_grad():
        for i, g in enumerate(dataset):
            sdf, _ = model.pattern_grid(model.latents.weight[i], R)
            gt = torch.as_tensor(full_mask(g))
            pred = sdf <= 0
            assert (pred == gt).float().mean().item() > 0.95
            assert panel_iou(pred, gt) > 0.9
        # atlas reproduces the rest positions (metres) to within 3 cm on average
        g = dataset[0]
        m = torch.as_tensor(g.rest_mask[0])
        uv = torch.as_tensor(cell_centres(R), dtype=torch.float32)[m]
        x = model.atlas(uv, torch.ones(len(uv)), model.latents.weight[0])
        gt = torch.as_tensor(g.rest_uv_map[0], dtype=torch.float32).permute(1, 2, 0)[m]
        assert (x - gt).norm(dim=1).mean().item() < 0.03


def test_resume_continues(trained, dataset):
    _, out, cfg = trained
    import dataclasses
    model = train_isp(dataset, dataclasses.replace(cfg, steps=310), out, resume=True)
    logs = [json.loads(x) for x in (out / "losses.jsonl").read_text().splitlines()]
    assert logs[-1]["step"] == 310 and model.config.num_garments == 4


def test_latent_fit_completes_partial_mask(trained, dataset):
    model, _, _ = trained
    full = full_mask(dataset[0])
    partial = full.copy()
    partial[:, : R // 2] = False          # remove the upper half of both panels
    res = fit_latent_to_mask(model, partial, config=LatentFitConfig(iterations=200))
    assert res.panel_mask.shape == (2, R, R) and res.sdf.shape == (2, R, R)
    assert res.latent.shape == (8,)
    assert panel_iou(res.panel_mask, full) > panel_iou(partial, full) + 0.2
    with pytest.raises(ValueError, match="empty"):
        fit_latent_to_mask(model, np.zeros((2, R, R), bool))
    with pytest.raises(ValueError, match="2, R, R"):
        fit_latent_to_mask(model, np.ones((R, R), bool))


def test_latent_fit_outside_cells_shrink_the_panels(trained, dataset):
    # cells marked outside (silhouette carving) are pushed out of the refitted panels, the
    # observed ones stay in, and the refit starts from the given latent
    model, _, _ = trained
    full = full_mask(dataset[0])
    cfg = LatentFitConfig(iterations=200)
    first = fit_latent_to_mask(model, full, config=cfg)
    rows = np.nonzero(full.any(axis=(0, 2)))[0]
    keep = full.copy()
    keep[:, rows[len(rows) // 2]:] = False            # observe only the upper half of the pattern
    outside = full & ~keep                            # and say that the lower half is not there
    refit = fit_latent_to_mask(model, keep, config=cfg, outside_mask=outside,
                               init_latent=first.latent)
    plain = fit_latent_to_mask(model, keep, config=cfg, init_latent=first.latent)
    mask, plain_mask = refit.panel_mask.numpy(), plain.panel_mask.numpy()
    assert torch.equal(refit.init_latent, first.latent)
    assert (mask & outside).sum() < 0.5 * (plain_mask & outside).sum()
    # the 4-garment model has no half-length pattern, so the two hinges compete at the cut
    assert (mask & keep).sum() > 0.75 * keep.sum()
    with pytest.raises(ValueError, match="outside_mask"):
        fit_latent_to_mask(model, keep, outside_mask=np.ones((R, R), bool))


def test_rest_garment_from_latent(trained):
    model, _, _ = trained
    mesh = rest_garment_from_latent(model, model.latents.weight[0].detach(), grid_resolution=32)
    p = len(mesh.panel_uv)
    assert mesh.panel_side.shape == (p,) and mesh.vertex_of_panel.shape == (p,)
    assert mesh.faces.max() < p and mesh.faces.dtype == np.int64
    v = len(mesh.vertices)
    assert v < p and mesh.vertex_of_panel.max() == v - 1
    # welded pairs join one front and one back vertex with a seam label
    counts = np.bincount(mesh.vertex_of_panel)
    welded = np.flatnonzero(counts[mesh.vertex_of_panel] == 2)
    assert set(mesh.panel_side[welded].tolist()) == {-1, 1}
    assert set(mesh.boundary_label[welded].tolist()) <= {3, 4}
    # every face lies in one panel and none is degenerate in 3D
    assert (np.ptp(mesh.panel_side[mesh.faces], axis=1) == 0).all()
    mf = mesh.mesh_faces
    assert (mf[:, 0] != mf[:, 1]).all() and (mf[:, 1] != mf[:, 2]).all()
    # front faces point +z (towards the viewer), back faces -z
    x = mesh.vertices[mf]
    n = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    side = mesh.panel_side[mesh.faces[:, 0]]
    assert (np.sign(n[:, 2]) == side).mean() > 0.95


def test_rest_garment_cut_removes_the_region(trained):
    """``cut``: the panels are meshed from max(s, cut), so a half-plane cut leaves no vertex beyond
    its line, snaps the new boundary onto it and keeps the rest of the pattern as it was."""
    from dmap.isp.sdf import grid_nodes

    model, _, _ = trained
    z = model.latents.weight[0].detach()
    g = 32
    plain = rest_garment_from_latent(model, z, grid_resolution=g)
    u = grid_nodes(g)[..., 0]
    cut = np.stack([u - 0.1, np.full_like(u, -1.0)])  # the front panel loses u > 0.1
    cut_mesh = rest_garment_from_latent(model, z, grid_resolution=g, cut=cut)
    front = cut_mesh.panel_side == 1
    assert cut_mesh.panel_uv[front, 0].max() <= 0.1 + 1e-5
    assert np.isclose(cut_mesh.panel_uv[front, 0], 0.1, atol=1e-5).sum() >= 3  # boundary on the line
    assert (plain.panel_uv[plain.panel_side == 1, 0] > 0.2).any()  # there was fabric to cut
    back = lambda m: m.panel_uv[m.panel_side == -1]  # noqa: E731
    np.testing.assert_array_equal(back(cut_mesh), back(plain))
    with pytest.raises(ValueError, match="cut must be"):
        rest_garment_from_latent(model, z, grid_resolution=g, cut=cut[:, :-1])


def test_panels_from_synth_pattern():
    from dmap.isp import panels_from_pattern, pattern_label_names
    from dmap.synth.patterns import sample_pattern

    pattern = sample_pattern("skirt", np.random.default_rng(0))
    names = pattern_label_names([pattern])
    front, back = panels_from_pattern(pattern, names)
    for panel, outlines in ((front, pattern.front), (back, pattern.back)):
        assert rasterise_panel(panel, 16).any()
        # a point on the middle of each segment gets that segment's label
        for o in outlines:
            for seg in o.segments:
                mid = seg.points[len(seg.points) // 2 - 1: len(seg.points) // 2 + 1].mean(0)
                s, lab = polygon_sdf_and_label(mid[None], panel)
                assert abs(s[0]) < 1e-9 and names[lab[0]] == seg.label


def _affine_maps(r: int, mask: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """Rest maps holding an affine function of (u, v) per panel, for exact bilinear targets."""
    from dmap.isp.sdf import cell_centres

    c = cell_centres(r)                                              # (R, R, 2)
    front = np.stack([0.3 * c[..., 0] - 0.1 * c[..., 1], 0.2 * c[..., 1] + 0.05, 0.7 * c[..., 0]])
    back = np.stack([-0.4 * c[..., 0], 0.1 * c[..., 0] + 0.6 * c[..., 1], np.full((r, r), -0.2)])
    maps = torch.as_tensor(np.stack([front, back])[None], dtype=torch.float32)
    return maps, torch.as_tensor(mask[None])


def _centre_rows(maps: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    from dmap.isp.sdf import cell_centres

    r = maps.shape[-1]
    c = torch.as_tensor(cell_centres(r), dtype=torch.float32)
    rows = []
    for p, side in ((0, 1.0), (1, -1.0)):
        m = valid[0, p]
        xyz = maps[0, p].permute(1, 2, 0)[m]
        rows.append(torch.cat([c[m], torch.full((len(xyz), 1), side), xyz], 1))
    return torch.cat(rows)


def test_atlas_jitter_moves_samples_and_interpolates_exactly():
    from dmap.train.isp import jittered_atlas_targets

    r = 16
    mask = np.zeros((2, r, r), dtype=bool)
    mask[:, 3:13, 2:14] = True
    maps, valid = _affine_maps(r, mask)
    rows = _centre_rows(maps, valid)
    gen = torch.Generator().manual_seed(0)
    uv, target = jittered_atlas_targets(rows, torch.zeros(len(rows), dtype=torch.int64), maps, valid, 1.0, gen)
    moved = (uv - rows[:, :2]).abs().amax(1) > 1e-6
    assert moved.float().mean() > 0.5                         # interior samples leave the lattice
    assert (uv - rows[:, :2]).abs().max() <= 0.5 * 2.0 / r + 1e-6   # by at most half a cell
    # an affine field is reproduced exactly by bilinear interpolation
    u, v = uv[:, 0], uv[:, 1]
    front = torch.stack([0.3 * u - 0.1 * v, 0.2 * v + 0.05, 0.7 * u], 1)
    back = torch.stack([-0.4 * u, 0.1 * u + 0.6 * v, torch.full_like(u, -0.2)], 1)
    expected = torch.where((rows[:, 2] > 0)[:, None], front, back)
    assert torch.allclose(target, expected, atol=1e-5)
    # samples whose neighbourhood leaves the mask stay put with their own target
    still = ~moved
    assert still.any()
    assert torch.equal(target[still], rows[still, 3:])


def test_atlas_jitter_zero_is_the_cell_centres():
    from dmap.train.isp import jittered_atlas_targets

    r = 8
    maps, valid = _affine_maps(r, np.ones((2, r, r), dtype=bool))
    rows = _centre_rows(maps, valid)
    uv, target = jittered_atlas_targets(rows, torch.zeros(len(rows), dtype=torch.int64), maps, valid, 0.0)
    assert torch.equal(uv, rows[:, :2]) and torch.equal(target, rows[:, 3:])


def test_atlas_jitter_out_of_range_is_refused(dataset, tmp_path):
    from dmap.errors import ConfigError

    with pytest.raises(ConfigError, match="atlas_jitter"):
        train_isp(dataset, ISPTrainConfig(steps=1, atlas_jitter=2.0, progress=False), tmp_path)


# ------------------------------------------------------------------ rest anchor and init_from
def test_rest_garment_anchor_shifts_exactly(trained):
    model, _, _ = trained
    z = model.latents.weight[0].detach()
    a = np.array([0.1, -0.25, 0.03])
    plain = rest_garment_from_latent(model, z, grid_resolution=32)
    placed = rest_garment_from_latent(model, z, grid_resolution=32, anchor=a)
    np.testing.assert_allclose(placed.vertices - plain.vertices, np.broadcast_to(a, plain.vertices.shape), atol=1e-6)


def _anchored_config(**kw) -> ISPTrainConfig:
    return ISPTrainConfig(model=ISPConfig(latent_dim=8, width=32, depth=2, num_frequencies=4, label_names=LABELS,
                                          rest_anchor="joint"),
                          garments_per_step=4, points_per_garment=64, atlas_points_per_garment=32,
                          pool_size=256, progress=False, **kw)


def test_joint_anchor_needs_the_anchors(dataset, tmp_path):
    from dmap.errors import InputError

    with pytest.raises(InputError, match="rest_anchor"):
        train_isp(dataset, _anchored_config(steps=1), tmp_path)


def test_joint_anchor_learns_positions_relative_to_the_body(dataset, tmp_path):
    import dataclasses

    from dmap.train.isp import garment_positions_stats

    # the same garments on bodies of different heights: absolute rest positions differ by the
    # anchors, relative ones do not
    anchors = [np.array([0.0, dy, 0.02 * i]) for i, dy in enumerate((0.9, 1.05, 0.95, 1.2))]
    lifted = [dataclasses.replace(g, rest_uv_map=g.rest_uv_map + a.reshape(1, 3, 1, 1), rest_anchor=a)
              for g, a in zip(dataset, anchors)]
    model = train_isp(lifted, _anchored_config(steps=1), tmp_path)
    mean, scale = garment_positions_stats(dataset, ("skirt",))
    np.testing.assert_allclose(model.position_mean.numpy(), mean, atol=1e-5)
    np.testing.assert_allclose(model.position_scale.numpy(), scale, rtol=1e-5)
    absolute, _ = garment_positions_stats(lifted, ("skirt",))
    assert abs(absolute[0, 1] - mean[0, 1]) > 0.9                 # the anchors were really removed


def test_init_from_copies_the_networks(trained, dataset, tmp_path):
    from dmap.errors import ConfigError

    model, _, _ = trained
    src, _ = save_isp(model, tmp_path / "src.safetensors")
    cfg = ISPTrainConfig(model=model.config, steps=0, init_from=str(src), progress=False)
    new = train_isp(dataset, cfg, tmp_path / "run")
    for name, t in model.state_dict().items():
        assert torch.equal(new.state_dict()[name], t), name
    small = ISPTrainConfig(model=ISPConfig(latent_dim=8, width=16, depth=3, num_frequencies=4, label_names=LABELS,
                                           rest_anchor="none"),
                           steps=0, init_from=str(src), progress=False)
    with pytest.raises(ConfigError, match="does not fit this model"):
        train_isp(dataset, small, tmp_path / "run2")


def test_atlas_only_keeps_the_pattern_net_and_latents(trained, dataset, tmp_path):
    model, _, _ = trained
    src, _ = save_isp(model, tmp_path / "src.safetensors")
    cfg = ISPTrainConfig(model=model.config, steps=20, garments_per_step=4, points_per_garment=64,
                         atlas_points_per_garment=64, pool_size=256, init_from=str(src), atlas_only=True,
                         lr_net=1e-2, progress=False)
    new = train_isp(dataset, cfg, tmp_path / "run")
    before, after = model.state_dict(), new.state_dict()
    for name in before:
        if name.startswith("atlas_net."):
            continue
        assert torch.equal(before[name], after[name]), name
    assert any(not torch.equal(before[n], after[n]) for n in before if n.startswith("atlas_net."))
