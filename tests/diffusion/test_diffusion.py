"""Tests of dmap.diffusion (schedule, UNet I/O, samplers, DISP guidance) and dmap.train.diffusion.

Everything runs on tiny networks at R = 8 (network layout (4, 8, 16)) to stay within the CPU budget;
the trained toy prior is built once per module (250 steps; at R = 16 that many steps did not yet learn
the front/back coupling the completion test relies on).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dmap.diffusion.guidance import DISPGuidance
from dmap.diffusion.layout import network_to_uv_layout, uv_to_network_layout
from dmap.diffusion.normaliser import UVNormaliser
from dmap.diffusion.sampling import predict_regression, sample
from dmap.diffusion.settings import GuidanceConfig, SamplerConfig
from dmap.disp.completion import complete_uv_map as disp_complete_uv_map
from dmap.disp.settings import DISPSettings, StartConfig
from dmap.diffusion.schedule import NoiseSchedule, ScheduleConfig
from dmap.diffusion.unet import DenoiserModel, UNetConfig, load_denoiser, save_denoiser
from dmap.train.diffusion import TrainConfig, train_diffusion

R = 8


def guidance_config(**kw) -> GuidanceConfig:
    """The guidance these toy tests were tuned with: exact, rho 1, constant schedule (the paper's)."""
    return GuidanceConfig(**{"mode": "exact", "rho": 1.0, "rho_schedule": "constant", **kw})


def complete_uv_map(model, partial, pm, panel, norm, steps, mode="exact", rho=None, seed=0, start="noise",
                    strength=0.5, output_mask="predicted", keep_observed=False, initial_uv=None):
    """``dmap.disp.completion.complete_uv_map`` with the toy tests' settings: DDIM with eta 0, the
    paper's guidance (automatic rho by default), the sample's own mask."""
    settings = DISPSettings(sampler=SamplerConfig(num_steps=steps, eta=0.0),
                            guidance=guidance_config(mode=mode, rho=rho),
                            start=StartConfig(kind=start, strength=strength), output_mask=output_mask,
                            keep_observed=keep_observed, seed=seed)
    uv, mask, _ = disp_complete_uv_map(model, partial, pm, panel, 0, norm, settings, initial_uv=initial_uv)
    return uv, mask


def tiny_config(**kw) -> UNetConfig:
    base = dict(in_channels=4, out_channels=4, sample_size=(R, 2 * R), block_out_channels=(16, 32),
                norm_num_groups=8, attention_levels=0, num_class_embeds=None)
    base.update(kw)
    return UNetConfig(**base)


@pytest.fixture(autouse=True)
def _threads():
    old = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny nets: one thread is faster and shares the cores
    yield
    torch.set_num_threads(old)


def toy_maps(n: int, seed: int):
    """Planes x = 0.3u + ox, y = 0.3v + 1 + oy, z = +-0.1 + oz with offsets shared by both panels."""
    rng = np.random.default_rng(seed)
    c = -1 + (np.arange(R) + 0.5) * 2 / R
    U, V = np.meshgrid(c, -c)
    mask = np.zeros((2, R, R), bool)
    b = R // 8
    mask[:, b:R - b, b:R - b] = True
    maps = []
    for _ in range(n):
        o = rng.uniform(-0.2, 0.2, 3)
        uv = np.empty((2, 3, R, R), np.float32)
        for p, dz in ((0, 0.1), (1, -0.1)):
            uv[p, 0], uv[p, 1], uv[p, 2] = 0.3 * U + o[0], 0.3 * V + 1.0 + o[1], dz + o[2]
        uv[:, :, ~mask[0]] = -1
        maps.append(uv)
    return maps, mask


class ToyDataset(torch.utils.data.Dataset):
    def __init__(self, maps, mask, normaliser):
        self.x0 = [normaliser.encode(m, mask, 0) for m in maps]

    def __len__(self):
        return len(self.x0)

    def __getitem__(self, i):
        return {"x0": self.x0[i], "category": 0}


@pytest.fixture(scope="module")
def toy_prior(tmp_path_factory):
    torch.set_num_threads(1)  # tiny nets: one thread is faster and shares the cores
    maps, mask = toy_maps(64, 0)
    norm = UVNormaliser.fit(maps, [mask] * len(maps), [0] * len(maps), num_categories=1)
    out = tmp_path_factory.mktemp("toy_prior")
    res = train_diffusion(ToyDataset(maps, mask, norm), tiny_config(),
                          TrainConfig(steps=250, batch_size=16, lr=2e-3, warmup_steps=20, ema_decay=None,
                                      checkpoint_every=10**9, log_every=50, progress=False),
                          out, resume=False, metadata={"normaliser": norm.to_dict()})
    return res, norm, mask, out


# ----------------------------------------------------------------------------- schedule
class TestSchedule:
    @pytest.mark.parametrize("beta_schedule", ["linear", "cosine"])
    def test_x0_recovery_exact(self, beta_schedule):
        sched = NoiseSchedule(ScheduleConfig(beta_schedule=beta_schedule))
        g = torch.Generator().manual_seed(0)
        x0 = torch.randn(5, 4, 8, 16, generator=g, dtype=torch.float64)
        eps = torch.randn(x0.shape, generator=g, dtype=torch.float64)
        t = torch.tensor([0, 1, 250, 700, 999])
        x_t = sched.q_sample(x0, t, eps)
        torch.testing.assert_close(sched.x0_from_eps(x_t, t, eps), x0, rtol=0, atol=1e-8)
        torch.testing.assert_close(sched.eps_from_x0(x_t, t, x0), eps, rtol=0, atol=1e-8)

    def test_alpha_bar_matches_diffusers_and_is_decreasing(self):
        sched = NoiseSchedule()
        ab = sched.alphas_cumprod
        assert ab.shape == (1000,) and (ab[1:] < ab[:-1]).all() and 0 < ab[-1] < 1e-3
        like = torch.zeros(3, 4, 2, 2)
        assert sched.alpha_bar(torch.tensor([1, 2, 3]), like=like).shape == (3, 1, 1, 1)
        with pytest.raises(ValueError, match="timestep outside"):
            sched.alpha_bar(1000)

    def test_bad_config(self):
        with pytest.raises(ValueError, match="beta_schedule"):
            ScheduleConfig(beta_schedule="quadratic")


# ----------------------------------------------------------------------------- unet
class TestUNet:
    def test_forward_shapes_and_conditions(self):
        torch.manual_seed(0)
        m = DenoiserModel(tiny_config(cond_channels=3, num_class_embeds=4)).eval()
        for b in (1, 3):
            out = m(torch.randn(b, 4, R, 2 * R), torch.full((b,), 10), torch.randn(b, 3, R, 2 * R),
                    torch.arange(b))
            assert out.shape == (b, 4, R, 2 * R)
        with pytest.raises(ValueError, match="cond must be"):
            m(torch.randn(1, 4, R, 2 * R), 10, None, 0)
        with pytest.raises(ValueError, match="needs a category"):
            m(torch.randn(1, 4, R, 2 * R), 10, torch.randn(1, 3, R, 2 * R))
        with pytest.raises(ValueError, match="outside"):
            m(torch.randn(1, 4, R, 2 * R), 10, torch.randn(1, 3, R, 2 * R), 4)

    def test_save_load_roundtrip(self, tmp_path):
        torch.manual_seed(0)
        m = DenoiserModel(tiny_config(num_class_embeds=4)).eval()
        save_denoiser(m, tmp_path / "ck", metadata={"normaliser": UVNormaliser().to_dict()})
        assert json.loads((tmp_path / "ck" / "config.json").read_text())["unet"]["num_class_embeds"] == 4
        m2, meta = load_denoiser(tmp_path / "ck")
        assert UVNormaliser.from_dict(meta["normaliser"]) == UVNormaliser()
        x = torch.randn(2, 4, R, 2 * R)
        with torch.no_grad():
            torch.testing.assert_close(m(x, 5, category=1), m2(x, 5, category=1), rtol=0, atol=0)

    def test_wrong_shape_error_names_file(self, tmp_path):
        save_denoiser(DenoiserModel(tiny_config()), tmp_path / "ck")
        cfg = json.loads((tmp_path / "ck" / "config.json").read_text())
        cfg["unet"]["block_out_channels"] = [16, 48]
        (tmp_path / "ck" / "config.json").write_text(json.dumps(cfg))
        with pytest.raises(ValueError, match=r"model\.safetensors: weights do not match") as info:
            load_denoiser(tmp_path / "ck")
        assert "\n" not in str(info.value)

    def test_bad_config(self):
        with pytest.raises(ValueError, match="norm_num_groups"):
            UNetConfig(block_out_channels=(16, 24), norm_num_groups=16)


# ----------------------------------------------------------------------------- sampling
class TestSampling:
    @pytest.mark.parametrize("kind,steps", [("ddim", 10), ("ddpm", 5)])
    def test_runs_finite(self, kind, steps):
        torch.manual_seed(0)
        m = DenoiserModel(tiny_config()).eval()
        x = sample(m, (2, 4, R, 2 * R), sampler=SamplerConfig(kind=kind, num_steps=steps, eta=0.5),
                   generator=torch.Generator().manual_seed(0))
        assert x.shape == (2, 4, R, 2 * R) and torch.isfinite(x).all()

    def test_conditional_and_regression(self):
        torch.manual_seed(0)
        cond = torch.randn(2, 3, R, 2 * R)
        m = DenoiserModel(tiny_config(cond_channels=3, num_class_embeds=4)).eval()
        x = sample(m, cond=cond, category=torch.tensor([0, 2]), sampler=SamplerConfig(num_steps=3, eta=0.0))
        assert x.shape == (2, 4, R, 2 * R)
        reg = DenoiserModel(tiny_config(in_channels=0, cond_channels=3, out_channels=5))
        assert predict_regression(reg, cond).shape == (2, 5, R, 2 * R)


# ----------------------------------------------------------------------------- guidance
def _half_observed(uv, mask):
    partial = uv.copy()
    partial[1] = np.nan  # back panel unobserved (NaN must be tolerated outside M~)
    pm = mask.copy()
    pm[1] = False
    return partial, pm


class TestGuidance:
    def test_layout_and_normaliser_roundtrip(self):
        maps, mask = toy_maps(3, 0)
        norm = UVNormaliser.fit(maps, [mask] * 3, [0] * 3, num_categories=1)
        x = norm.encode(np.stack(maps), np.stack([mask] * 3), torch.zeros(3, dtype=torch.long))
        assert x.shape == (3, 4, R, 2 * R) and x.abs().max() <= 1
        assert (x[:, :3][x[:, 3:4].expand(-1, 3, -1, -1) < 0] == -1).all()
        uv, m = norm.decode(x, torch.zeros(3, dtype=torch.long))
        assert uv.shape == (3, 2, 3, R, R) and (m.numpy() == mask).all()
        np.testing.assert_allclose(uv.numpy(), np.stack(maps), atol=1e-5)
        y = torch.randn(2, 5, R, 2 * R)
        torch.testing.assert_close(uv_to_network_layout(network_to_uv_layout(y)), y)

    def test_normaliser_stats_are_the_encoding(self):
        norm = UVNormaliser(centre=((0.0, 1.0, 2.0), (-1.0, 0.5, 0.0)), scale=(0.5, 2.0))
        like = torch.zeros(1, dtype=torch.float64)
        centre, scale = norm.stats(1, like)
        assert centre.shape == (3, 1, 1) and scale.shape == (1, 1, 1) and centre.dtype == torch.float64
        uv = torch.rand(2, 3, R, R, dtype=torch.float64)
        torch.testing.assert_close(norm.normalise_positions(uv, 1), (uv - centre) / scale)
        centre_b, scale_b = norm.stats(torch.tensor([0, 1]), like, ndim_after=1)
        assert centre_b.shape == (2, 3, 1) and scale_b.shape == (2, 1, 1)
        assert float(scale_b[0]) == 0.5 and centre_b[1, :, 0].tolist() == [-1.0, 0.5, 0.0]

    def test_all_nan_partial_raises(self):
        _, mask = toy_maps(1, 0)
        with pytest.raises(ValueError, match="no finite cell"):
            DISPGuidance(np.full((2, 3, R, R), np.nan), mask, mask, 0, UVNormaliser())
        with pytest.raises(ValueError, match="no observed cell"):
            DISPGuidance(np.zeros((2, 3, R, R)), np.zeros_like(mask), mask, 0, UVNormaliser())
        with pytest.raises(ValueError, match="partial_uv must be"):
            DISPGuidance(np.zeros((2, 3, R, R + 1)), mask, mask, 0, UVNormaliser())

    def test_jacobian_free_gradient_formula(self):
        maps, mask = toy_maps(1, 0)
        g = DISPGuidance(*_half_observed(maps[0], mask), mask, 0, UVNormaliser(),
                         guidance_config(mode="jacobian_free"))
        x_t, eps, ab = torch.randn(1, 4, R, 2 * R), torch.randn(1, 4, R, 2 * R), torch.tensor(0.3)
        x0 = ((x_t - (1 - ab).sqrt() * eps) / ab.sqrt()).requires_grad_(True)
        (ref,) = torch.autograd.grad(g.loss(x0).sum(), x0)
        torch.testing.assert_close(g(x_t, 0, eps, ab), ref / ab.sqrt())
        g.normalise_step = True  # DPS rule: rho / L
        torch.testing.assert_close(g(x_t, 0, eps, ab), ref / ab.sqrt() / g.loss(x0.detach()))
        g.normalise_step = False
        g.rho_schedule = "sqrt_alpha_bar"  # rho * sqrt(alpha_bar): the x0-space gradient itself
        torch.testing.assert_close(g(x_t, 0, eps, ab), ref)
        with pytest.raises(ValueError, match="rho_schedule"):
            DISPGuidance(*_half_observed(maps[0], mask), mask, 0, UVNormaliser(),
                         guidance_config(rho_schedule="cosine"))

    def test_silhouette_term_pulls_cells_back_inside(self):
        """The free-space term: zero when every cell projects inside the mask, positive and
        decreasing along its gradient when cells lie outside; refused without silhouettes."""
        from dmap.geometry.camera import OrthographicCamera
        from dmap.geometry.silhouette import SilhouetteDistance

        maps, mask = toy_maps(1, 0)
        norm = UVNormaliser.fit(maps, [mask], [0], num_categories=1)
        partial, pm = _half_observed(maps[0], mask)
        cam = OrthographicCamera(height=64, width=64, extent=8.0)
        pts = np.moveaxis(maps[0], 1, -1)[mask]  # the toy garment's cells
        pix, _ = cam.project(pts, "front")
        sil = np.zeros((64, 64), bool)
        cols, rows = np.floor(pix[:, 0]).astype(int), np.floor(pix[:, 1]).astype(int)
        sil[rows, cols] = True
        sil = sil | np.roll(sil, 1, 0) | np.roll(sil, -1, 0) | np.roll(sil, 1, 1) | np.roll(sil, -1, 1)
        g = DISPGuidance(partial, pm, mask, 0, norm, guidance_config(silhouette_weight=1.0),
                         silhouette=SilhouetteDistance(cam, {"front": sil}))
        x0 = norm.encode(maps[0], mask, 0)[None]
        assert float(g.silhouette_term(x0)) == pytest.approx(0.0, abs=1e-9)
        moved = x0.clone()
        moved[:, 0] += 1.0  # every cell one normalised unit along +x: off the mask
        moved.requires_grad_(True)
        before = g.silhouette_term(moved)
        assert float(before.detach()) > 0
        (grad,) = torch.autograd.grad(before.sum(), moved)
        assert float(grad[:, 0].sum()) > 0  # the way back is -x
        after = g.silhouette_term((moved - 0.1 * grad / grad.abs().max()).detach())
        assert float(after) < float(before.detach())
        assert float(g.loss(moved.detach())) > float(DISPGuidance(partial, pm, mask, 0, norm, guidance_config()).loss(moved.detach()))
        with pytest.raises(ValueError, match="needs the views"):
            DISPGuidance(partial, pm, mask, 0, norm, guidance_config(silhouette_weight=1.0))
        with pytest.raises(ValueError, match="silhouette_weight"):
            DISPGuidance(partial, pm, mask, 0, norm, guidance_config(silhouette_weight=-1.0), silhouette=g.silhouette)

    @pytest.mark.parametrize("mode", ["exact", "jacobian_free"])
    def test_guidance_reduces_loss_untrained(self, mode):
        """On a fixed untrained UNet, guided sampling ends with a lower L than unguided sampling."""
        torch.manual_seed(0)
        m = DenoiserModel(tiny_config()).eval()
        maps, mask = toy_maps(1, 0)
        norm = UVNormaliser.fit(maps, [mask], [0], num_categories=1)
        partial, pm = _half_observed(maps[0], mask)
        cfg = SamplerConfig(kind="ddim", num_steps=8, eta=0.0)
        finals = {}
        for rho in (0.0, 20.0):
            g = DISPGuidance(partial, pm, mask, 0, norm, guidance_config(rho=rho, mode=mode))
            x = sample(m, (1, 4, R, 2 * R), sampler=cfg, guidance=g,
                       generator=torch.Generator().manual_seed(0))
            finals[rho] = float(g.loss(x))
            assert len(g.history) == cfg.num_steps
        assert finals[20.0] < 0.75 * finals[0.0], finals

    @pytest.mark.parametrize("mode", ["exact", "jacobian_free"])
    def test_guided_completion_beats_unguided(self, toy_prior, mode):
        res, norm, mask, _ = toy_prior
        tests, _ = toy_maps(4, 1)
        err_g, err_u = [], []
        for k, gt in enumerate(tests):
            partial, pm = _half_observed(gt, mask)
            for rho, errs in ((None, err_g), (0.0, err_u)):  # None: default_rho
                uv, m = complete_uv_map(res.model, partial, pm, mask, norm, 20, mode=mode, rho=rho, seed=k)
                assert uv.shape == (2, 3, R, R) and m.shape == (2, R, R) and m.dtype == torch.bool
                assert (uv.permute(0, 2, 3, 1)[~m] == -1).all()
                back = mask[1] & m[1].numpy()
                errs.append(np.abs(uv[1].numpy()[:, back] - gt[1][:, back]).mean())
        # Measured: exact 0.36, jacobian-free 0.66 of the unguided error (the exact gradient spreads
        # the observed front to the unobserved back through the UNet; jacobian-free only moves the
        # observed cells of x_t and relies on the next denoising steps to propagate).
        ratio = {"exact": 0.5, "jacobian_free": 0.8}[mode]
        assert np.mean(err_g) < ratio * np.mean(err_u), (err_g, err_u)


    def test_keep_observed_and_panel_fill(self, toy_prior):
        """keep_observed copies U~ onto M~; output_mask=panel leaves no sentinel inside M."""
        res, norm, mask, _ = toy_prior
        gt = toy_maps(1, 2)[0][0]
        partial, pm = _half_observed(gt, mask)
        panel = mask.copy()
        panel[:, 0, :] = True  # a row the toy prior never generates: its mask channel says empty there
        uv, m = complete_uv_map(res.model, partial, pm, panel, norm, 10, output_mask="panel", keep_observed=True)
        assert (m.numpy() == panel).all()
        inside = uv.permute(0, 2, 3, 1)[m]
        assert not (inside == -1).all(-1).any()
        np.testing.assert_allclose(uv[0].numpy()[:, pm[0]], gt[0][:, pm[0]], atol=1e-6)

    def test_nearest_fill_start_stays_near_its_start(self, toy_prior):
        """SDEdit from the nearest-fill completion: a small strength keeps the observed front."""
        res, norm, mask, _ = toy_prior
        gt = toy_maps(1, 3)[0][0]
        partial, pm = _half_observed(gt, mask)
        errs = {}
        for strength in (0.05, 1.0):
            uv, m = complete_uv_map(res.model, partial, pm, mask, norm, 20, rho=0.0, start="nearest_fill",
                                    strength=strength, output_mask="panel")
            errs[strength] = np.abs(uv[0].numpy()[:, pm[0]] - gt[0][:, pm[0]]).mean()
        assert errs[0.05] < 0.5 * errs[1.0], errs  # measured 0.038 vs 0.19
        with pytest.raises(ValueError, match="strength"):
            sample(res.model, (1, 4, R, 2 * R), x_start=torch.zeros(1, 4, R, 2 * R), strength=0.0)


    def test_guess_start_stays_near_the_guess_and_checks_it(self, toy_prior):
        """start.kind="skinned_rest": SDEdit from a complete guess (``initial_uv``) moved onto U~
        (blend_observations)."""
        res, norm, mask, _ = toy_prior
        gt = toy_maps(1, 4)[0][0]
        partial, pm = _half_observed(gt, mask)
        guess = np.where(mask[:, None], gt + 0.05, -1.0).astype(np.float32)  # off by 5 cm everywhere
        uv, m = complete_uv_map(res.model, partial, pm, mask, norm, 20, start="skinned_rest", initial_uv=guess,
                                strength=0.05, output_mask="panel")
        back = mask[1]
        err_guess = np.abs(uv[1].numpy()[:, back] - gt[1][:, back]).mean()
        noise, _ = complete_uv_map(res.model, partial, pm, mask, norm, 20, output_mask="panel")
        err_noise = np.abs(noise[1].numpy()[:, back] - gt[1][:, back]).mean()
        assert err_guess < 0.5 * err_noise, (err_guess, err_noise)
        with pytest.raises(ValueError, match="initial_uv is given exactly"):
            complete_uv_map(res.model, partial, pm, mask, norm, 2, start="skinned_rest")
        with pytest.raises(ValueError, match="shape"):
            complete_uv_map(res.model, partial, pm, mask, norm, 2, start="skinned_rest", initial_uv=guess[:, :, :-1])
        bad = guess.copy()
        bad[1, 0][mask[1]] = np.nan
        with pytest.raises(ValueError, match="NaN"):
            complete_uv_map(res.model, partial, pm, mask, norm, 2, start="skinned_rest", initial_uv=bad)


# ----------------------------------------------------------------------------- training
class TestTraining:
    def test_log_checkpoint_and_resume(self, toy_prior, tmp_path):
        res, norm, mask, out = toy_prior
        lines = [json.loads(s) for s in (out / "loss.jsonl").read_text().splitlines()]
        assert [d["step"] for d in lines] == [50, 100, 150, 200, 250]
        assert lines[-1]["loss"] < lines[0]["loss"]
        model, meta = load_denoiser(res.checkpoint_dir)
        assert meta["objective"] == "epsilon" and UVNormaliser.from_dict(meta["normaliser"]) == norm

        maps, _ = toy_maps(8, 3)
        ds = ToyDataset(maps, mask, norm)
        cfg = dict(batch_size=4, warmup_steps=1, checkpoint_every=2, log_every=1, progress=False)
        first = train_diffusion(ds, tiny_config(), TrainConfig(steps=2, **cfg), tmp_path / "r")
        assert first.step == 2 and (tmp_path / "r" / "checkpoint" / "ema.safetensors").is_file()
        again = train_diffusion(ds, tiny_config(), TrainConfig(steps=3, **cfg), tmp_path / "r")
        assert again.step == 3
        steps = [json.loads(s)["step"] for s in (tmp_path / "r" / "loss.jsonl").read_text().splitlines()]
        assert steps == [1, 2, 3]
        with pytest.raises(ValueError, match="differs"):
            train_diffusion(ds, tiny_config(block_out_channels=(16, 16)), TrainConfig(steps=4, **cfg),
                            tmp_path / "r")

    def test_regression_objective(self, tmp_path):
        g = torch.Generator().manual_seed(0)
        data = [{"x0": torch.randn(2, R, 2 * R, generator=g), "cond": torch.randn(3, R, 2 * R, generator=g),
                 "loss_mask": torch.ones(1, R, 2 * R)} for _ in range(4)]
        res = train_diffusion(data, tiny_config(in_channels=0, cond_channels=3, out_channels=2),
                              TrainConfig(steps=2, batch_size=2, objective="regression", ema_decay=None,
                                          progress=False), tmp_path)
        assert predict_regression(res.model, data[0]["cond"][None]).shape == (1, 2, R, 2 * R)
        with pytest.raises(ValueError, match="in_channels == 0"):
            train_diffusion(data, tiny_config(cond_channels=3), TrainConfig(steps=1, objective="regression"),
                            tmp_path / "x")

    def test_a_constant_rate_run_is_annealed_by_resuming_it_with_decay_from(self, tmp_path):
        g = torch.Generator().manual_seed(0)
        data = [{"x0": torch.randn(2, R, 2 * R, generator=g), "cond": torch.randn(3, R, 2 * R, generator=g),
                 "loss_mask": torch.ones(1, R, 2 * R)} for _ in range(4)]
        net = tiny_config(in_channels=0, cond_channels=3, out_channels=2)
        cfg = dict(batch_size=2, lr=1e-3, warmup_steps=1, objective="regression", ema_decay=None,
                   log_every=1, checkpoint_every=2, progress=False)
        train_diffusion(data, net, TrainConfig(steps=2, **cfg), tmp_path)
        train_diffusion(data, net, TrainConfig(steps=6, decay_from=2, lr_floor=0.1, **cfg), tmp_path)
        rates = [json.loads(s)["lr"] for s in (tmp_path / "loss.jsonl").read_text().splitlines()]
        assert rates[:3] == pytest.approx([1e-3, 1e-3, 1e-3])  # steps 1, 2 and the decay's first
        assert all(a > b for a, b in zip(rates[2:], rates[3:])) and rates[-1] > 1e-4


@pytest.mark.parametrize("objective", ["epsilon", "x0", "regression"])
def test_a_loss_mask_never_leaves_a_pixel_out_of_the_noise_loss(objective):
    """A regression target's pixels of weight 0 do not count; the epsilon objective learns the noise
    of every pixel (the sampler feeds all of x_t back), so zeros there count with weight 1."""
    from dmap.train.diffusion import _loss

    cfg_unet = UNetConfig(in_channels=0 if objective == "regression" else 2, out_channels=2, cond_channels=1,
                          sample_size=(8, 8), block_out_channels=(8, 8), layers_per_block=1, attention_levels=0,
                          norm_num_groups=4, attention_head_dim=4, num_class_embeds=None)
    model = DenoiserModel(cfg_unet)
    x0 = torch.randn(2, 2, 8, 8)
    cond = torch.randn(2, 1, 8, 8)
    inside = torch.zeros(2, 2, 8, 8)
    inside[..., :4] = 1.0  # the left half matters
    cfg = TrainConfig(objective=objective, steps=1)
    schedule = NoiseSchedule() if objective != "regression" else None
    base = {"x0": x0, "cond": cond}
    masked = _loss(model, {**base, "loss_mask": inside}, cfg, schedule, torch.Generator().manual_seed(0), "cpu")
    whole = _loss(model, base, cfg, schedule, torch.Generator().manual_seed(0), "cpu")
    if objective != "regression":
        assert torch.isclose(masked, whole)  # weights 0 became 1: every pixel counts
    else:
        with torch.no_grad():
            err = (model(None, torch.zeros(2, dtype=torch.long), cond) - x0).square()
        assert torch.isclose(masked, err[..., :4].mean(), rtol=1e-4) and not torch.isclose(masked, whole)


class TestX0Objective:
    """The x0 objective: the network predicts x_0; started from a regression model it is that model."""

    def _data(self):
        g = torch.Generator().manual_seed(0)
        return [{"x0": torch.randn(2, R, 2 * R, generator=g), "cond": torch.randn(3, R, 2 * R, generator=g),
                 "loss_mask": torch.ones(1, R, 2 * R)} for _ in range(4)]

    def test_loss_targets_x0_and_the_checkpoint_says_so(self, tmp_path):
        from dmap.train.diffusion import _loss

        data = self._data()
        net = tiny_config(in_channels=2, out_channels=2, cond_channels=3)
        model = DenoiserModel(net, prediction="x0")
        batch = {k: torch.stack([d[k] for d in data[:2]]) for k in ("x0", "cond")}
        schedule = NoiseSchedule()
        loss = _loss(model, batch, TrainConfig(objective="x0", steps=1), schedule, torch.Generator().manual_seed(3),
                     "cpu")
        g = torch.Generator().manual_seed(3)  # the same draws as _loss
        t = torch.randint(0, 1000, (2,), generator=g)
        eps = torch.randn(batch["x0"].shape, generator=g)
        with torch.no_grad():
            pred = model(schedule.q_sample(batch["x0"], t, eps), t, batch["cond"])
        assert torch.isclose(loss, (pred - batch["x0"]).square().mean(), rtol=1e-5)
        res = train_diffusion(data, net, TrainConfig(steps=2, batch_size=2, objective="x0", progress=False), tmp_path)
        loaded, meta = load_denoiser(res.checkpoint_dir)
        assert meta["objective"] == "x0" and loaded.prediction == "x0" and res.model.prediction == "x0"

    def test_started_from_a_regression_model_it_samples_the_regression_output(self, tmp_path):
        data = self._data()
        reg = train_diffusion(data, tiny_config(in_channels=0, cond_channels=3, out_channels=2),
                              TrainConfig(steps=3, batch_size=2, objective="regression", ema_decay=None,
                                          progress=False), tmp_path / "reg")
        cfg = dict(batch_size=2, objective="x0", ema_decay=None, progress=False)
        diff = train_diffusion(data, tiny_config(in_channels=2, cond_channels=3, out_channels=2),
                               TrainConfig(steps=0, **cfg), tmp_path / "x0",
                               init_weights=reg.checkpoint_dir / "model.safetensors")
        cond = data[1]["cond"][None]
        expected = predict_regression(reg.model, cond)
        unclipped = NoiseSchedule(ScheduleConfig(clip_sample=False))
        ddim = SamplerConfig(kind="ddim", num_steps=10, eta=0.0)
        got = sample(diff.model, schedule=unclipped, cond=cond, sampler=ddim, generator=torch.Generator().manual_seed(0))
        assert torch.allclose(got, expected, atol=1e-4)
        # an epsilon network of the same weights does not: the conversion is what makes it exact
        eps_model = DenoiserModel(diff.model.config)
        eps_model.load_state_dict(diff.model.state_dict())
        other = sample(eps_model, schedule=unclipped, cond=cond, sampler=ddim, generator=torch.Generator().manual_seed(0))
        assert not torch.allclose(other, expected, atol=1e-2)
        # and training moves it away from the regression (the time embedding learns again)
        moved = train_diffusion(data, tiny_config(in_channels=2, cond_channels=3, out_channels=2),
                                TrainConfig(steps=3, lr=1e-2, warmup_steps=1, **cfg), tmp_path / "x0b",
                                init_weights=reg.checkpoint_dir / "model.safetensors")
        assert float(moved.model.unet.time_embedding.linear_1.weight.abs().max()) > 0

    def test_a_checkpoint_with_an_unknown_objective_is_refused(self, tmp_path):
        model = DenoiserModel(tiny_config())
        save_denoiser(model, tmp_path, metadata={"objective": "v_prediction"})
        with pytest.raises(ValueError, match="objective 'v_prediction'"):
            load_denoiser(tmp_path)
