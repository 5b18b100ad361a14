"""What the photo front end adds to the stage types, as subclasses the rest of dmap takes unchanged.

:class:`PersonSegmentation` is a :class:`~dmap.types.Segmentation` that also says where the whole
person is (garment, skin, hair, other clothes): the body fit keeps the body inside it. A segmenter
that has no person mask returns a plain ``Segmentation``.

:class:`FramedInput` is the :class:`~dmap.types.ImageInput` the ``person_box`` framer hands on: the
crop in the networks' frame, which remembers the map back to the photo (``to_source``, the same as
``Framing.to_source``) and the segmentation in the photo's own pixels, because the body estimator
receives only the framed input and fits the body to the whole person, parts outside the crop
included. :class:`PhotoInput` is the ``ImageInput`` of a photo file, which remembers how it was
loaded (a huge photo is reduced: boxes and keypoints given in the file's pixels are scaled).
Every stage that expects an ``ImageInput`` takes these as one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dmap.types import ImageInput, Segmentation, check_array, check_optional

__all__ = ["PhotoInput", "PersonSegmentation", "FramedInput", "person_mask_of", "source_view", "file_scale"]


@dataclass(frozen=True)
class PhotoInput(ImageInput):
    """A photo as ``dmap.frontend.images`` loaded it.

    Attributes (besides ``image``, ``camera``, ``category``, ``name``):
        original_size: ``(H, W)`` of the file (after its EXIF orientation).
        scale: pixels of ``image`` per pixel of the file (below 1 when a huge photo was reduced):
            boxes and keypoints given in the file's pixels are scaled by it.
        notes: the conversions made on loading (grayscale, 16-bit, alpha, reduction).
    """

    original_size: tuple[int, int] = (0, 0)
    scale: float = 1.0
    notes: tuple[str, ...] = ()


def file_scale(inp: ImageInput) -> float:
    """Pixels of ``inp.image`` per pixel of the file it came from (1 for anything but a reduced photo)."""
    return float(getattr(inp, "scale", 1.0))


@dataclass(frozen=True)
class PersonSegmentation(Segmentation):
    """A garment segmentation with the whole person's mask.

    Attributes (besides ``garment_mask``, ``category``, ``score``):
        person_mask: ``(H, W)`` bool, every pixel of the person (a superset of the garment
            mask), or ``None`` when the segmenter did not find one.
    """

    person_mask: np.ndarray | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        sizes: dict[str, int] = {}
        check_array("PersonSegmentation", "garment_mask", self.garment_mask, ("H", "W"), "bool", sizes)
        check_optional("PersonSegmentation", "person_mask", self.person_mask, ("H", "W"), "bool", sizes)


@dataclass(frozen=True)
class FramedInput(ImageInput):
    """The input cropped into the networks' frame, with the way back to the photo.

    Attributes (besides ``image``, ``camera``, ``category``, ``name`` of the framed crop):
        to_source: ``(3, 3)`` float, framed pixel ``(x, y, 1)`` -> the photo's pixel (as
            ``Framing.to_source``).
        source_size: ``(H, W)`` of the photo.
        source_segmentation: the segmenter's answer in the photo's pixels, or ``None``.
    """

    to_source: np.ndarray = field(default_factory=lambda: np.eye(3))
    source_size: tuple[int, int] = (0, 0)
    source_segmentation: Segmentation | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        check_array("FramedInput", "to_source", self.to_source, (3, 3), "float")


def person_mask_of(segmentation: Segmentation) -> np.ndarray | None:
    """The person mask of a segmentation (``None`` for one without)."""
    return getattr(segmentation, "person_mask", None)


def source_view(inp: ImageInput, segmentation: Segmentation,
                original: ImageInput | None = None) -> tuple[ImageInput, Segmentation, np.ndarray]:
    """The photo, its segmentation and the map from ``inp``'s pixels to the photo's.

    A :class:`FramedInput` knows them; any other input is its own source (identity map).

    Args:
        inp: the input a stage received (framed or not).
        segmentation: the segmentation it received with it.
        original: the input as given to the pipeline (``ctx.input``), the photo of a framed input.

    Returns:
        ``(photo input, its segmentation, (3, 3) framed -> photo pixels)``.
    """
    if isinstance(inp, FramedInput) and original is not None and original.size == tuple(inp.source_size):
        return original, inp.source_segmentation or segmentation, np.asarray(inp.to_source, np.float64)
    return inp, segmentation, np.eye(3)
