"""The stage data types check shapes, dtypes, ranges and finiteness on construction."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.errors import InputError
from dmap.types import (BodyEstimate, ImageInput, MappingOutput, NormalMaps, PartialUVMap, Segmentation,
                        category_index)


def test_image_input_checks():
    ImageInput(np.zeros((3, 4, 5), np.float32))
    with pytest.raises(InputError, match=r"ImageInput.image must have shape \(3, H, W\)"):
        ImageInput(np.zeros((4, 5, 3), np.float32)[:2])
    with pytest.raises(InputError, match="float dtype"):
        ImageInput(np.zeros((3, 4, 5), np.uint8))
    with pytest.raises(InputError, match="scaled to"):
        ImageInput(np.full((3, 4, 5), 255.0, np.float32))
    with pytest.raises(InputError, match="NaN"):
        ImageInput(np.full((3, 4, 5), np.nan, np.float32))
    with pytest.raises(InputError, match="expected one of"):
        ImageInput(np.zeros((3, 4, 5), np.float32), category="dress")


def test_sizes_must_agree_across_fields():
    n = np.zeros((3, 8, 8), np.float32)
    NormalMaps(n, np.ones((8, 8), bool))
    with pytest.raises(InputError, match="another field"):
        NormalMaps(n, np.ones((8, 9), bool))
    with pytest.raises(InputError, match="given together"):
        NormalMaps(n, np.ones((8, 8), bool), back=n)


def test_empty_inputs_are_rejected():
    with pytest.raises(InputError, match="garment_mask is empty"):
        Segmentation(np.zeros((4, 4), bool), "skirt")
    with pytest.raises(InputError, match="PartialUVMap.mask is empty"):
        PartialUVMap(np.full((2, 3, 8, 8), -1, np.float32), np.zeros((2, 8, 8), bool))
    with pytest.raises(InputError, match="NaN"):
        PartialUVMap(np.full((2, 3, 8, 8), np.nan, np.float32), np.ones((2, 8, 8), bool))


def test_mapping_and_body_shapes():
    z = np.zeros((6, 6), np.float32)
    c = np.zeros((3, 6, 6), np.float32)
    m = np.ones((6, 6), bool)
    MappingOutput(c, c, z, z, m, m)
    with pytest.raises(InputError, match="coords_back"):
        MappingOutput(c, c[:2], z, z, m, m)
    parts = np.zeros((6, 6), np.int64)
    BodyEstimate("anny", {}, np.zeros((4, 3), np.float32), np.zeros((2, 3), np.int64), np.ones(4, np.int64),
                 parts, parts, z, z)
    with pytest.raises(InputError, match="part_ids"):
        BodyEstimate("anny", {}, np.zeros((4, 3), np.float32), np.zeros((2, 3), np.int64), np.ones(5, np.int64),
                     parts, parts, z, z)


def test_stages_exchange_numpy_not_torch():
    torch = pytest.importorskip("torch")
    with pytest.raises(InputError, match=r"PartialUVMap.positions must be a NumPy array .*torch.Tensor; convert it"):
        PartialUVMap(torch.zeros(2, 3, 8, 8), torch.ones(2, 8, 8, dtype=torch.bool))
    z = np.zeros((6, 6), np.float32)
    parts = np.zeros((6, 6), np.int64)
    with pytest.raises(InputError, match=r"BodyEstimate.params\['shape'\] must be a NumPy array"):
        BodyEstimate("anny", {"shape": [0.5]}, np.zeros((4, 3), np.float32), np.zeros((2, 3), np.int64),
                     np.ones(4, np.int64), parts, parts, z, z)


def test_cameras_are_checked_against_the_protocol():
    from dmap.geometry.camera import Camera, OrthographicCamera, PerspectiveCamera

    ortho, pinhole = OrthographicCamera(6, 6, 1.0), PerspectiveCamera(6, 6, 100.0)
    assert isinstance(ortho, Camera) and isinstance(pinhole, Camera)
    assert ortho.parallel_rays and not pinhole.parallel_rays
    assert ImageInput(np.zeros((3, 6, 6), np.float32), camera=ortho).camera is ortho
    with pytest.raises(InputError, match="ImageInput.camera is a dict, which is not a dmap.geometry.camera.Camera"):
        ImageInput(np.zeros((3, 6, 6), np.float32), camera=ortho.to_dict())


def test_category_index():
    assert category_index("open_shirt") == 3
    with pytest.raises(InputError):
        category_index("hat")
