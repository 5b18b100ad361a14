"""A photo as dmap reads it: ``(3, H, W)`` float32 RGB in [0, 1], with the checks a photo needs.

:func:`read_image` reads a file, :func:`image_from_array` converts an array already in memory
(``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)``, channels last as image libraries give them). Each
case is decided here once (``docs/photo.md``, "Which images dmap accepts"):

- **not an image** (unreadable, empty, text with an image suffix): :class:`~dmap.errors.InputError`;
- **grayscale** (one channel): copied into R, G and B, with a note;
- **16-bit** (and 32-bit float) channels: divided by 65535 (float: kept when it lies in [0, 1],
  refused otherwise), so they cover the same [0, 1] as an 8-bit image, with a note; a 16-bit file
  holding 12-bit data therefore looks dark (dmap cannot tell);
- **alpha** (RGBA, gray + alpha): composited over white where it is transparent, with a note (the
  networks never saw transparency);
- **EXIF orientation** (JPEG): applied, as a viewer shows the photo;
- **huge**: the longer side is brought down to ``max_side`` (default :data:`MAX_SIDE`) with area
  averaging before anything else runs, with a note; files above :data:`MAX_PIXELS` are refused
  before they are decoded, as decoding alone would take gigabytes;
- **tiny**: a shorter side below ``min_side`` (default :data:`MIN_SIDE`, the networks' 128-pixel
  input) is refused; dmap does not upscale a whole photo (the framer warns when it has to enlarge
  the garment's crop, ``dmap.frontend.framing``).

Notes go to the ``dmap.frontend`` logger (a warning: Hydra's console and ``reconstruct.log`` show it)
and are returned in :class:`LoadedImage`.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dmap.errors import InputError

if TYPE_CHECKING:
    from dmap.frontend.types import PhotoInput

__all__ = ["MIN_SIDE", "MAX_SIDE", "MAX_PIXELS", "LoadedImage", "read_image", "image_from_array", "load_photo"]

MIN_SIDE = 128
"""Smallest shorter side (pixels) of an accepted photo: the networks take 128 x 128 crops."""

MAX_SIDE = 2048
"""Longer side (pixels) a larger photo is reduced to on loading (the framed crop is 128 pixels; the
GrabCut segmenter and the body fit work on reductions of the photo anyway)."""

MAX_PIXELS = 150_000_000
"""Largest photo (pixels) decoded at all: a 12k x 12k image; an 8k photo (33 Mpx) is fine."""

_log = logging.getLogger("dmap.frontend")


@dataclass(frozen=True)
class LoadedImage:
    """A photo after the checks of this module.

    Attributes:
        image: ``(3, H, W)`` float32 RGB in [0, 1].
        original_size: ``(H, W)`` of the file (after EXIF orientation), before any reduction.
        scale: pixels of ``image`` per pixel of the file (1, or below 1 after a reduction).
        notes: one line per conversion that was made (empty for a plain 8-bit RGB photo).
    """

    image: np.ndarray
    original_size: tuple[int, int]
    scale: float = 1.0
    notes: tuple[str, ...] = ()


def read_image(path: str | os.PathLike, max_side: int = MAX_SIDE, min_side: int = MIN_SIDE) -> LoadedImage:
    """Read a photo file with OpenCV and apply the checks of this module.

    Args:
        path: a PNG, JPEG, BMP, TIFF or WebP file.
        max_side: longer side beyond which the image is reduced (area averaging).
        min_side: smallest accepted shorter side.

    Returns:
        The :class:`LoadedImage`.

    Raises:
        InputError: missing file, not an image, too large to decode, too small, or float values
            outside [0, 1] (one line each).
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise InputError(f"input image {p} does not exist; give input=<path to a PNG or JPEG>")
    raw = np.fromfile(p, np.uint8)
    if raw.size == 0:
        raise InputError(f"input image {p} is an empty file; give a PNG or JPEG photo")
    size = _header_size(p)
    if size is not None and size[0] * size[1] > MAX_PIXELS:
        raise InputError(f"input image {p} is {size[1]} x {size[0]} pixels ({size[0] * size[1] / 1e6:.0f} Mpx); "
                         f"dmap decodes at most {MAX_PIXELS / 1e6:.0f} Mpx: reduce it first")
    data = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
    if data is None or data.size == 0:
        raise InputError(f"cannot read {p} as an image (not a PNG, JPEG, BMP, TIFF or WebP file, or damaged); "
                         "give a photo")
    data = _apply_orientation(data, _exif_orientation(p))
    return image_from_array(data, name=str(p), channel_order="bgr", max_side=max_side, min_side=min_side)


def load_photo(path: str | os.PathLike, name: str | None = None) -> "PhotoInput":
    """A photo file as the pipeline's input (:class:`~dmap.frontend.types.PhotoInput`), after
    :func:`read_image`; ``name`` defaults to the file's stem."""
    from dmap.frontend.types import PhotoInput

    loaded = read_image(path)
    return PhotoInput(image=loaded.image, name=name or Path(path).stem, original_size=loaded.original_size,
                      scale=loaded.scale, notes=loaded.notes)


