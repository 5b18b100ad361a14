"""The alignment step: the garment cropped and scaled into the networks' frame, and the way back.

A synthetic sample is rendered by an orthographic camera framing the garment
(``dmap.geometry.camera.frame_garment`` with ``dmap.synth.dataset.RenderSettings``): the image is
square, 128 pixels, centred on the garment's bounding box, and the box grown by 8% of its larger
side on every side just fits it. The networks saw only such images. :func:`frame_window` puts the
same square around a mask's bounding box in a photo (rounded to whole pixels), :func:`crop` cuts it
out and resizes it to the networks' size (area averaging when it shrinks, bilinear when it
enlarges; outside the photo the image repeats its border pixels and masks are empty), and the map
back is one matrix, ``to_source``: framed pixel ``(x, y, 1)`` -> the photo's pixel, a scale and a
shift (``Framing.to_source``). :func:`to_source_pixels` and :func:`to_framed_pixels` move points,
:func:`warp_to_source` moves a framed image (a render of the reconstruction) back onto the photo,
and :func:`crop_camera` gives the camera of the crop when the photo's camera is orthographic (the
crop of an orthographic camera is one).

Pixel coordinates follow ``docs/conventions.md``: pixel ``(i, j)`` has its centre at
``(j + 0.5, i + 0.5)``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np

from dmap.errors import InputError

__all__ = ["FRAME_SIZE", "FRAME_MARGIN", "MIN_GARMENT_PIXELS", "Window", "mask_box", "frame_window", "crop",
           "crop_mask", "to_source_pixels", "to_framed_pixels", "warp_to_source", "crop_camera", "touching_edges"]

FRAME_SIZE = 128
"""Side of the networks' images (``RenderSettings.resolution``)."""

FRAME_MARGIN = 0.08
"""Border around the garment's box, as a fraction of its larger side (``RenderSettings.margin``)."""

MIN_GARMENT_PIXELS = 24
"""Smallest side (photo pixels) of the box a framing is taken from: below it there is nothing to
reconstruct. Between this and half the frame size the crop is enlarged more than twice (a warning)."""

_log = logging.getLogger("dmap.frontend")


@dataclass(frozen=True)
class Window:
    """A square window of a photo, in whole pixels: columns ``[x0, x0 + side)``, rows ``[y0, y0 + side)``.

    It may reach outside the photo (negative or beyond its size).
    """

    x0: int
    y0: int
    side: int

    def to_source(self, size: int) -> np.ndarray:
        """``(3, 3)`` map from the pixels of the window resized to ``size`` to the photo's pixels."""
        a = self.side / float(size)
        return np.array([[a, 0.0, self.x0], [0.0, a, self.y0], [0.0, 0.0, 1.0]])


def mask_box(mask: np.ndarray) -> tuple[float, float, float, float]:
    """Bounding box ``(x0, y0, x1, y1)`` of a mask's pixels in continuous coordinates (pixel edges).

    Raises:
        InputError: the mask is empty.
    """
    m = np.asarray(mask, bool)
    rows, cols = np.nonzero(m)
    if len(rows) == 0:
        raise InputError("the mask to frame is empty; the segmenter found nothing to frame")
    return float(cols.min()), float(rows.min()), float(cols.max() + 1), float(rows.max() + 1)


