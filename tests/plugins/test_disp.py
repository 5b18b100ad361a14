"""The ``disp`` garment prior: a tiny bundle trained here, end to end through the pipeline, its errors."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dmap.errors import ConfigError, InputError, ModelFileError, NumericalError
from dmap.types import CATEGORIES, GarmentMeshData
from tiny_bundle import fixture_samples, tiny_bundle

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"
R = 32  # UV resolution of the tiny bundle


def _samples():
    return fixture_samples()


def _fast_config(bundle, **kw):
    """A fast ``DISPConfig``: a dict value updates that settings group (``sampler=dict(num_steps=5)``)."""
    from dmap_plugins.disp import DISPConfig

    groups = {"latent_fit": {"iterations": 40}, "sampler": {"num_steps": 3}}
    top = dict(weights=str(bundle), grid_resolution=32, threads=1, device="cpu")
    for key, value in kw.items():
        if isinstance(value, dict):
            groups.setdefault(key, {}).update(value)
        else:
            top[key] = value
    return DISPConfig(**top, **groups)


def _make(config):
    """The ``disp`` stage built by its registered factory."""
    from dmap.registry import build_registry

    return build_registry(autoload=False).create("garment_prior", config)


@pytest.fixture(scope="module")
def bundle():
    """A DISP bundle at R = 32 (tests/tiny_bundle.py), its normaliser in prior/normaliser.json."""
    return tiny_bundle(R, isp_steps=150, isp_width=64, isp_depth=3, prior_channels=(16, 32), normaliser_file=True)


@pytest.fixture(scope="module")
def registry():
    from dmap.registry import build_registry

    return build_registry(autoload=False)


@pytest.fixture(scope="module")
def prior(bundle):
    return _make(_fast_config(bundle))


def _pipeline(registry, garment_prior_config):
    from dmap.pipeline import PipelineSettings
    from dmap.testing import oracle_pipeline

    return oracle_pipeline(PipelineSettings(uv_resolution=R), registry, garment_prior=garment_prior_config)


def _fit(prior, partial, category, body=None, camera=None, silhouettes=None):
    """The DISP fit of a ``disp`` stage on a hand-made partial map (``dmap.disp.fit.fit``)."""
    from dmap.disp.fit import fit

    return fit(prior.weights, prior.settings, partial, category, body, camera, silhouettes).result


def _context(path):
    from dmap.io import load_context

    return load_context(path)


def _one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and msg
    return msg


# ------------------------------------------------------------------------------- end to end
def test_registered_and_satisfies_protocol(registry, prior):
    from dmap.interfaces import GarmentPrior

    assert registry.get("garment_prior", "disp").config_class.__name__ == "DISPConfig"
    assert isinstance(prior, GarmentPrior)
    assert prior.weights.resolution == R and prior.weights.categories == CATEGORIES


@pytest.mark.parametrize("category", ["skirt", "shirt"])
def test_end_to_end_through_the_pipeline(registry, bundle, category):
    pipeline = _pipeline(registry, _fast_config(bundle))
    result = pipeline.run(_context(FIXTURE / category / "000000.npz"))
    prior = result.prior
    rest, posed = prior.rest, prior.posed
    assert rest.latent.shape == (8,) and np.isfinite(rest.latent).all()
    assert rest.panel_mask.shape == (2, R, R) and rest.panel_mask.dtype == bool
    assert rest.panel_mask[0].any() and rest.panel_mask[1].any()
    for mesh in (rest.mesh, posed.mesh):
        assert isinstance(mesh, GarmentMeshData) and mesh.category == category
        assert np.isfinite(mesh.vertices).all()
        assert len(mesh.vertices) < len(mesh.panel_uv)  # seams are welded
    np.testing.assert_array_equal(posed.mesh.faces, rest.mesh.faces)
    assert posed.uv_map.shape == (2, 3, R, R) and posed.uv_mask.shape == (2, R, R)
    np.testing.assert_array_equal(posed.uv_mask, rest.panel_mask)  # output_mask="panel"
    assert set(prior.diagnostics["timings"]) == {"latent_fit", "rest_mesh", "uv_completion", "posed_mesh"}
    assert len(prior.diagnostics["guidance"].history) == 3
    assert result.rest is prior.rest  # no refinement: the final rest garment is the prior's


@pytest.fixture(scope="module")
def body_frame_bundle():
    """A tiny bundle whose prior works in the body frame (metadata frame=body)."""
    return tiny_bundle(R, isp_steps=60, frame="body")


def test_body_frame_prior_returns_the_world_frame(registry, body_frame_bundle):
    """A body-frame prior completes U~ in the body's frame and hands U^ back in the world's: with
    keep_observed the observed cells of U^ are U~ itself (a missing inverse transform would leave
    them rotated by the sample's view angle, 0.71 rad here)."""
    pipeline = _pipeline(registry, _fast_config(body_frame_bundle, keep_observed=True))
    stage = pipeline.stages["garment_prior"]
    assert stage.weights.frame == "body"
    result = pipeline.run(_context(FIXTURE / "shirt" / "000000.npz"))
    partial, posed = result.observations.partial_uv, result.prior.posed
    seen = np.asarray(partial.mask) & posed.uv_mask
    assert seen.sum() > 50
    got = np.moveaxis(posed.uv_map, 1, -1)[seen]
    want = np.moveaxis(np.asarray(partial.positions), 1, -1)[seen]
    np.testing.assert_allclose(got, want, atol=1e-4)
    with pytest.raises(InputError, match="body estimate") as exc:
        _fit(stage, partial, "shirt")
    _one_line(exc)


@pytest.fixture(scope="module")
def residual_bundle():
    """A tiny bundle whose prior models U minus the skinned rest garment (target=residual)."""
    return tiny_bundle(R, isp_steps=60, frame="body", target="residual")


@pytest.mark.parametrize("which", ["world", "body", "residual"])
def test_skinned_rest_start_stays_near_the_skinned_rest_garment(registry, bundle, body_frame_bundle,
                                                                residual_bundle, which):
    """start=skinned_rest: SDEdit from G_rest skinned to the body and moved onto U~. With a tiny
    strength the result stays at that guess (in the world frame also for a body-frame prior, and
    for a residual prior, whose zero residual is that guess); from noise it does not."""
    from dmap.disp.fit import skinned_rest_map
    from dmap.geometry.uvmap import blend_observations

    weights = {"world": bundle, "body": body_frame_bundle, "residual": residual_bundle}[which]
    inp = _context(FIXTURE / "skirt" / "000000.npz")
    errors = {}
    for start in ("skinned_rest", "noise"):
        pipeline = _pipeline(registry, _fast_config(weights, start=dict(kind=start, strength=0.02),
                                                    sampler=dict(num_steps=50)))
        result = pipeline.run(inp)
        partial, rest, posed = result.observations.partial_uv, result.prior.rest, result.prior.posed
        region = rest.panel_mask | np.asarray(partial.mask)
        guess = blend_observations(skinned_rest_map(rest.mesh, result.observations.body, region, R, 8, 50),
                                   np.asarray(partial.positions), np.asarray(partial.mask), region)
        inside = posed.uv_mask
        errors[start] = float(np.median(np.linalg.norm(posed.uv_map - guess, axis=1)[inside]))
        if start == "skinned_rest":
            assert "skinned_rest" in result.prior.diagnostics["timings"]
    # measured 3.4 vs 38 cm (world). The tiny residual prior is fitted on 4 fixture residuals of
    # 1.5-4 cm, far below those against the 60-step ISP's G_rest, which the sampler's clipping of
    # x0_hat to the normaliser's range cuts (5.3 vs 8.0 cm): only the order is asserted there.
    ratio = 0.8 if which == "residual" else 0.15
    assert errors["skinned_rest"] < ratio * errors["noise"], errors


def test_residual_prior_returns_positions_and_checks_its_metadata(registry, residual_bundle, tmp_path):
    """A residual prior adds the skinned G_rest back: with keep_observed the observed cells of U^
    are U~ itself (a missing or mis-framed base would leave them off by the skinned garment)."""
    import json

    from dmap.disp.bundle import load_disp_weights

    assert load_disp_weights(str(residual_bundle)).target == "residual"
    pipeline = _pipeline(registry, _fast_config(residual_bundle, keep_observed=True))
    result = pipeline.run(_context(FIXTURE / "trousers" / "000000.npz"))
    partial, posed = result.observations.partial_uv, result.prior.posed
    seen = np.asarray(partial.mask) & posed.uv_mask
    assert seen.sum() > 50 and np.isfinite(posed.mesh.vertices).all()
    got = np.moveaxis(posed.uv_map, 1, -1)[seen]
    want = np.moveaxis(np.asarray(partial.positions), 1, -1)[seen]
    np.testing.assert_allclose(got, want, atol=1e-4)
    assert "skinned_rest" in result.prior.diagnostics["timings"]
    # a residual prior whose metadata lacks the skinning settings: refused in one line
    from dmap.disp.bundle import MANIFEST, write_bundle

    cfg = json.loads((residual_bundle / "prior" / "config.json").read_text())
    cfg["metadata"].pop("skinning")
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    files = {str(p.relative_to(residual_bundle)): p for p in residual_bundle.rglob("*")
             if p.is_file() and p.name != MANIFEST}
    files["prior/config.json"] = tmp_path / "config.json"
    broken = write_bundle(tmp_path / "broken", files, {"name": "broken", "data": "tests/fixtures/synth"})
    with pytest.raises(ModelFileError, match="skinning") as exc:
        load_disp_weights(str(broken))
    _one_line(exc)


def test_anchored_isp_places_the_rest_garment_on_the_body():
    """An ISP with rest_anchor=joint puts G_rest at the body's anchor joint and needs the body."""
    import dataclasses

    from dmap.evaluate import observe_with_oracles
    from dmap.isp.anchor import rest_anchor_point

    b = tiny_bundle(R, isp_steps=40, rest_anchor="joint")
    prior = _make(_fast_config(b))
    s = _samples()[2]                                          # a shirt
    obs = observe_with_oracles([s], R, True)[0]
    with pytest.raises(InputError) as err:
        prior.fit_rest(obs.partial_uv, s.category)             # no body
    assert "rest_anchor=joint" in _one_line(err) and "shape" in _one_line(err)
    placed = prior.fit_rest(obs.partial_uv, s.category, body=obs.body).mesh
    # a taller body: the same garment, moved by the difference of the anchors
    params = dict(obs.body.params)
    shape = np.asarray(params["shape"], np.float64).copy()
    shape[4] = min(1.0, shape[4] + 0.3)                         # BodyShape.height
    taller = dataclasses.replace(obs.body, params=dict(params, shape=shape))
    moved = prior.fit_rest(obs.partial_uv, s.category, body=taller).mesh
    shift = rest_anchor_point(taller.params, s.category) - rest_anchor_point(params, s.category)
    assert shift[1] > 0.02
    np.testing.assert_allclose(moved.vertices - placed.vertices, np.broadcast_to(shift, placed.vertices.shape),
                               atol=1e-4)


# ------------------------------------------------------------------------- posed mesh from map
@pytest.mark.parametrize("category", CATEGORIES)
def test_posed_mesh_reproduces_a_rasterised_mesh(category):
    from dmap.geometry.garment import posed_mesh_from_uv_map
    from dmap.geometry.uvmap import rasterize_uv_map
    from dmap.synth.dataset import load_sample
    from dmap.synth.patterns import CATEGORY_SCALE

    s = load_sample(FIXTURE / category / "000000.npz")
    g = s.garment
    verts = s.garment_vertices
    res = 64
    uv_map, mask = rasterize_uv_map(g.panel_uv, g.panel_side, g.faces, verts[g.vertex_of_panel], res)
    rest = GarmentMeshData(category, s.rest_vertices.copy(), g.panel_uv, g.panel_side.astype(np.int64),
                           g.faces, g.vertex_of_panel)
    posed = posed_mesh_from_uv_map(rest, uv_map, mask)
    err = np.linalg.norm(posed.vertices - verts, axis=1)
    cell = CATEGORY_SCALE[category] * 2.0 / res  # metres of fabric per UV-map cell
    # Interior vertices are exact up to the piecewise-linear mesh; boundary vertices are extrapolated.
    # The open shirt's centre-front opening is 2 cells wide at R = 64 and its hem curls (worst vertex: 1.4 cells).
    assert np.quantile(err, 0.95) < 0.75 * cell, (np.quantile(err, 0.95), cell)
    assert err.max() < 1.5 * cell and err.mean() < 0.25 * cell, (err.max(), err.mean(), cell)
    nearest = posed_mesh_from_uv_map(rest, uv_map, mask, boundary="nearest")
    assert err.mean() < np.linalg.norm(nearest.vertices - verts, axis=1).mean()
    np.testing.assert_array_equal(posed.faces, rest.faces)
    assert len(posed.vertices) == len(rest.vertices)


def test_posed_mesh_rejects_nan_and_empty_maps():
    from dmap.geometry.garment import posed_mesh_from_uv_map

    s = _samples()[2]
    g = s.garment
    rest = GarmentMeshData(s.category, s.rest_vertices.copy(), g.panel_uv, g.panel_side.astype(np.int64),
                           g.faces, g.vertex_of_panel)
    uv_map, mask = s.uv_map(R)
    bad = uv_map.copy()
    i, j = np.argwhere(mask[0])[0]
    bad[0, :, i, j] = np.nan
    with pytest.raises(InputError, match="NaN") as e:
        posed_mesh_from_uv_map(rest, bad, mask)
    _one_line(e)
    with pytest.raises(InputError, match="empty") as e:
        posed_mesh_from_uv_map(rest, uv_map, np.zeros_like(mask))
    _one_line(e)
    half = mask.copy()
    half[1] = False
    with pytest.raises(InputError, match="back panel") as e:
        posed_mesh_from_uv_map(rest, uv_map, half)
    _one_line(e)
    # NaN outside the mask is ignored
    nan_out = np.where(mask[:, None], uv_map, np.nan).astype(np.float32)
    out = posed_mesh_from_uv_map(rest, nan_out, mask)
    assert np.isfinite(out.vertices).all()


# ---------------------------------------------------------------------------------- errors
def test_missing_bundle_one_line(tmp_path):
    for location in (str(tmp_path / "nowhere"), "builtin://weights/disp-does-not-exist"):
        with pytest.raises(ModelFileError) as e:
            _make(_fast_config(location))
        msg = _one_line(e)
        assert msg.startswith(f"no DISP weights at {location}: train them with dmap-train")
        assert "garment_prior.weights=<folder>" in msg


def test_tampered_bundle_one_line(bundle, tmp_path):
    copy = tmp_path / "tampered"
    shutil.copytree(bundle, copy)
    target = copy / "prior" / "model.safetensors"
    target.chmod(0o644)
    data = bytearray(target.read_bytes())
    data[-1] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="does not match its sha256") as e:
        _make(_fast_config(copy))
    _one_line(e)


