"""Linear-blend skinning of rest garments and the ``isp_skinning`` garment prior (the ISP baseline)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dmap.errors import ConfigError, InputError
from dmap.evaluate import score
from dmap.geometry.skinning import dense_weights, garment_skinning_weights, skin

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"
CATEGORIES = ("skirt", "trousers", "shirt", "open_shirt")


def _toy(seed=0, V=50, J=5):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(V, 3))
    w = rng.random((V, J))
    return v, w / w.sum(1, keepdims=True)


def _rigid(rng):
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def test_identity_transforms_return_the_input():
    v, w = _toy()
    assert np.allclose(skin(v, w, np.tile(np.eye(4), (5, 1, 1))), v, atol=1e-12)


def test_a_common_translation_translates_and_a_common_rigid_motion_moves_rigidly():
    v, w = _toy()
    T = np.tile(np.eye(4), (5, 1, 1))
    T[:, :3, 3] = (0.1, -0.2, 0.3)
    assert np.allclose(skin(v, w, T), v + (0.1, -0.2, 0.3), atol=1e-12)
    R = _rigid(np.random.default_rng(1))
    assert np.allclose(skin(v, w, np.tile(R, (5, 1, 1))), v @ R[:3, :3].T + R[:3, 3], atol=1e-10)


def test_source_transforms_unpose_before_posing():
    rng = np.random.default_rng(2)
    v_bind, w = _toy(3)
    S = np.stack([_rigid(rng) for _ in range(5)])
    T = np.stack([_rigid(rng) for _ in range(5)])
    v_src = skin(v_bind, w, S)
    assert np.allclose(skin(v_src, w, T, source_transforms=S), skin(v_bind, w, T), atol=1e-9)
    assert np.allclose(skin(v_src, w, S, source_transforms=S), v_src, atol=1e-9)


def test_sparse_and_dense_weights_agree():
    idx = np.array([[0, 2], [1, 1], [3, 0]])
    wts = np.array([[0.25, 0.75], [0.5, 0.5], [1.0, 0.0]])
    d = dense_weights((idx, wts), 4)
    assert np.allclose(d, [[0.25, 0, 0.75, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    with pytest.raises(InputError):
        dense_weights((idx, wts), 2)


def _grid(n=12):
    """An n x n sheet in the plane z = 0.1 and its faces."""
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    v = np.stack([x.ravel(), y.ravel(), np.full(n * n, 0.1)], 1)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def test_weights_are_normalised_transferred_and_diffused():
    garment, faces = _grid()
    body = garment.copy()
    body[:, 2] = 0.0
    left = body[:, 0] < 0
    body_w = np.stack([left, ~left], 1).astype(float)  # two bones: the left and the right half
    w0 = garment_skinning_weights(garment, body, body_w, k=1)
    assert np.allclose(w0.sum(1), 1) and np.array_equal(w0, body_w)  # nearest body vertex, exactly
    w = garment_skinning_weights(garment, body, (np.argmax(body_w, 1)[:, None], np.ones((len(body), 1))),
                                 k=4, smoothing=20, faces=faces, num_bones=2)
    assert np.allclose(w.sum(1), 1) and (w >= 0).all()
    middle = np.abs(garment[:, 0]) < 0.1
    assert np.all((w[middle, 0] > 0.25) & (w[middle, 0] < 0.75))  # blended across the split...
    assert np.all(w[garment[:, 0] < -0.9, 0] > 0.8)  # ...but each side still follows its bone
    masked = garment_skinning_weights(garment, body, body_w, k=3, body_mask=~left)
    assert np.allclose(masked[:, 1], 1)  # only the allowed body vertices lend weights
    with pytest.raises(InputError, match="faces"):
        garment_skinning_weights(garment, body, body_w, smoothing=3)


# -- with anny (low-res body) ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def low_model():
    from dmap.body import BodyModel

    return BodyModel("low")


def test_body_skinning_reproduces_the_posed_body(low_model):
    from dmap.geometry.skinning import body_skinning
    from dmap.body import POSE_BONES, BodyShape

    shape = BodyShape(gender=0.2, height=0.6)
    pose = np.zeros((len(POSE_BONES), 3), np.float32)
    pose[POSE_BONES.index("upperleg01.L")] = (0.8, 0.0, 0.2)
    pose[POSE_BONES.index("spine03")] = (0.0, 0.4, 0.0)
    pose[POSE_BONES.index("root")] = (0.0, 0.7, 0.0)
    s = body_skinning(low_model, shape, pose)
    assert np.allclose(s.rest_vertices, low_model.vertices(shape), atol=1e-5)
    assert np.allclose(s.posed_vertices, low_model.vertices(shape, pose), atol=1e-5)
    posed = skin(s.rest_vertices, s.weights, s.posed_transforms, source_transforms=s.rest_transforms)
    assert np.abs(posed - s.posed_vertices).max() < 1e-5  # unposing then posing is exact for the body


@pytest.mark.parametrize("category", CATEGORIES)
def test_skinned_rest_garment_is_close_to_the_ground_truth(category, low_model):
    from dmap.geometry.skinning import body_skinning, skin_garment
    from dmap.metrics import chamfer_distance_cm
    from dmap.geometry.frames import rotation_y
    from dmap.synth.dataset import load_sample

    sample = load_sample(FIXTURE / category / "000000.npz")
    assert sample.body_params["resolution"] == "low"
    s = body_skinning(low_model, sample.body_params["shape"], sample.body_params["pose"])
    faces = sample.garment.mesh_faces
    posed = skin_garment(sample.rest_vertices, faces, s, k=8, smoothing=50) @ rotation_y(sample.view_angle).T
    cd = chamfer_distance_cm((posed, faces), (sample.garment_vertices, faces))
    assert cd < 2.0, cd  # fixture poses are mild: 0.3-0.8 cm here (skirt: drape dynamics skinning lacks)


def test_prior_rejects_unavailable_rest_sources(tmp_path):
    from dmap.errors import ModelFileError
    from dmap_plugins.skinning import IspSkinningConfig, IspSkinningPrior

    with pytest.raises(ModelFileError, match="no DISP weights") as info:
        IspSkinningPrior(IspSkinningConfig(rest_from="isp", weights=str(tmp_path / "none")))
    assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="rest_from"):
        IspSkinningPrior(IspSkinningConfig(rest_from="nope"))


@pytest.mark.parametrize("prior_name", ["isp_skinning", "nearest_fill"])
def test_baselines_with_the_isp_pattern_need_no_ground_truth(prior_name):
    """rest_from=isp: the shipped bundle's ISP fits the pattern to M~, so neither baseline reads the
    sample's ground truth (the run context has none here) and both stay close to the garment."""
    from dmap.evaluate import observe_with_oracles
    from dmap.registry import build_registry
    from dmap.synth.dataset import load_sample
    from dmap.types import RunContext

    registry = build_registry(autoload=False)
    entry = registry.get("garment_prior", prior_name)
    prior = entry.factory(entry.config_class(name=prior_name, rest_from="isp", threads=1))
    truth = load_sample(FIXTURE / "shirt" / "000000.npz")
    observations = observe_with_oracles([truth], 64)[0]  # the oracles read the truth; the prior must not
    result = prior.fit(observations, RunContext(truth.to_input()))
    assert result.rest.latent.shape[0] > 1  # z*, not the oracle's placeholder
    metrics = score(result.posed.mesh, truth)
    assert np.isfinite(list(metrics.values())).all()
    assert metrics["chamfer_cm"] < 4.0 and metrics["iou"] > 0.7, metrics


