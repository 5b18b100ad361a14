"""Framing: the crop into the networks' frame, and the way back to the photo."""

from __future__ import annotations

import numpy as np
import pytest

from dmap.errors import InputError
from dmap.frontend.framing import (FRAME_MARGIN, FRAME_SIZE, crop_camera, frame, frame_window, to_source_pixels,
                                   warp_to_source)
from dmap.frontend.types import FramedInput, PersonSegmentation
from dmap.synth.dataset import RenderSettings
from dmap.types import ImageInput
from tests.frontend.conftest import fixture_sample


def test_the_frame_is_the_synthetic_worlds():
    assert (FRAME_SIZE, FRAME_MARGIN) == (RenderSettings().resolution, RenderSettings().margin)


def _photo_of(sample, pad_left: int, pad_top: int, zoom: int):
    """The sample's image enlarged ``zoom`` times and placed in a larger canvas: a 'photo' whose
    garment is where the sample's is, moved and scaled, with the camera that would see it so."""
    import cv2

    from dmap.geometry.camera import OrthographicCamera

    r = sample.renders
    hwc = cv2.resize(np.moveaxis(r["rgb"], 0, -1), None, fx=zoom, fy=zoom, interpolation=cv2.INTER_NEAREST)
    mask = cv2.resize(r["garment_mask_front"].astype(np.uint8), None, fx=zoom, fy=zoom,
                      interpolation=cv2.INTER_NEAREST).astype(bool)
    h, w = hwc.shape[:2]
    H, W = h + pad_top + 40, w + pad_left + 60
    image = np.full((H, W, 3), 0.5, np.float32)
    image[pad_top:pad_top + h, pad_left:pad_left + w] = hwc
    full_mask = np.zeros((H, W), bool)
    full_mask[pad_top:pad_top + h, pad_left:pad_left + w] = mask
    cam = sample.camera
    s = cam.pixel_size / zoom  # metres per photo pixel
    centre = (cam.center[0] + (W / 2 - (pad_left + w / 2)) * s, cam.center[1] - (H / 2 - (pad_top + h / 2)) * s)
    camera = OrthographicCamera(height=H, width=W, extent=s * W, center=centre, z_front=cam.z_front,
                                z_back=cam.z_back)
    return ImageInput(np.moveaxis(image, -1, 0).copy(), camera=camera, name="photo"), full_mask


def test_a_framed_sample_maps_back_onto_its_photo():
    sample = fixture_sample("skirt")
    photo, mask = _photo_of(sample, pad_left=70, pad_top=30, zoom=3)
    framing = frame(photo, PersonSegmentation(mask, "skirt"))
    # the garment's own frame: the framed image is the sample's (up to the rounding of the window)
    assert isinstance(framing.input, FramedInput) and framing.input.size == (FRAME_SIZE, FRAME_SIZE)
    assert abs(framing.to_source[0, 0] - 3.0) < 0.05
    truth = sample.renders["garment_mask_front"]
    assert (framing.segmentation.garment_mask == truth).mean() > 0.97
    # points: the true body's keypoints in the framed camera map back to where the photo's camera sees them
    keypoints = np.asarray(sample.body.keypoints, np.float64) @ sample._rotation.T
    framed_pix, _ = framing.input.camera.project(keypoints, "front")
    photo_pix, _ = photo.camera.project(keypoints, "front")
    np.testing.assert_allclose(to_source_pixels(np.asarray(framed_pix), framing.to_source), photo_pix, atol=1e-6)
    # images: the framed image warped back covers the window and matches the photo there
    back, cover = warp_to_source(np.moveaxis(framing.input.image, 0, -1), framing.to_source, photo.size)
    inside = cover > 0.999
    assert inside.sum() > 0.9 * (framing.to_source[0, 0] * FRAME_SIZE) ** 2
    assert np.abs(back[inside] - np.moveaxis(photo.image, 0, -1)[inside]).mean() < 0.03
    mask_back, _ = warp_to_source(framing.segmentation.garment_mask.astype(np.float32), framing.to_source,
                                  photo.size, nearest=True)
    from dmap.metrics import mask_iou

    assert mask_iou(mask_back > 0.5, mask) > 0.95


def test_a_sample_is_framed_as_it_was_rendered():
    sample = fixture_sample("trousers")
    r = sample.renders
    inp = ImageInput(r["rgb"], camera=sample.camera)
    framing = frame(inp, PersonSegmentation(r["garment_mask_front"], "trousers"))
    a, x0, y0 = framing.to_source[0, 0], framing.to_source[0, 2], framing.to_source[1, 2]
    # the visible garment's box is a little smaller than the whole garment's: a window within a few pixels
    assert 0.85 < a < 1.02 and abs(x0) < 10 and abs(y0) < 10
    cam = framing.input.camera
    assert cam.pixel_size == pytest.approx(sample.camera.pixel_size * a)


def test_the_person_mask_goes_on_beyond_the_photos_edge():
    mask = np.zeros((200, 200), bool)
    mask[60:200, 80:120] = True           # a person cut by the bottom edge
    garment = np.zeros((200, 200), bool)
    garment[120:200, 70:130] = True
    inp = ImageInput(np.zeros((3, 200, 200), np.float32))
    framing = frame(inp, PersonSegmentation(garment, "skirt", 1.0, mask | garment))
    person = framing.segmentation.person_mask
    assert person[-1].any() and not framing.segmentation.garment_mask[-1].any()


def test_nothing_to_frame_is_refused():
    inp = ImageInput(np.zeros((3, 200, 200), np.float32))
    tiny = np.zeros((200, 200), bool)
    tiny[10:15, 10:15] = True
    with pytest.raises(InputError, match="covers only 5 pixels"):
        frame(inp, PersonSegmentation(tiny, "skirt"))
    with pytest.raises(InputError, match="person mask"):
        frame(inp, PersonSegmentation(np.ones((200, 200), bool), "skirt"), on="person")
    assert frame_window((0, 0, 100, 50)).side == round(100 * (1 + 2 * FRAME_MARGIN))


def test_a_pinhole_camera_has_no_cropped_camera():
    from dmap.geometry.camera import PerspectiveCamera

    assert crop_camera(PerspectiveCamera(100, 100, 120.0), np.eye(3)) is None


def test_the_photo_camera_of_a_crop_is_the_photos_camera():
    from dmap.frontend.overlay import photo_camera
    from dmap.geometry.camera import OrthographicCamera

    camera = OrthographicCamera(300, 500, 2.5, (0.3, 1.1), 2.0, -2.0)
    window = frame_window((120, 40, 260, 210))
    framed = crop_camera(camera, window.to_source(FRAME_SIZE))
    back = photo_camera(framed, window.to_source(FRAME_SIZE), (300, 500))
    assert back.image_shape == (300, 500) and back.extent == pytest.approx(2.5)
    assert back.center == pytest.approx((0.3, 1.1))