def test_wrong_resolution_one_line(registry, bundle, prior):
    from dmap.pipeline import Pipeline, PipelineSettings
    from dmap.types import PartialUVMap

    pos = np.full((2, 3, 16, 16), -1.0, np.float32)
    mask = np.zeros((2, 16, 16), bool)
    mask[:, 4:12, 4:12] = True
    pos[:, :, 4:12, 4:12] = 0.5
    with pytest.raises(InputError) as e:
        _fit(prior, PartialUVMap(pos, mask), "skirt")
    msg = _one_line(e)
    assert "R=16" in msg and f"R={R}" in msg
    # the prior declares the resolution of its bundle; the pipeline adopts it and refuses another
    assert prior.uv_resolution == R
    stages = dict(_pipeline(registry, _fast_config(bundle)).stages)
    assert Pipeline(stages, PipelineSettings()).settings.uv_resolution == R
    with pytest.raises(ConfigError) as e:
        Pipeline(stages, PipelineSettings(uv_resolution=64))
    msg = _one_line(e)
    assert "pipeline.uv_resolution=64" in msg and f"R={R}" in msg


def test_bad_setting_and_unknown_category(bundle, prior, monkeypatch):
    from dmap.types import PartialUVMap

    with pytest.raises(ConfigError, match="garment_prior.guidance.mode") as e:
        _fast_config(bundle, guidance=dict(mode="fast"))
    _one_line(e)
    monkeypatch.setattr(prior.weights, "categories", ("skirt",))
    uv_map, mask = _samples()[2].uv_map(R)
    with pytest.raises(InputError, match="do not cover category 'shirt'") as e:
        _fit(prior, PartialUVMap(uv_map, mask), "shirt")
    _one_line(e)


