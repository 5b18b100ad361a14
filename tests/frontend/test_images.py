"""Reading a photo: every awkward file gets a conversion with a note or a one-line refusal."""

from __future__ import annotations

import subprocess

import cv2
import numpy as np
import pytest

from dmap.errors import InputError
from dmap.frontend import images
from dmap.frontend.images import image_from_array, load_photo, read_image
from tests.conftest import script


def _write(path, array) -> str:
    assert cv2.imwrite(str(path), array)
    return str(path)


def test_a_plain_8_bit_photo_is_read_as_rgb_without_notes(tmp_path):
    bgr = np.zeros((150, 200, 3), np.uint8)
    bgr[..., 0] = 255  # blue in OpenCV's order
    loaded = read_image(_write(tmp_path / "blue.png", bgr))
    assert loaded.image.shape == (3, 150, 200) and loaded.image.dtype == np.float32
    np.testing.assert_allclose(loaded.image[:, 0, 0], [0.0, 0.0, 1.0])
    assert loaded.notes == () and loaded.scale == 1.0 and loaded.original_size == (150, 200)


@pytest.mark.parametrize("content", [b"", b"this is no image\n", b"\x89PNG\r\n\x1a\n broken"])
def test_a_file_that_is_no_image_is_refused_in_one_line(tmp_path, content):
    path = tmp_path / "photo.png"
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        read_image(path)
    assert "\n" not in str(err.value) and str(path) in str(err.value)


def test_grayscale_is_copied_into_rgb(tmp_path, caplog):
    gray = np.tile(np.arange(200, dtype=np.uint8), (150, 1))
    loaded = read_image(_write(tmp_path / "gray.png", gray))
    assert loaded.image.shape == (3, 150, 200)
    np.testing.assert_array_equal(loaded.image[0], loaded.image[2])
    assert any("grayscale" in n for n in loaded.notes) and "grayscale" in caplog.text


def test_16_bit_is_divided_by_65535(tmp_path):
    bgr = np.full((140, 140, 3), 32768, np.uint16)
    bgr[..., 2] = 65535
    loaded = read_image(_write(tmp_path / "deep.png", bgr))
    np.testing.assert_allclose(loaded.image[:, 5, 5], [1.0, 0.5, 0.5], atol=1e-4)
    assert any("16-bit" in n for n in loaded.notes)


def test_alpha_is_composited_over_white(tmp_path):
    bgra = np.zeros((140, 140, 4), np.uint8)
    bgra[..., 3] = 255
    bgra[:, :70, 3] = 0       # left half transparent black
    loaded = read_image(_write(tmp_path / "cutout.png", bgra))
    np.testing.assert_allclose(loaded.image[:, 10, 10], [1.0, 1.0, 1.0])
    np.testing.assert_allclose(loaded.image[:, 10, 100], [0.0, 0.0, 0.0])
    assert any("alpha" in n for n in loaded.notes)


def test_a_tiny_image_is_refused(tmp_path):
    with pytest.raises(InputError, match=r"64 x 64 pixels; dmap needs at least 128"):
        read_image(_write(tmp_path / "tiny.png", np.zeros((64, 64, 3), np.uint8)))


def test_a_huge_image_is_reduced_and_its_scale_kept(tmp_path):
    photo = load_photo(_write(tmp_path / "wide.png", np.zeros((300, 600, 3), np.uint8)))
    assert photo.size == (300, 600)
    reduced = read_image(tmp_path / "wide.png", max_side=256)
    assert reduced.image.shape == (3, 128, 256) and reduced.scale == pytest.approx(256 / 600)
    assert reduced.original_size == (300, 600) and any("reduced" in n for n in reduced.notes)


def test_an_image_too_large_to_decode_is_refused_before_decoding(tmp_path, monkeypatch):
    path = _write(tmp_path / "big.png", np.zeros((200, 200, 3), np.uint8))
    monkeypatch.setattr(images, "MAX_PIXELS", 10_000)
    with pytest.raises(InputError, match="reduce it first"):
        read_image(path)


def test_float_arrays_outside_the_unit_range_are_refused():
    with pytest.raises(InputError, match=r"values in \[2, 2\]"):
        image_from_array(np.full((130, 130, 3), 2.0, np.float32))
    with pytest.raises(InputError, match="no image"):
        image_from_array(np.zeros((130, 130, 5), np.uint8))


def test_exif_orientation_is_applied(tmp_path):
    from PIL import Image

    rgb = np.zeros((130, 200, 3), np.uint8)
    rgb[:, :20] = 255                                   # a white band on the left
    exif = Image.Exif()
    exif[0x0112] = 6                                    # shown rotated 90 degrees clockwise
    Image.fromarray(rgb).save(tmp_path / "turned.jpg", exif=exif, quality=95)
    loaded = read_image(tmp_path / "turned.jpg")
    assert loaded.image.shape == (3, 200, 130)
    assert loaded.image[:, :10].mean() > 0.9 and loaded.image[:, -10:].mean() < 0.1  # the band is now on top


def test_dmap_reconstruct_refuses_a_file_that_is_no_image_in_one_line(tmp_path, cli_env):
    bad = tmp_path / "photo.png"
    bad.write_text("not a photo\n")
    out = tmp_path / "out"
    proc = subprocess.run([script("dmap-reconstruct"), f"input={bad}", f"output_dir={out}"],
                          capture_output=True, text=True, env=cli_env, timeout=300)
    assert proc.returncode == 1, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("dmap: error:")]
    assert len(errors) == 1 and "cannot read" in errors[0] and "Traceback" not in proc.stderr
    assert not out.exists()
