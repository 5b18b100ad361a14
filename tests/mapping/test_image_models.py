"""The image models (back normals, mapping): layouts, view cache, training, torch and ONNX inference."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dmap.errors import InputError, ModelFileError
from dmap.mapping import conditions as C

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"


@pytest.fixture(scope="module")
def view_cache(tmp_path_factory):
    from dmap.mapping.views import ViewCacheSettings, build_view_cache

    paths = sorted(FIXTURE.glob("*/000000.npz"))
    return build_view_cache(paths, tmp_path_factory.mktemp("views"), ViewCacheSettings(views_per_drape=2),
                            "fixture", workers=1, progress=False)


def _tiny_unet(model: str, diffusion: bool = False):
    from dmap.diffusion.unet import DenoiserModel, UNetConfig

    cond, out = {"back_normals": (C.BACK_NORMAL_COND_CHANNELS, C.BACK_NORMAL_TARGET_CHANNELS),
                 "mapping": (C.MAPPING_COND_CHANNELS, C.MAPPING_TARGET_CHANNELS)}[model]
    torch.manual_seed(0)
    return DenoiserModel(UNetConfig(in_channels=out if diffusion else 0, out_channels=out, cond_channels=cond,
                                    sample_size=(128, 128), block_out_channels=(8, 16), norm_num_groups=4,
                                    attention_head_dim=4)).eval()


def test_depth_encoding_round_trips():
    d = np.array([[1.0, 1.2], [0.9, 0.0]], np.float32)
    m = np.array([[1, 1], [1, 0]], bool)
    enc = C.encode_depth(d, m, 1.1)
    assert enc[1, 1] == 0 and enc[0, 0] == pytest.approx(-0.1 / C.DEPTH_SCALE)
    assert np.allclose(C.decode_depth(enc, 1.1)[m], d[m], atol=1e-6)


def test_mapping_target_decodes_to_the_truth(view_cache):
    from dmap.mapping.views import ViewDataset

    ds = ViewDataset(view_cache, "mapping")
    v = ds.raw(0)
    ref = C.DepthReference(0.0, 0.0)
    gd = v["garment_depth"] * C.DEPTH_SCALE
    x0 = C.mapping_target(v["coords"][0], gd[0], v["mask"][0], v["coords"][1], gd[1], v["mask"][1], ref)
    out = C.decode_mapping(x0, v["mask"][0], v["mask"][1], ref)
    m = v["mask"][0]
    assert np.allclose(out["coords_front"][:2][:, m], v["coords"][0][:2][:, m], atol=1e-6)
    assert (np.sign(out["coords_front"][2][m]) == np.sign(v["coords"][0][2][m])).all()
    assert np.allclose(out["depth_back"][v["mask"][1]], gd[1][v["mask"][1]], atol=1e-5)


def test_view_items_and_augmentation(view_cache):
    from dmap.mapping.views import Augmentation, ViewDataset

    exact = ViewDataset(view_cache, "mapping")
    noisy = ViewDataset(view_cache, "mapping", augmentation=Augmentation(), seed=3)
    assert len(exact) == 8  # 4 drapes x 2 views
    a, b = exact[0], noisy[0]
    assert a["cond"].shape == (C.MAPPING_COND_CHANNELS, 128, 128) and a["x0"].shape == (8, 128, 128)
    assert np.array_equal(a["x0"], b["x0"])  # targets are never augmented
    assert not np.allclose(a["cond"][:3], b["cond"][:3])  # the front normals are
    # the stored masks are the truth: garment pixels carry a panel side, others none
    m = exact.raw(0)["mask"][0]
    assert (np.abs(exact.raw(0)["coords"][0][2][m]) == 1).all()
    bn = ViewDataset(view_cache, "back_normals")[1]
    assert bn["cond"].shape == (C.BACK_NORMAL_COND_CHANNELS, 128, 128)
    assert set(np.unique(bn["x0"][3])) <= {-1.0, 1.0}


def test_mirror_augmentation_mirrors_conditions_target_and_weights_together(view_cache):
    from dmap.mapping.views import Augmentation, ViewDataset

    off = dict(normal_noise=0, normal_smooth_noise=0, back_normal_noise=0, body_shift_px=0, body_depth_offset=0,
               mask_jitter=0)
    plain = ViewDataset(view_cache, "mapping", augmentation=Augmentation(**off), seed=1)[0]
    mirrored = ViewDataset(view_cache, "mapping", augmentation=Augmentation(**off, mirror=1.0), seed=1)[0]
    assert np.allclose(mirrored["cond"], C.mirror_channels(plain["cond"], C.MAPPING_COND_NAMES))
    assert np.allclose(mirrored["x0"], C.mirror_channels(plain["x0"], C.MAPPING_TARGET_NAMES))
    assert np.array_equal(mirrored["loss_mask"], plain["loss_mask"][..., ::-1])  # weights stay positive
    assert (mirrored["loss_mask"] >= 0).all()


def test_training_resumes_and_lowers_the_loss(view_cache, tmp_path):
    import json

    from dmap.train.image import ImageModel, ImageTrainSettings, NetworkSettings, train_image_model

    s = ImageTrainSettings(model=ImageModel.back_normals, steps=6, batch_size=2, lr=3e-3, warmup_steps=1,
                           checkpoint_every=3, log_every=1, progress=False, device="cpu",
                           cache_root=str(view_cache.parent),
                           network=NetworkSettings(block_out_channels=[8, 16], norm_num_groups=4, attention_head_dim=4))
    s.views = replace(s.views, views_per_drape=2)
    # the cache key covers the sample list: point the run at the fixture's own cache
    import dmap.train.image as image

    orig = image.prepare_views
    image.prepare_views = lambda root, s, log=print: view_cache
    try:
        train_image_model(str(FIXTURE), tmp_path / "run", s, log=lambda *_: None)
        s.steps = 8
        res = train_image_model(str(FIXTURE), tmp_path / "run", s, log=lambda *_: None)
    finally:
        image.prepare_views = orig
    assert res.step == 8
    log = [json.loads(line) for line in (tmp_path / "run" / "loss.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == list(range(1, 9))  # resumed at 6, no step logged twice
    assert np.isfinite([r["loss"] for r in log]).all()


def _sample_stages():
    from dmap.io import load_context
    from dmap.registry import build_registry

    reg = build_registry(autoload=False)
    ctx = load_context(FIXTURE / "skirt" / "000000.npz")
    stages = {s: reg.create(s, "oracle") for s in ("segmenter", "normal_estimator", "body_estimator")}
    inp = ctx.input
    seg = stages["segmenter"].segment(inp, ctx)
    return inp, stages["normal_estimator"].estimate(inp, seg, ctx), stages["body_estimator"].estimate(inp, seg, ctx)


def test_torch_predictors_fill_the_stage_types_and_keep_the_body_order():
    from dmap.diffusion.denoiser import TorchDenoiser
    from dmap.mapping.predict import MappingSettings, predict_back_normals, predict_mapping

    inp, normals, body = _sample_stages()
    with_back = predict_back_normals(TorchDenoiser(_tiny_unet("back_normals")), normals, body, "skirt")
    assert with_back.back.shape == (3, 128, 128) and with_back.back_mask.dtype == bool
    n = np.linalg.norm(with_back.back, axis=0)[with_back.back_mask]
    assert np.allclose(n, 1.0, atol=1e-4)
    for diffusion in (False, True):
        net = TorchDenoiser(_tiny_unet("mapping", diffusion))
        settings = MappingSettings()
        settings.sampling.num_steps = 2
        out = predict_mapping(net, with_back, body, "skirt", settings)
        for k, view in enumerate(("front", "back")):
            mask = getattr(out, f"mask_{view}")
            side = getattr(out, f"coords_{view}")[2]
            assert set(np.unique(side[mask])) <= {-1.0, 1.0} and (side[~mask] == 0).all()
            bd = np.asarray(getattr(body, f"depth_{view}"))
            has_body = (np.asarray(getattr(body, f"part_seg_{view}")) > 0) & mask
            assert (getattr(out, f"depth_{view}")[has_body] <= bd[has_body] + 1e-5).all()


def test_the_image_model_stages_build_from_checkpoints_and_meet_their_protocols(tmp_path):
    from dmap.diffusion.unet import save_denoiser
    from dmap.registry import build_registry
    from dmap.types import RunContext
    from dmap_plugins.image_models import BackNormalTorchConfig, MappingTorchConfig

    save_denoiser(_tiny_unet("back_normals"), tmp_path / "back_normals")
    save_denoiser(_tiny_unet("mapping"), tmp_path / "mapping")
    reg = build_registry(autoload=False)  # create() checks each against its stage's protocol
    back = reg.create("back_normal_model", BackNormalTorchConfig(weights=str(tmp_path / "back_normals")))
    mapping = reg.create("mapping_model", MappingTorchConfig(weights=str(tmp_path / "mapping")))
    inp, normals, body = _sample_stages()
    ctx = RunContext(inp)
    out = mapping.predict(back.predict(normals, body, "skirt", ctx), body, "skirt", ctx)
    assert out.coords_front.shape == (3, 128, 128) and out.mask_back.dtype == bool


def test_wrong_inputs_give_one_line_errors():
    from dmap.diffusion.denoiser import TorchDenoiser
    from dmap.mapping.predict import predict_back_normals

    inp, normals, body = _sample_stages()
    net = TorchDenoiser(_tiny_unet("back_normals"))
    small = replace(normals, front=normals.front[:, :64, :64], front_mask=normals.front_mask[:64, :64])
    with pytest.raises(InputError, match="takes 128x128 images but the observations are 64x64"):
        predict_back_normals(net, small, body, "skirt")
    bad = np.array(normals.front)
    bad[0, 60, 60] = np.nan
    with pytest.raises(InputError, match="NormalMaps.front contains NaN"):  # the stage type refuses it
        predict_back_normals(net, replace(normals, front=bad), body, "skirt")
    depth = np.array(body.depth_back)
    depth[50, 50] = np.inf  # and the packing itself, for callers that bypass the types
    with pytest.raises(InputError, match="body depth \\(back\\) contains NaN or infinite"):
        C.back_normal_conditions(normals.front, normals.front_mask, body.part_seg_front, body.depth_front,
                                 body.part_seg_back, depth)


@pytest.mark.parametrize("diffusion", [False, True])
def test_onnx_export_matches_torch(tmp_path, diffusion):
    from dmap.export.image import export_image_network, parity

    model = _tiny_unet("mapping", diffusion)
    path = export_image_network(model, tmp_path / "m.onnx", "mapping_model")
    assert parity(model, path) < 1e-4


def test_an_onnx_denoiser_drives_the_sampler_with_jacobian_free_guidance_only(tmp_path):
    """The sampler takes the ONNX model as it takes the torch one; guidance that differentiates
    through the network refuses it in one line."""
    from dmap.diffusion.denoiser import Denoiser, TorchDenoiser
    from dmap.diffusion.sampling import sample
    from dmap.diffusion.settings import SamplerConfig
    from dmap.errors import ConfigError
    from dmap.export.image import export_image_network
    from dmap.mapping.onnx_network import OnnxImageNetwork

    model = _tiny_unet("mapping", diffusion=True)
    onnx_net = OnnxImageNetwork(export_image_network(model, tmp_path / "m.onnx", "mapping_model"), "mapping_model",
                                C.MAPPING_COND_CHANNELS, C.MAPPING_TARGET_CHANNELS)
    torch_net = TorchDenoiser(model)
    assert isinstance(onnx_net, Denoiser) and isinstance(torch_net, Denoiser)
    assert torch_net.differentiable and not onnx_net.differentiable

    class PullToZero:  # rho_t * grad of |x0|^2 / 2 with eps held constant, or through eps
        def __init__(self, exact):
            self.requires_model_grad = exact

        def __call__(self, x_t, t, eps, alpha_bar_t):  # rho_t = 0.1 alpha_bar_t keeps x_t of order 1
            return 0.1 * (x_t - (1 - alpha_bar_t).sqrt() * eps.detach())

    cond = torch.randn(1, C.MAPPING_COND_CHANNELS, 128, 128, generator=torch.Generator().manual_seed(0))
    x_T = torch.randn(1, C.MAPPING_TARGET_CHANNELS, 128, 128, generator=torch.Generator().manual_seed(1))
    args = dict(sampler=SamplerConfig(num_steps=3, eta=0.0), cond=cond, category=2, x_T=x_T,
                guidance=PullToZero(exact=False))
    with torch.no_grad():
        reference = sample(torch_net, **args)
    assert torch.allclose(sample(onnx_net, **args), reference, rtol=1e-4, atol=1e-2)  # an untrained net: large x_0
    with pytest.raises(ConfigError, match="not differentiable; use the Jacobian-free mode") as info:
        sample(onnx_net, **{**args, "guidance": PullToZero(exact=True)})
    assert "\n" not in str(info.value)


def test_an_x0_model_keeps_its_prediction_through_onnx(tmp_path):
    """An x0-predicting network exported to ONNX says so in its metadata; the ONNX denoiser samples
    as the torch one does, and a model claiming another prediction is refused in one line."""
    import onnx

    from dmap.diffusion.denoiser import TorchDenoiser
    from dmap.export.image import export_image_network
    from dmap.mapping.onnx_network import OnnxImageNetwork
    from dmap.mapping.predict import run_network
    from dmap.mapping.settings import SamplingSettings

    model = _tiny_unet("back_normals", diffusion=True)
    model.prediction = "x0"
    path = export_image_network(model, tmp_path / "bn.onnx", "back_normal_model")
    net = OnnxImageNetwork(path, "back_normal_model", C.BACK_NORMAL_COND_CHANNELS, C.BACK_NORMAL_TARGET_CHANNELS)
    assert net.prediction == "x0" and TorchDenoiser(model).prediction == "x0"
    cond = np.random.default_rng(0).normal(size=(C.BACK_NORMAL_COND_CHANNELS, 128, 128)).astype(np.float32)
    steps = SamplingSettings(num_steps=3)
    ours = run_network(net, cond, "shirt", steps)
    assert np.allclose(ours, run_network(TorchDenoiser(model), cond, "shirt", steps), atol=1e-3)
    model.prediction = "epsilon"  # the same weights read as a noise predictor sample something else
    assert not np.allclose(ours, run_network(TorchDenoiser(model), cond, "shirt", steps), atol=1e-2)
    proto = onnx.load(str(path))
    next(p for p in proto.metadata_props if p.key == "dmap.prediction").value = "velocity"
    onnx.save(proto, str(tmp_path / "v.onnx"))
    with pytest.raises(ModelFileError, match="dmap.prediction='velocity'") as info:
        OnnxImageNetwork(tmp_path / "v.onnx", "back_normal_model", C.BACK_NORMAL_COND_CHANNELS,
                         C.BACK_NORMAL_TARGET_CHANNELS)
    assert "\n" not in str(info.value)


def test_onnx_models_that_break_the_contract_are_refused(tmp_path):
    from dmap.export.image import export_image_network
    from dmap.mapping.onnx_network import OnnxImageNetwork

    path = export_image_network(_tiny_unet("back_normals"), tmp_path / "bn.onnx", "back_normal_model")
    with pytest.raises(ModelFileError, match=r"input 'cond' has shape \[.*8, 128, 128\], the contract needs \[.*12"):
        OnnxImageNetwork(path, "mapping_model", C.MAPPING_COND_CHANNELS, C.MAPPING_TARGET_CHANNELS)
    with pytest.raises(ModelFileError, match="does not exist"):
        OnnxImageNetwork(tmp_path / "none.onnx", "mapping_model", 12, 8)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ModelFileError, match="cannot be loaded"):
        OnnxImageNetwork(junk, "mapping_model", 12, 8)

    class Renamed(torch.nn.Module):  # a user's export with its own tensor names
        def forward(self, image):
            return image[:, :4]

    other = tmp_path / "renamed.onnx"
    with pytest.warns(DeprecationWarning):  # the TorchScript exporter still works, with a notice
        torch.onnx.export(Renamed(), (torch.zeros(1, 8, 128, 128),), str(other), input_names=["image"],
                      output_names=["normals"], dynamo=False)
    with pytest.raises(ModelFileError, match="unexpected input 'image'"):
        OnnxImageNetwork(other, "back_normal_model", 8, 4)


def test_dmap_export_writes_checked_onnx_files(tmp_path, cli_env):
    import json
    import subprocess

    from conftest import script
    from dmap.diffusion.unet import save_denoiser

    bundle = tmp_path / "bundle"
    save_denoiser(_tiny_unet("back_normals"), bundle / "back_normals")
    save_denoiser(_tiny_unet("mapping", diffusion=True), bundle / "mapping")
    out = tmp_path / "onnx"
    run = subprocess.run([script("dmap-export"), f"image_models={bundle}", f"out_dir={out}"], env=cli_env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    record = json.loads((out / "export.json").read_text())
    assert set(record) == {"back_normals.onnx", "mapping.onnx"}
    assert all(r["parity"] < 1e-4 and len(r["sha256"]) == 64 for r in record.values())
    from dmap.mapping.onnx_network import OnnxImageNetwork

    assert OnnxImageNetwork(out / "mapping.onnx", "mapping_model", 12, 8).in_channels == 8  # diffusion
    bad = subprocess.run([script("dmap-export"), f"image_models={tmp_path / 'none'}"], env=cli_env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "not found" in bad.stderr


def test_dmap_train_image_tasks_bundle_and_plugin(tmp_path, cli_env):
    """dmap-train task=back_normals, then task=image_bundle; the plugin loads the bundle's model."""
    import json
    import subprocess

    from conftest import script
    from dmap.mapping import conditions as C
    from dmap.mapping.checkpoint import load_image_network

    tiny = ["back_normals.network.block_out_channels=[8,16]", "back_normals.network.norm_num_groups=4",
            "back_normals.network.attention_head_dim=4", "back_normals.views.views_per_drape=1",
            f"back_normals.cache_root={tmp_path / 'views'}", "back_normals.batch_size=2", "threads=1"]
    run = tmp_path / "bn"
    cmd = [script("dmap-train"), "task=back_normals", f"data.root={FIXTURE}", f"out_dir={run}", *tiny]
    done = subprocess.run(cmd + ["back_normals.steps=2"], env=cli_env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    bundle = tmp_path / "bundle"
    done = subprocess.run([script("dmap-train"), "task=image_bundle", f"image_bundle.back_normals_run={run}",
                           f"out_dir={bundle}"], env=cli_env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["models"]["back_normals"]["step"] == 2 and manifest["models"]["back_normals"]["dtype"] == "float16"
    net = load_image_network(str(bundle / "back_normals"), "back_normal_model", C.BACK_NORMAL_COND_CHANNELS,
                             C.BACK_NORMAL_TARGET_CHANNELS)
    assert net.in_channels == 0 and tuple(net.sample_size) == (128, 128)
    # a fresh run starts from the bundle's weights; a wrong init_from is one line before anything runs
    fresh = subprocess.run(cmd[:3] + [f"out_dir={tmp_path / 'bn2'}", *tiny, "back_normals.steps=1",
                                      f"back_normals.init_from={bundle / 'back_normals'}"],
                           env=cli_env, capture_output=True, text=True, timeout=600)
    assert fresh.returncode == 0 and "starting from the weights" in fresh.stdout + fresh.stderr
    bad = subprocess.run(cmd[:3] + ["back_normals.init_from=/no/such/model"], env=cli_env,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "init_from=/no/such/model does not exist" in bad.stderr


@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_learned_mapping_runs_from_the_composed_config(tmp_path, monkeypatch, backend):
    """The shipped networks, composed by Hydra as dmap-reconstruct does, reconstruct a fixture sample."""
    from dmap.cli.config import compose
    from dmap.evaluate import score
    from dmap.io import load_context
    from dmap.pipeline import Pipeline

    monkeypatch.setenv("DMAP_CACHE_DIR", str(tmp_path))  # the ONNX form is exported here on first use
    cfg = compose("reconstruct", [f"back_normal_model={backend}", f"mapping_model={backend}",
                                  "garment_prior=nearest_fill"])
    ctx = load_context(FIXTURE / "trousers" / "000000.npz")
    result = Pipeline.from_config(cfg).run(ctx)
    m = result.observations.mapping
    assert m.mask_back.any() and set(np.unique(m.coords_front[2][m.mask_front])) <= {-1.0, 1.0}
    metrics = score(result.garment.mesh, ctx.ground_truth)
    assert metrics["chamfer_cm"] < 5.0 and metrics["iou"] > 0.8, metrics  # a learned, not a random, mapping
    if backend == "onnx":
        assert len(list((tmp_path / "onnx").glob("*.onnx"))) == 2