def test_nan_from_the_sampler_is_a_numerical_error(prior, monkeypatch):
    import torch

    import dmap.disp.completion as completion
    from dmap.types import PartialUVMap

    def diverged(*args, **kwargs):
        mask = torch.as_tensor(args[3])
        return torch.full((2, 3, R, R), float("nan")), mask, None

    monkeypatch.setattr(completion, "complete_uv_map", diverged)
    uv_map, mask = _samples()[0].uv_map(R)
    with pytest.raises(NumericalError, match="NaN") as e:
        _fit(prior, PartialUVMap(uv_map, mask), "skirt")
    _one_line(e)


# ------------------------------------------------------------------------------ import cost
def test_dmap_plugins_lists_disp_without_torch(cli_env):
    code = ("import sys; sys.argv=['dmap-plugins', '--stage', 'garment_prior']; "
            "from dmap.cli.plugins import main; main(); "
            "assert 'dmap_plugins.disp' in sys.modules; "
            "heavy=[m for m in ('torch','onnxruntime','hydra','warp','newton','diffusers') if m in sys.modules]; "
            "assert not heavy, heavy")
    out = subprocess.run([sys.executable, "-c", code], env=cli_env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "disp  [dmap]" in out.stdout and "guidance: GuidanceConfig = GuidanceConfig(mode='jacobian_free'" in out.stdout


def test_reconstruct_without_weights_fails_in_one_line(tmp_path, cli_env):
    from conftest import script

    out = subprocess.run([script("dmap-reconstruct"), "garment_prior=disp",
                          "garment_prior.weights=builtin://weights/not-shipped", f"output_dir={tmp_path / 'out'}",
                          f"hydra.run.dir={tmp_path / 'run'}"], env=cli_env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last == ("dmap: error: no DISP weights at builtin://weights/not-shipped: train them with dmap-train "
                    "(docs/training.md) or set garment_prior.weights=<folder>"), out.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("which", ["world", "residual"])
def test_silhouette_guidance_keeps_the_garment_inside_the_masks(registry, bundle, residual_bundle, which):
    """guidance.silhouette_weight > 0: the free-space term moves the completed garment towards the inside of
    the observed garment masks, through the prior's frame and residual base back to the world."""
    import torch

    from dataclasses import replace

    from dmap.geometry.silhouette import SilhouetteDistance
    from dmap.types import RunContext

    weights = {"world": bundle, "residual": residual_bundle}[which]
    inp = _context(FIXTURE / "trousers" / "000000.npz")
    outside = {}
    for w in (0.0, 2.0):
        pipeline = _pipeline(registry, _fast_config(weights, sampler=dict(num_steps=10),
                                                    guidance=dict(silhouette_weight=w)))
        result = pipeline.run(inp)
        obs = result.observations
        assert set(obs.silhouettes) == {"front", "back"} and obs.camera is not None
        sil = SilhouetteDistance(obs.camera, obs.silhouettes)
        verts = torch.as_tensor(np.asarray(result.prior.posed.mesh.vertices, np.float64))
        outside[w] = float(sil(verts).mean())
        guidance = result.prior.diagnostics["guidance"]
        assert len(guidance.silhouette_history) == (10 if w else 0)
    # measured (mean vertex distance outside the masks): world 1.22 -> 0.25 cm, residual
    # 0.027 -> 0.004 cm
    assert outside[2.0] < 0.6 * outside[0.0], outside
    # without garment masks the setting is refused in one line
    prior = pipeline.stages["garment_prior"]
    empty = np.zeros_like(obs.mapping.mask_front)
    with pytest.raises(InputError, match="silhouette_weight") as e:
        prior.fit(replace(obs, mapping=replace(obs.mapping, mask_front=empty, mask_back=empty)), RunContext(inp.input))
    _one_line(e)
    with pytest.raises(InputError, match="silhouette_weight") as e:
        _fit(prior, obs.partial_uv, "trousers", obs.body)  # nor without the camera and masks
    _one_line(e)


def _short_trousers(registry, bundle):
    """The fixture trousers with masks cut at the height of the median observed cell and the cells
    below it dropped from M~: the latent fit grows legs that the cut masks call free space.

    Returns:
        ``(observations, context, keep, silhouettes)``: the cut observations (their U~ and M~ and
        garment masks cut), the run context, the cut M~ and the cut garment masks.
    """
    from dataclasses import replace

    import torch

    from dmap.types import PartialUVMap

    run = _context(FIXTURE / "trousers" / "000000.npz")
    obs = _pipeline(registry, _fast_config(bundle)).run(run).observations
    full = obs.partial_uv
    mask = np.asarray(full.mask, bool)
    pos = np.asarray(full.positions, np.float32).copy()
    cells = torch.as_tensor(pos.transpose(0, 2, 3, 1)[mask])
    rows = obs.camera.project(cells, "front")[0][:, 1].numpy()
    cut = int(np.median(rows))
    keep = mask.copy()
    keep[mask] = rows < cut - 1
    pos[~keep[:, None].repeat(3, 1)] = -1.0
    sils = {}
    for view, m in obs.silhouettes.items():
        m = np.asarray(m, bool).copy()
        m[cut:] = False
        sils[view] = m
    mapping = replace(obs.mapping, mask_front=sils["front"], mask_back=sils["back"])
    return replace(obs, partial_uv=PartialUVMap(pos, keep), mapping=mapping), run, keep, sils


def test_silhouette_carving_cuts_fabric_in_free_space(registry, bundle):
    """carving.distance > 0: the pattern loses the fabric that G places outside every view's mask.

    On the short trousers (``_short_trousers``) carving refits the grown legs away. The observed
    cells stay, and U^ stays defined on every cell of the new M."""
    import torch

    from dmap.geometry.silhouette import SilhouetteDistance

    obs, run, keep, sils = _short_trousers(registry, bundle)
    sil = SilhouetteDistance(obs.camera, sils)

    free, panel, carved = {}, {}, {}
    runs = {"off": dict(distance=0.0), "unguarded": dict(distance=0.005, trade=1e9),
            "guarded": dict(distance=0.005, trade=0.0)}
    for name, settings in runs.items():
        prior = _make(_fast_config(bundle, carving=dict(rounds=3, **settings)))
        result = prior.fit(obs, run)
        rest, posed = result.rest, result.posed
        v = np.asarray(posed.mesh.vertices)
        centroids = torch.as_tensor(v[np.asarray(posed.mesh.mesh_faces)].mean(1), dtype=torch.float32)
        free[name] = float((sil(centroids, reduce="min") > 0.005).float().mean())
        panel[name], carved[name] = rest.panel_mask, result.diagnostics["carved"]
        np.testing.assert_array_equal(posed.uv_mask, rest.panel_mask)
        np.testing.assert_array_equal(posed.mesh.faces, rest.mesh.faces)
        assert (np.asarray(posed.uv_map).transpose(0, 2, 3, 1)[~posed.uv_mask] == -1.0).all()
        assert ("carve" in result.diagnostics["timings"]) == (name != "off")
        assert (carved[name] is None) == (name == "off")
    c = carved["unguarded"]
    assert c.any() and not (c & keep).any()  # observed cells are never carved
    assert (panel["unguarded"] & c).sum() < 0.5 * c.sum()  # the refit honours most of them
    # the tiny ISP (4 fixture garments) has no short trousers, so only part of the legs can go,
    # and without the guard the weight-10 refit gives up observed cells for it (173 of 237 kept,
    # measured); with carving.trade = 0 none that the first pattern covered is given up
    assert free["off"] > 0.05, free  # the grown legs
    assert free["unguarded"] < 0.9 * free["off"], free
    covered = {name: int((m & keep).sum()) for name, m in panel.items()}
    assert covered["guarded"] >= covered["off"] > covered["unguarded"], covered


def test_silhouette_cut_follows_the_masks(registry, bundle):
    """carving.cut > 0: G_rest is meshed again from the SDF raised to the free-space distance, so the
    grown legs of the short trousers are cut at the masks' edge without a refit; the centres of the
    observed cells stay in M, z* is unchanged and U^ is defined on every cell of the cut M."""
    import torch

    from dmap.geometry.silhouette import SilhouetteDistance

    obs, run, keep, sils = _short_trousers(registry, bundle)
    sil = SilhouetteDistance(obs.camera, sils)
    free, results = {}, {}
    for name, level in (("off", 0.0), ("cut", 0.003)):
        prior = _make(_fast_config(bundle, keep_observed=True, carving=dict(cut=level)))
        result = results[name] = prior.fit(obs, run)
        v = torch.as_tensor(np.asarray(result.posed.mesh.vertices), dtype=torch.float32)
        free[name] = float((sil(v, reduce="min") > 0.006).float().mean())
        assert ("cut" in result.diagnostics["timings"]) == (name == "cut")
        assert (result.diagnostics["cut"] is None) == (name == "off")
    rest, posed = results["cut"].rest, results["cut"].posed
    removed = results["cut"].diagnostics["cut"]
    assert removed.any() and not (removed & keep).any() and not (rest.panel_mask & removed).any()
    assert (rest.panel_mask & keep).sum() == (results["off"].rest.panel_mask & keep).sum()
    np.testing.assert_array_equal(rest.latent, results["off"].rest.latent)
    np.testing.assert_array_equal(posed.uv_mask, rest.panel_mask & results["off"].posed.uv_mask)
    np.testing.assert_array_equal(posed.mesh.faces, rest.mesh.faces)
    assert (np.asarray(posed.uv_map).transpose(0, 2, 3, 1)[~posed.uv_mask] == -1.0).all()
    # measured: 48% -> 5.6% of the vertices (keep_observed: the 3-step completion of the tiny prior
    # would otherwise move observed cells, whose centres are never cut, far into free space)
    assert free["off"] > 0.05, free  # the grown legs
    assert free["cut"] < 0.25 * free["off"], free
    with pytest.raises(ConfigError, match="garment_prior.carving.cut"):
        _fast_config(bundle, carving=dict(cut=-1.0))


def test_free_space_occlusion_ignores_views_where_the_body_hides_the_point(registry, bundle):
    """free_space_occlusion: the prior's free-space distance takes the body estimate's depth
    images, so fabric behind the body (here: the body's own far side, hidden in the front view
    outside the garment mask) is not free space for that view; carving and the cut then take the
    maximum over the views instead of the minimum."""
    import torch

    from dmap.disp.fit import outside as _outside
    from dmap.disp.fit import silhouette_distance as _silhouette_distance

    obs = _pipeline(registry, _fast_config(bundle)).run(_context(FIXTURE / "trousers" / "000000.npz")).observations
    body, camera = obs.body, obs.camera
    front = {"front": obs.silhouettes["front"]}
    plain, occluded = _silhouette_distance(camera, front), _silhouette_distance(camera, front, body)
    assert set(occluded.occluder_depth) == {"front"} and not plain.occluder_depth
    # body vertices on the far side of the body, over body pixels that the garment does not cover
    v = torch.as_tensor(np.asarray(body.vertices), dtype=torch.float32)
    pix, depth = camera.project(v, "front")
    h, w = np.asarray(body.depth_front).shape
    col, row = pix[:, 0].floor().long(), pix[:, 1].floor().long()
    in_image = (col >= 0) & (col < w) & (row >= 0) & (row < h)  # the camera frames the garment
    col, row = col.clamp(0, w - 1), row.clamp(0, h - 1)
    body_depth = torch.as_tensor(np.asarray(body.depth_front, np.float32))[row, col]
    garment = torch.as_tensor(np.asarray(obs.silhouettes["front"], bool))[row, col]
    hidden = in_image & (body_depth > 0) & (depth > body_depth + 0.03) & ~garment
    assert int(hidden.sum()) > 20  # 47 here
    far = plain(v[hidden])
    assert float((far > 0.01).float().mean()) > 0.5      # without occlusion: free space
    assert float(occluded(v[hidden]).abs().max()) == 0.0  # with it: the view says nothing
    # a point in front of the body where the garment is not is free space either way
    near = v[hidden].clone()
    near[:, 2] = camera.z_front - 0.01  # 1 cm from the (orthographic) front camera
    np.testing.assert_allclose(occluded(near).numpy(), plain(near).numpy(), atol=1e-6)
    # carving and the cut: min over the views without occluders, max with them
    both = _silhouette_distance(camera, obs.silhouettes, body)
    pts = v[hidden]
    np.testing.assert_allclose(_outside(both, pts).numpy(), both(pts, reduce="max").numpy())
    plain_both = _silhouette_distance(camera, obs.silhouettes)
    np.testing.assert_allclose(_outside(plain_both, pts).numpy(), plain_both(pts, reduce="min").numpy())
