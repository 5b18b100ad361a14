"""A colour-key garment segmenter, packaged as a third-party dmap plugin."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from dmap import hookimpl


@dataclass
class ColorKeyConfig:
    """Settings of the colour-key segmenter.

    Attributes:
        name: the registered name (filled in by dmap).
        threshold: minimum RGB distance (0..sqrt(3)) from the background colour.
        border: width in pixels of the image border used to estimate the background.
        category: the garment category to report (this segmenter cannot tell).
    """

    name: str = "color_key"
    threshold: float = 0.15
    border: int = 4
    category: str = "skirt"


class ColorKeySegmenter:
    """Segments the largest region that differs from the border colour."""

    def __init__(self, config: ColorKeyConfig) -> None:
        self.config = config

    def segment(self, inp, ctx):
        """The garment mask of ``inp.image`` (``ctx``, the run context, is not needed here)."""
        from scipy import ndimage

        from dmap.types import Segmentation

        image = np.asarray(inp.image, dtype=np.float32)
        b = int(self.config.border)
        border = np.concatenate(
            [image[:, :b].reshape(3, -1), image[:, -b:].reshape(3, -1),
             image[:, :, :b].reshape(3, -1), image[:, :, -b:].reshape(3, -1)], axis=1)
        background = np.median(border, axis=1)
        distance = np.linalg.norm(image - background[:, None, None], axis=0)
        mask = distance > float(self.config.threshold)
        labels, count = ndimage.label(mask)
        if count > 1:
            sizes = ndimage.sum(mask, labels, range(1, count + 1))
            mask = labels == (1 + int(np.argmax(sizes)))
        return Segmentation(mask, self.config.category, score=float(mask.mean() > 0))


@hookimpl
def dmap_register_components(registry):
    registry.add("segmenter", "color_key", ColorKeySegmenter, ColorKeyConfig,
                 "segments the garment from a plain background by colour distance")
