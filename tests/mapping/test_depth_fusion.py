"""Garment depth refined by the normals (dmap.mapping.depth_fusion): the conventions against real
renders, occlusion edges, the switch in the mapping stage."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dmap.evaluation.samples import choose_samples
from dmap.mapping.depth_fusion import fuse_depth_with_normals
from dmap.mapping.settings import MappingSettings, NormalFusionSettings

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "synth"


@pytest.fixture(scope="module")
def samples():
    return choose_samples(FIXTURE, "all", 1)


def _relief_noise(shape, seed=0):
    """Pixel-scale noise of +-1 cm: what the normals can take away, not a smooth offset."""
    return np.random.default_rng(seed).uniform(-0.01, 0.01, shape).astype(np.float32)


@pytest.mark.parametrize("view", ["front", "back"])
def test_true_normals_take_the_relief_noise_out_of_a_rendered_depth(samples, view):
    for sample in samples:
        r = sample.renders
        mask, depth, normals = r[f"garment_mask_{view}"], r[f"garment_depth_{view}"], r[f"normals_{view}"]
        noisy = np.where(mask, depth + _relief_noise(depth.shape), depth)
        fused = fuse_depth_with_normals(noisy, normals, mask, sample.camera.pixel_size,
                                        NormalFusionSettings(enabled=True, screen=0.02))
        before = np.abs(noisy - depth)[mask].mean()
        after = np.abs(fused - depth)[mask].mean()
        assert after < 0.6 * before, (sample.category, view, before, after)
        # the wrong sign of either slope makes it worse, not better: the conventions are checked
        flipped = normals * np.array([-1.0, 1.0, 1.0], np.float32)[:, None, None]
        wrong = fuse_depth_with_normals(noisy, flipped, mask, sample.camera.pixel_size,
                                        NormalFusionSettings(enabled=True, screen=0.02))
        assert np.abs(wrong - depth)[mask].mean() > after
        assert (fused[~mask] == noisy[~mask]).all() and fused.dtype == np.float32


def test_an_occlusion_step_is_kept_and_a_flat_offset_survives():
    h, w = 20, 20
    depth = np.full((h, w), 1.0, np.float32)
    depth[:, 10:] = 1.2  # a 20 cm step: one piece behind the other
    normals = np.zeros((3, h, w), np.float32)
    normals[2] = 1.0  # both pieces face the camera
    mask = np.ones((h, w), bool)
    fused = fuse_depth_with_normals(depth, normals, mask, 0.01, NormalFusionSettings(enabled=True, max_jump=0.03))
    assert np.allclose(fused, depth, atol=1e-5)
    linked = fuse_depth_with_normals(depth, normals, mask, 0.01, NormalFusionSettings(enabled=True, max_jump=1.0))
    assert np.ptp(linked[:, :10]) > 0.01  # without the occlusion test the step is smeared


def test_empty_mask_and_bad_settings():
    d = np.ones((4, 4), np.float32)
    n = np.zeros((3, 4, 4), np.float32)
    assert (fuse_depth_with_normals(d, n, np.zeros((4, 4), bool), 0.01, NormalFusionSettings()) == d).all()
    with pytest.raises(ValueError, match="normal_fusion"):
        NormalFusionSettings(screen=0.0)
    assert MappingSettings(normal_fusion={"enabled": True}).normal_fusion.enabled


def test_the_mapping_stage_fuses_unless_turned_off(samples):
    import torch

    from dmap.mapping import conditions as C
    from dmap.mapping.predict import predict_mapping
    from dmap.types import BodyEstimate, NormalMaps

    from dmap.diffusion.denoiser import as_denoiser
    from dmap.diffusion.unet import DenoiserModel, UNetConfig

    sample = samples[0]
    r = sample.renders
    h, w = r["garment_mask_front"].shape
    torch.manual_seed(0)
    net = DenoiserModel(UNetConfig(in_channels=0, out_channels=C.MAPPING_TARGET_CHANNELS,
                                   cond_channels=C.MAPPING_COND_CHANNELS, sample_size=(h, w),
                                   block_out_channels=(8, 8), layers_per_block=1, attention_levels=0,
                                   norm_num_groups=4, attention_head_dim=4, num_class_embeds=4)).eval()
    net = as_denoiser(net)
    normals = NormalMaps(r["normals_front"], r["garment_mask_front"], r["normals_back"], r["garment_mask_back"])
    body = BodyEstimate(model="anny", params={}, vertices=sample.body_vertices, faces=sample.body_faces,
                        part_ids=sample.body_part_ids, part_seg_front=r["body_parts_front"],
                        part_seg_back=r["body_parts_back"], depth_front=r["body_depth_front"],
                        depth_back=r["body_depth_back"], camera=sample.camera)
    assert MappingSettings().normal_fusion.enabled  # the default since it measured better
    plain = predict_mapping(net, normals, body, sample.category, MappingSettings(normal_fusion={"enabled": False}))
    fused = predict_mapping(net, normals, body, sample.category, MappingSettings())
    front_only = predict_mapping(net, normals, body, sample.category,
                                 MappingSettings(normal_fusion={"enabled": True, "back": False}))
    m = r["garment_mask_front"]
    assert not np.allclose(plain.depth_front[m], fused.depth_front[m])
    assert np.array_equal(front_only.depth_back, plain.depth_back)
    assert np.array_equal(fused.coords_front, plain.coords_front)
    has_body = m & (r["body_parts_front"] > 0)
    assert (fused.depth_front[has_body] <= r["body_depth_front"][has_body] + 1e-6).all()
    with pytest.raises(Exception, match="camera"):
        from dataclasses import replace

        predict_mapping(net, normals, replace(body, camera=None), sample.category,
                        MappingSettings(normal_fusion={"enabled": True}))