def frame_window(box: tuple[float, float, float, float], margin: float = FRAME_MARGIN) -> Window:
    """The square window the networks' frame puts around a box (as ``frame_garment`` frames a garment).

    Args:
        box: ``(x0, y0, x1, y1)`` in photo pixels.
        margin: border on each side, as a fraction of the box's larger side.

    Returns:
        The window, centred on the box, of side ``larger side * (1 + 2 margin)`` rounded to pixels.

    Raises:
        InputError: the box is smaller than :data:`MIN_GARMENT_PIXELS`.
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    larger = max(x1 - x0, y1 - y0)
    if larger < MIN_GARMENT_PIXELS:
        raise InputError(f"the garment covers only {larger:.0f} pixels of the photo; dmap needs at least "
                         f"{MIN_GARMENT_PIXELS}: use a larger photo, or one where the person fills more of it")
    side = max(1, int(round(larger * (1.0 + 2.0 * margin))))
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    return Window(int(round(cx - side / 2.0)), int(round(cy - side / 2.0)), side)


def _cut(array: np.ndarray, window: Window, border: int, value: float = 0.0) -> np.ndarray:
    """The window of an ``(H, W[, C])`` array, padded where it leaves the array."""
    import cv2

    h, w = array.shape[:2]
    x0, y0, x1, y1 = window.x0, window.y0, window.x0 + window.side, window.y0 + window.side
    inner = array[max(y0, 0):min(y1, h), max(x0, 0):min(x1, w)]
    pads = (max(0, -y0), max(0, y1 - h), max(0, -x0), max(0, x1 - w))
    if inner.size == 0:  # the window lies wholly outside: nothing of the photo in it
        return np.full((window.side, window.side, *array.shape[2:]), value, array.dtype)
    if any(pads):
        inner = cv2.copyMakeBorder(np.ascontiguousarray(inner), *pads, border, value=value)
        if array.ndim == 3 and inner.ndim == 2:
            inner = inner[..., None]
    return inner


def _resize(array: np.ndarray, size: int) -> np.ndarray:
    import cv2

    shrink = array.shape[0] > size
    out = cv2.resize(np.ascontiguousarray(array), (size, size),
                     interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return out[..., None] if array.ndim == 3 and out.ndim == 2 else out


def crop(image: np.ndarray, window: Window, size: int = FRAME_SIZE) -> np.ndarray:
    """An image ``(C, H, W)`` float cut to ``window`` and resized to ``(C, size, size)``.

    Outside the photo the window repeats the photo's border pixels.
    """
    import cv2

    hwc = np.moveaxis(np.asarray(image, np.float32), 0, -1)
    out = _resize(_cut(hwc, window, cv2.BORDER_REPLICATE), size)
    return np.ascontiguousarray(np.moveaxis(out, -1, 0), dtype=np.float32)


def crop_mask(mask: np.ndarray, window: Window, size: int = FRAME_SIZE, extend: bool = False) -> np.ndarray:
    """A mask ``(H, W)`` bool cut to ``window`` and resized to ``(size, size)`` (pixels at least half covered).

    Args:
        extend: outside the photo, continue the mask's border pixels (a person cut by the photo's
            edge goes on beyond it) instead of leaving it empty.
    """
    import cv2

    m = np.asarray(mask, bool).astype(np.float32)
    cut = _cut(m, window, cv2.BORDER_REPLICATE if extend else cv2.BORDER_CONSTANT, 0.0)
    return _resize(cut, size) >= 0.5


def to_source_pixels(points: np.ndarray, to_source: np.ndarray) -> np.ndarray:
    """``(N, 2)`` framed pixel coordinates ``(x, y)`` -> the photo's (extra columns are kept)."""
    p = np.asarray(points, np.float64)
    out = p.copy()
    out[:, :2] = p[:, :2] @ np.asarray(to_source)[:2, :2].T + np.asarray(to_source)[:2, 2]
    return out