def test_isp_only_experiment_runs_end_to_end():
    from dmap.cli.config import compose
    from dmap.io import load_context
    from dmap.pipeline import Pipeline
    from dmap.registry import build_registry

    registry = build_registry(autoload=False)
    cfg = compose("reconstruct", ["experiment=isp_only"], registry)
    assert cfg.garment_prior.name == "isp_skinning"
    assert cfg.body_refiner.name == "none" and cfg.garment_refiner.name == "none"
    pipeline = Pipeline.from_config(cfg, registry)
    run = load_context(FIXTURE / "skirt" / "000000.npz")
    result = pipeline.run(run)
    assert result.prior.posed.uv_map is None
    assert result.prior.rest.latent.shape[0] > 1  # rest_from=isp: G_rest from z*, its own topology
    metrics = score(result.garment.mesh, run.ground_truth)
    assert np.isfinite(list(metrics.values())).all()
    assert metrics["chamfer_cm"] < 2.5 and metrics["iou"] > 0.7  # ISP rest garment: 1.6 cm, 0.82 here


def test_plugin_import_is_cheap():
    code = ("import sys, dmap_plugins.skinning, dmap.geometry.skinning; "
            "bad = [m for m in ('torch', 'anny', 'warp', 'hydra') if m in sys.modules]; "
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_skin_rest_garment_needs_anny_parameters():
    from types import SimpleNamespace

    from dmap.errors import InputError
    from dmap.geometry.skinning import skin_rest_garment

    with pytest.raises(InputError, match="'shape' and 'pose'"):
        skin_rest_garment(SimpleNamespace(category="skirt"), SimpleNamespace(params={"betas": 0}))
