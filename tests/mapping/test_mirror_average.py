"""Averaging an image model with its prediction of the mirrored scene (``dmap.mapping.predict``)."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.body import PART_NAMES
from dmap.mapping import conditions as C
from dmap.mapping.predict import run_mirror_averaged


def _random_cond(rng, names, h=6, w=5):
    a = rng.normal(size=(len(names), h, w)).astype(np.float32)
    for k, n in enumerate(names):
        if n.startswith("parts_"):
            a[k] = rng.integers(0, C.NUM_PARTS + 1, (h, w)) / np.float32(C.NUM_PARTS)
    return a


def test_mirroring_flips_the_width_negates_x_and_u_and_swaps_left_and_right_parts():
    rng = np.random.default_rng(0)
    cond = _random_cond(rng, C.MAPPING_COND_NAMES)
    m = C.mirror_channels(cond, C.MAPPING_COND_NAMES)
    names = C.MAPPING_COND_NAMES
    assert np.array_equal(m[names.index("nf_x")], -cond[names.index("nf_x")][:, ::-1])
    assert np.array_equal(m[names.index("nf_y")], cond[names.index("nf_y")][:, ::-1])
    assert np.array_equal(m[names.index("body_depth_b")], cond[names.index("body_depth_b")][:, ::-1])
    left, right = PART_NAMES.index("upper_leg_left") + 1, PART_NAMES.index("upper_leg_right") + 1
    assert C.PART_MIRROR[left] == right and C.PART_MIRROR[right] == left
    assert C.PART_MIRROR[0] == 0 and C.PART_MIRROR[PART_NAMES.index("head") + 1] == PART_NAMES.index("head") + 1
    parts = np.rint(cond[names.index("parts_f")] * C.NUM_PARTS).astype(int)
    mirrored = np.rint(m[names.index("parts_f")] * C.NUM_PARTS).astype(int)
    assert np.array_equal(mirrored, C.PART_MIRROR[parts][:, ::-1])
    assert np.allclose(C.mirror_channels(m, names), cond)  # its own inverse
    target = _random_cond(rng, C.MAPPING_TARGET_NAMES)
    t = C.mirror_channels(target, C.MAPPING_TARGET_NAMES)
    for n in ("u_f", "u_b"):
        assert np.array_equal(t[C.MAPPING_TARGET_NAMES.index(n)], -target[C.MAPPING_TARGET_NAMES.index(n)][:, ::-1])
    for n in ("v_f", "side_b", "depth_f"):
        assert np.array_equal(t[C.MAPPING_TARGET_NAMES.index(n)], target[C.MAPPING_TARGET_NAMES.index(n)][:, ::-1])
    with pytest.raises(ValueError, match="channels"):
        C.mirror_channels(target, C.BACK_NORMAL_TARGET_NAMES)


class _Net:
    """A test double of a back-normal network: its output reads the column and the conditions, so
    it is not mirror-equivariant (a real network is only nearly)."""

    in_channels = 0
    cond_channels = C.BACK_NORMAL_COND_CHANNELS
    sample_size = (None, None)

    def __init__(self):
        self.calls = 0

    def __call__(self, x, t, cond, category):
        import torch

        self.calls += 1
        c = cond[0]
        w = c.shape[-1]
        col = torch.arange(w, dtype=torch.float32).expand(c.shape[-2], w)
        return torch.stack([c[0] + 0.1 * col, c[1], c[2], c[3] - 0.5])[None]


def test_the_average_is_the_same_for_a_scene_and_its_mirror_and_one_pass_when_off():
    rng = np.random.default_rng(1)
    cond = _random_cond(rng, C.BACK_NORMAL_COND_NAMES)
    names = (C.BACK_NORMAL_COND_NAMES, C.BACK_NORMAL_TARGET_NAMES)
    net = _Net()
    single = run_mirror_averaged(net, cond, "skirt", *names, mirror_average=False)
    assert net.calls == 1
    avg = run_mirror_averaged(net, cond, "skirt", *names)
    assert net.calls == 3
    assert not np.allclose(single, avg)  # the double is not equivariant: the average differs
    of_mirror = run_mirror_averaged(net, C.mirror_channels(cond, names[0]), "skirt", *names)
    # the averaged model is exactly mirror-equivariant: the mirrored scene's estimate is the mirror
    assert np.allclose(C.mirror_channels(of_mirror, names[1]), avg, atol=1e-6)
    # an equivariant part of the output (here n_y = cond's n_y) is the same with and without averaging
    assert np.allclose(avg[1], single[1])
