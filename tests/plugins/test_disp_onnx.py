"""The DISP networks in ONNX: export parity, the guided completion run by onnxruntime, the contracts,
``dmap-export`` on a DISP bundle (docs/onnx.md)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
import torch
from torch import nn

from dmap.errors import ConfigError, ModelFileError
from tiny_bundle import fixture_samples, tiny_bundle

R = 32  # UV resolution of the tiny bundle (the one of tests/plugins/test_disp.py)


@pytest.fixture(scope="module")
def bundle():
    return tiny_bundle(R, isp_steps=150, isp_width=64, isp_depth=3, prior_channels=(16, 32), normaliser_file=True)


@pytest.fixture(scope="module")
def weights(bundle):
    from dmap.disp.bundle import load_disp_weights

    return load_disp_weights(bundle)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh ONNX cache: the UV prior is exported into it on first use."""
    monkeypatch.setenv("DMAP_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache" / "onnx"


def _one_line(exc) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and msg
    return msg


def _config(bundle, **kw):
    from dmap_plugins.disp import DISPConfig

    groups = {"latent_fit": {"iterations": 20}, "sampler": {"num_steps": 8}}
    top = dict(weights=str(bundle), grid_resolution=32, threads=1, device="cpu")
    for key, value in kw.items():
        (groups.setdefault(key, {}).update(value) if isinstance(value, dict) else top.__setitem__(key, value))
    return DISPConfig(**top, **groups)


def _make(config):
    from dmap.registry import build_registry

    return build_registry(autoload=False).create("garment_prior", config)


def _half_observed(category: int = 0):
    """The fixture sample's UV map at R with its left half observed."""
    from dmap.types import PartialUVMap

    uv, mask = fixture_samples()[category].uv_map(R)
    seen = mask.copy()
    seen[:, :, R // 2:] = False
    return PartialUVMap(np.where(seen[:, None], uv, -1.0).astype(np.float32), seen), mask


def test_export_parity_of_the_uv_prior_and_the_isp(weights, tmp_path):
    from dmap.export.disp import export_disp_bundle

    record = export_disp_bundle(str(weights.root), tmp_path, log=lambda _: None)
    assert set(record) == {"uv_prior.onnx", "isp_pattern.onnx", "isp_atlas.onnx"}
    assert all(r["parity"] <= 1e-4 and len(r["sha256"]) == 64 for r in record.values())
    assert json.loads((tmp_path / "export.json").read_text()) == record


def test_onnx_completion_equals_torch_with_jacobian_free_guidance(weights, cache):
    from dmap.diffusion.denoiser import OnnxDenoiser
    from dmap.disp.completion import complete_uv_map
    from dmap.disp.prior import onnx_prior
    from dmap.disp.settings import DISPSettings

    onnx = onnx_prior(weights)
    assert isinstance(onnx, OnnxDenoiser) and not onnx.differentiable
    assert [p.name for p in cache.glob("*.onnx")] == [onnx.path.name]  # exported on first use, then reused
    assert onnx_prior(weights).path == onnx.path
    partial, panel = _half_observed()
    settings = DISPSettings(sampler={"num_steps": 10}, guidance={"mode": "jacobian_free"}, seed=3)
    args = (partial.positions, partial.mask, panel, "skirt", weights.normaliser, settings)
    uv_t, mask_t, g_t = complete_uv_map(weights.prior, *args, schedule=weights.schedule)
    uv_o, mask_o, g_o = complete_uv_map(onnx, *args, schedule=weights.schedule)
    # the same noise, the same guidance: only the float rounding of the two runtimes differs
    # (measured 1e-6 m over 10 steps; 1e-4 m is 0.1 mm)
    assert torch.equal(mask_t, mask_o)
    assert float((uv_t - uv_o).abs().max()) < 1e-4
    np.testing.assert_allclose(g_t.history, g_o.history, rtol=1e-4)


def test_disp_plugin_runs_the_prior_in_onnxruntime(bundle, cache):
    from dmap.diffusion.denoiser import OnnxDenoiser
    from dmap.disp.fit import fit

    partial, _ = _half_observed(2)
    results = []
    for backend in ("torch", "onnx"):
        prior = _make(_config(bundle, denoiser=backend))
        assert isinstance(prior.weights.prior, OnnxDenoiser) == (backend == "onnx")
        results.append(fit(prior.weights, prior.settings, partial, "shirt", None, None, None).result)
    (a, b) = (r.posed for r in results)
    assert np.array_equal(a.uv_mask, b.uv_mask)
    assert float(np.abs(a.uv_map - b.uv_map).max()) < 1e-4


def test_exact_guidance_with_onnx_is_refused(bundle):
    with pytest.raises(ConfigError) as e:
        _config(bundle, denoiser="onnx", guidance={"mode": "exact"})
    msg = _one_line(e)
    assert "garment_prior.denoiser=onnx" in msg and "guidance.mode=jacobian_free" in msg
    with pytest.raises(ConfigError, match="garment_prior.denoiser"):
        _config(bundle, denoiser="tensorrt")


class _Named(nn.Module):
    """A graph whose inputs and outputs are named as given (what goes in is summed into each output)."""

    def __init__(self, out_shapes: list[tuple[int, ...]]) -> None:
        super().__init__()
        self.out_shapes = out_shapes

    def forward(self, *xs):
        s = sum(x.float().sum() for x in xs)
        outs = tuple(torch.zeros(shape) + s for shape in self.out_shapes)
        return outs if len(outs) > 1 else outs[0]


def _write(path, feeds: dict, outputs: dict):
    from dmap.export.image import write_onnx

    return write_onnx(_Named(list(outputs.values())), feeds, path, tuple(outputs), {}, dynamic={})


@pytest.mark.parametrize("case, match", [
    ("resolution", "input 'x_t' has shape [1, 4, 16, 32], the contract needs ['B', 4, 32, 64]"),
    ("name", "unexpected input 'x'; the contract's inputs are category, t, x_t"),
    ("no_category", "no input named 'category'"),
    ("dtype", "input 't' is float32, the contract needs int64"),
    ("output", "no output named 'out'"),
])
def test_a_wrong_uv_prior_is_refused_naming_the_mismatch(bundle, tmp_path, case, match):
    x = torch.zeros(1, 4, R, 2 * R)
    feeds = {"x_t": x, "t": torch.zeros(1, dtype=torch.int64), "category": torch.zeros(1, dtype=torch.int64)}
    outputs = {"out": (1, 4, R, 2 * R)}
    if case == "resolution":
        feeds["x_t"], outputs["out"] = torch.zeros(1, 4, 16, 32), (1, 4, 16, 32)
    elif case == "name":
        feeds = {"x": x, **{k: v for k, v in feeds.items() if k != "x_t"}}
    elif case == "no_category":
        del feeds["category"]
    elif case == "dtype":
        feeds["t"] = torch.zeros(1)
    else:
        outputs = {"eps": outputs["out"]}
    path = _write(tmp_path / f"{case}.onnx", feeds, outputs)
    with pytest.raises(ModelFileError) as e:
        _make(_config(bundle, denoiser="onnx", onnx_model=str(path)))
    msg = _one_line(e)
    assert match in msg and "garment_prior.uv_prior" in msg and str(path) in msg


def test_a_wrong_isp_network_is_refused_naming_the_mismatch(weights, tmp_path):
    from dmap.export.disp import isp_atlas_contract, isp_pattern_contract
    from dmap.onnx import load_session

    isp, _ = weights.isp.model("skirt")
    cfg = isp.config
    uv, z, cat = torch.zeros(5, 2), torch.zeros(cfg.latent_dim), torch.zeros(1, dtype=torch.int64)
    labels = _write(tmp_path / "labels.onnx", {"uv": uv, "z": z, "category": cat},
                    {"sdf": (5, 2), "logits": (5, 2, cfg.num_labels + 1)})
    with pytest.raises(ModelFileError) as e:
        load_session(labels, isp_pattern_contract(cfg.latent_dim, cfg.num_labels, True))
    assert f"output 'logits' has shape [5, 2, {cfg.num_labels + 1}]" in _one_line(e)
    latent = _write(tmp_path / "latent.onnx", {"uv": uv, "side": torch.zeros(5), "z": torch.zeros(3), "category": cat},
                    {"position": (5, 3)})
    with pytest.raises(ModelFileError) as e:
        load_session(latent, isp_atlas_contract(cfg.latent_dim, True))
    assert f"input 'z' has shape [3], the contract needs [{cfg.latent_dim}]" in _one_line(e)


def test_dmap_export_writes_a_disp_bundle(bundle, tmp_path, cli_env):
    from conftest import script

    out = tmp_path / "onnx"
    run = subprocess.run([script("dmap-export"), f"disp={bundle}", f"out_dir={out}"], env=cli_env,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    record = json.loads((out / "export.json").read_text())
    assert set(record) == {"uv_prior.onnx", "isp_pattern.onnx", "isp_atlas.onnx"}  # the image models not asked for
    assert {r["stage"] for r in record.values()} == {"garment_prior.uv_prior", "garment_prior.isp_pattern",
                                                     "garment_prior.isp_atlas"}
    assert all(r["parity"] <= 1e-4 for r in record.values())


def test_dmap_export_refuses_a_missing_disp_bundle(tmp_path, capsys):
    from dmap.cli.export import main

    with pytest.raises(SystemExit) as e:
        main([f"disp={tmp_path / 'none'}"])
    err = capsys.readouterr().err
    assert e.value.code == 1 and err.count("\n") == 1 and "no DISP weights" in err