def to_framed_pixels(points: np.ndarray, to_source: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_source_pixels`."""
    return to_source_pixels(points, np.linalg.inv(np.asarray(to_source, np.float64)))


def warp_to_source(image: np.ndarray, to_source: np.ndarray, source_size: tuple[int, int],
                   nearest: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A framed image ``(h, w[, C])`` drawn into the photo's pixels.

    Args:
        image: the framed image (any size: a render at ``k`` times the frame size maps back with
            ``to_source`` scaled by ``1 / k``, see :func:`dmap.frontend.overlay.render_scale`).
        to_source: framed pixel -> photo pixel, for this image's pixels.
        source_size: ``(H, W)`` of the photo.
        nearest: nearest-neighbour sampling (labels) instead of bilinear.

    Returns:
        ``(H, W[, C])`` float32 image in the photo's pixels and ``(H, W)`` float32 coverage in [0, 1]
        (0 where the framed image does not reach).
    """
    import cv2

    back = np.linalg.inv(np.asarray(to_source, np.float64))
    # cv2 indexes pixel centres at integers: index = continuous - 0.5, on both sides of the map
    m = back[:2].copy()
    m[:, 2] += back[:2, :2] @ np.array([0.5, 0.5]) - 0.5
    h, w = int(source_size[0]), int(source_size[1])
    flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
    src = np.ascontiguousarray(np.asarray(image, np.float32))
    out = cv2.warpAffine(src, m, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    ones = np.ones(src.shape[:2], np.float32)
    cover = cv2.warpAffine(ones, m, (w, h), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if src.ndim == 3 and out.ndim == 2:
        out = out[..., None]
    return out, cover


def crop_camera(camera: Any, to_source: np.ndarray, size: int = FRAME_SIZE) -> Any:
    """The camera of a crop: an orthographic photo camera seen through ``to_source``.

    Returns:
        An ``OrthographicCamera`` of ``size x size`` pixels, or ``None`` when ``camera`` is ``None``
        or not orthographic (a pinhole camera's crop is off-centre, which the pinhole camera of
        dmap cannot describe; the body estimator then frames its own).
    """
    from dmap.geometry.camera import OrthographicCamera

    if not isinstance(camera, OrthographicCamera):
        return None
    a, x0, y0 = float(to_source[0, 0]), float(to_source[0, 2]), float(to_source[1, 2])
    s = camera.pixel_size
    centre = (camera.center[0] + (a * size / 2.0 + x0 - camera.width / 2.0) * s,
              camera.center[1] - (a * size / 2.0 + y0 - camera.height / 2.0) * s)
    return OrthographicCamera(height=size, width=size, extent=s * a * size, center=centre,
                              z_front=camera.z_front, z_back=camera.z_back)


def touching_edges(mask: np.ndarray) -> list[str]:
    """The edges of the image (``top``, ``bottom``, ``left``, ``right``) that a mask touches."""
    m = np.asarray(mask, bool)
    edges = {"top": m[0].any(), "bottom": m[-1].any(), "left": m[:, 0].any(), "right": m[:, -1].any()}
    return [name for name, touches in edges.items() if touches]


def frame(inp: Any, segmentation: Any, size: int = FRAME_SIZE, margin: float = FRAME_MARGIN,
          on: str = "garment", box: tuple[float, float, float, float] | None = None) -> Any:
    """Crop and scale an input and its segmentation into the networks' frame.

    Args:
        inp: the photo (``dmap.types.ImageInput``).
        segmentation: its segmentation (a :class:`~dmap.frontend.types.PersonSegmentation` keeps
            its person mask, extended beyond the photo's edges where the person is cut).
        size: side of the framed image.
        margin: border around the box (fraction of its larger side).
        on: ``"garment"`` (the garment mask's box, as the networks were trained), ``"person"``
            (the person mask's box) or ``"box"`` (``box``).
        box: ``(x0, y0, x1, y1)`` photo pixels when ``on="box"``.

    Returns:
        ``dmap.types.Framing``: a :class:`~dmap.frontend.types.FramedInput`, the framed
        segmentation and ``to_source``.

    Raises:
        InputError: nothing to frame (empty mask, no person mask for ``on="person"``, no box), or
            the box is too small (:data:`MIN_GARMENT_PIXELS`).
    """
    from dmap.frontend.types import FramedInput, PersonSegmentation, person_mask_of
    from dmap.types import Framing

    person = person_mask_of(segmentation)
    if on == "garment":
        box = mask_box(segmentation.garment_mask)
    elif on == "person":
        if person is None:
            raise InputError("framer.on=person needs a segmenter that gives a person mask (segmenter=grabcut with "
                             "person_box=...); use framer.on=garment")
        box = mask_box(person)
    elif on == "box":
        if box is None or len(box) != 4:
            raise InputError("framer.on=box needs framer.box=[x0,y0,x1,y1] in photo pixels")
    else:
        raise InputError(f"framer.on={on!r} is not one of garment, person, box")
    window = frame_window(box, margin)
    if window.side < size / 2:
        _log.warning("%s: the framed box is %d pixels; it is enlarged %.1f times to %d (the result is blurred)",
                     inp.name, window.side, size / window.side, size)
    edges = touching_edges(segmentation.garment_mask)
    if edges:
        _log.warning("%s: the garment touches the photo's %s edge: it goes on outside the photo, and the "
                     "reconstruction guesses what is cut off", inp.name, " and ".join(edges))
    to_source = window.to_source(size)
    camera = crop_camera(inp.camera, to_source, size)
    framed_mask = crop_mask(segmentation.garment_mask, window, size)
    if not framed_mask.any():
        raise InputError("the garment mask vanishes when framed (it is thinner than a framed pixel); "
                         "check the segmentation")
    framed_person = None if person is None else crop_mask(person, window, size, extend=True) | framed_mask
    framed_segmentation = PersonSegmentation(framed_mask, segmentation.category, segmentation.score, framed_person)
    framed = FramedInput(image=crop(inp.image, window, size), camera=camera, category=inp.category,
                         name=inp.name, to_source=to_source, source_size=inp.size,
                         source_segmentation=segmentation)
    return Framing(framed, framed_segmentation, to_source)