def image_from_array(data: np.ndarray, name: str = "image", channel_order: str = "rgb",
                     max_side: int = MAX_SIDE, min_side: int = MIN_SIDE) -> LoadedImage:
    """Convert an image array to dmap's ``(3, H, W)`` float RGB with the checks of this module.

    Args:
        data: ``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` or ``(H, W, 4)`` array, ``uint8``, ``uint16``
            or float (float in [0, 1]).
        name: what to call the image in messages.
        channel_order: ``"rgb"`` (scikit-image, PIL, matplotlib) or ``"bgr"`` (OpenCV).
        max_side, min_side: as :func:`read_image`.

    Raises:
        InputError: see :func:`read_image`, or an array that is no image.
    """
    import cv2

    notes: list[str] = []
    a = np.asarray(data)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (2, 3, 4)) or a.size == 0:
        raise InputError(f"{name}: an array of shape {a.shape} is no image; give (H, W), (H, W, 3) or (H, W, 4)")
    h, w = a.shape[:2]
    if min(h, w) < min_side:
        raise InputError(f"{name} is {w} x {h} pixels; dmap needs at least {min_side} pixels on the shorter side "
                         f"(its networks take {MIN_SIDE} x {MIN_SIDE} crops of the garment): use a larger photo")
    values = _unit_range(a, name, notes)                      # float32 in [0, 1], channels as given
    if values.ndim == 2:
        values = np.repeat(values[..., None], 3, axis=2)
        notes.append("grayscale: copied into R, G and B")
    elif values.shape[2] == 2:                                # gray + alpha
        values = np.concatenate([np.repeat(values[..., :1], 3, axis=2), values[..., 1:]], axis=2)
        notes.append("grayscale: copied into R, G and B")
    if channel_order == "bgr":
        values = np.concatenate([values[..., 2::-1], values[..., 3:]], axis=2)
    elif channel_order != "rgb":
        raise InputError(f"channel_order={channel_order!r} is not rgb or bgr")
    if values.shape[2] == 4:
        alpha = values[..., 3:]
        if float(alpha.min()) < 1.0:
            notes.append(f"alpha: {float((alpha[..., 0] < 1).mean()) * 100:.0f}% of the pixels are (partly) "
                         "transparent, composited over white")
        values = values[..., :3] * alpha + (1.0 - alpha)
    scale = 1.0
    if max(h, w) > max_side:
        scale = max_side / max(h, w)
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        values = cv2.resize(values, size, interpolation=cv2.INTER_AREA)
        notes.append(f"reduced from {w} x {h} to {size[0]} x {size[1]} pixels (longer side {max_side})")
    for note in notes:
        _log.warning("%s: %s", name, note)
    image = np.ascontiguousarray(np.clip(values, 0.0, 1.0).transpose(2, 0, 1), dtype=np.float32)
    return LoadedImage(image, (int(h), int(w)), float(scale), tuple(notes))


def _unit_range(a: np.ndarray, name: str, notes: list[str]) -> np.ndarray:
    """The array as float32 in [0, 1] (8-bit / 255, 16-bit / 65535, float as it is)."""
    if a.dtype == np.uint8:
        return a.astype(np.float32) / 255.0
    if a.dtype == np.uint16:
        notes.append("16-bit: divided by 65535 into the range of an 8-bit photo")
        return a.astype(np.float32) / 65535.0
    if a.dtype.kind == "f":
        f = a.astype(np.float32)
        if not np.isfinite(f).all():
            raise InputError(f"{name} holds NaN or infinite values; give an 8- or 16-bit photo")
        lo, hi = float(f.min()), float(f.max())
        if lo < 0.0 or hi > 1.0:
            raise InputError(f"{name} is a float image with values in [{lo:.3g}, {hi:.3g}]; dmap reads float images "
                             "in [0, 1]: save it as an 8- or 16-bit PNG")
        notes.append("float: read as [0, 1]")
        return f
    raise InputError(f"{name} has {a.dtype} pixels; give an 8- or 16-bit photo")


def _header_size(path: Path) -> tuple[int, int] | None:
    """``(H, W)`` from the file's header (PIL opens lazily), or ``None`` when PIL cannot tell."""
    try:
        from PIL import Image

        Image.MAX_IMAGE_PIXELS = None  # dmap checks the size itself, with its own message
        with Image.open(path) as im:
            return int(im.size[1]), int(im.size[0])
    except Exception:
        return None


def _exif_orientation(path: Path) -> int:
    """The EXIF orientation tag (1..8; 1 = as stored), 1 when there is none."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            return int(im.getexif().get(0x0112, 1) or 1)
    except Exception:
        return 1


def _apply_orientation(data: np.ndarray, orientation: int) -> np.ndarray:
    """Rotate / mirror a decoded array ``(H, W[, C])`` as EXIF ``orientation`` says it should be shown."""
    swap = (1, 0, *range(2, data.ndim))
    steps = {2: lambda d: d[:, ::-1], 3: lambda d: d[::-1, ::-1], 4: lambda d: d[::-1],
             5: lambda d: d.transpose(swap), 6: lambda d: np.rot90(d, -1),
             7: lambda d: d.transpose(swap)[::-1, ::-1], 8: lambda d: np.rot90(d, 1)}
    data = steps.get(orientation, lambda d: d)(data)
    return np.ascontiguousarray(data)
