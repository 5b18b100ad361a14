"""GrabCut on synthetic RGB renders, from a box drawn around the true garment mask."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.errors import ConfigError, InputError
from dmap.frontend.grabcut import box_of_mask, grabcut
from dmap.metrics import mask_iou
from dmap.types import CATEGORIES, ImageInput, RunContext
from tests.frontend.conftest import fixture_sample


def test_grabcut_from_a_box_recovers_the_garment_of_each_fixture():
    # measured: 1.0, 1.0, 1.0 and 0.85 (the open shirt, whose opening shows the body) on the fixtures; on 34
    # validation samples of data/synth a mean of 0.986-1.0 per category, the lowest 0.88 (an open shirt)
    ious = []
    for category in CATEGORIES:
        r = fixture_sample(category).renders
        truth = r["garment_mask_front"]
        ious.append(mask_iou(grabcut(r["rgb"], box=box_of_mask(truth)), truth))
    assert min(ious) > 0.8 and np.mean(ious) > 0.95, ious


def test_grabcut_from_a_rough_mask():
    import cv2

    r = fixture_sample("skirt").renders
    truth = r["garment_mask_front"]
    rough = cv2.dilate(truth.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    assert mask_iou(rough, truth) < 0.85
    assert mask_iou(grabcut(r["rgb"], mask=rough), truth) > 0.9


def test_bad_starts_are_refused():
    image = np.zeros((3, 200, 200), np.float32)
    with pytest.raises(InputError, match="whole photo"):
        grabcut(image, box=[0, 0, 200, 200])
    with pytest.raises(InputError, match="less than 4 x 4"):
        grabcut(image, box=[300, 300, 400, 400])
    with pytest.raises(InputError, match="box or a mask"):
        grabcut(image)


def test_the_segmenter_takes_its_category_from_the_command_line(registry):
    r = fixture_sample("trousers").renders
    box = list(box_of_mask(r["garment_mask_front"]))
    with pytest.raises(ConfigError, match="segmenter.category"):
        registry.create("segmenter", registry.config("segmenter", {"name": "grabcut", "box": box}))
    with pytest.raises(ConfigError, match="segmenter.box"):
        registry.create("segmenter", registry.config("segmenter", {"name": "grabcut", "category": "skirt"}))
    seg = registry.create("segmenter", registry.config("segmenter", {"name": "grabcut", "box": box,
                                                                     "category": "trousers"}))
    inp = ImageInput(r["rgb"])
    out = seg.segment(inp, RunContext(inp))
    assert out.category == "trousers" and out.person_mask is None
    assert mask_iou(out.garment_mask, r["garment_mask_front"]) > 0.9
