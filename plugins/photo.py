"""Photo front end without training (issue 21): the ``person_box`` framer, the ``grabcut``
segmenter, and the ``keypoint_fit``, ``onnx`` and (optional, with the user's own model file) ``smpl``
body estimators.

Adapters around ``dmap.frontend`` (``docs/photo.md``): each config nests the method's settings
(``dmap.frontend.settings``), the factories check the config and import their back ends, the
stages call the core's functions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional

from dmap._settings import as_choice, check_range, nested
from dmap.errors import ConfigError, InputError
from dmap.frontend.settings import (BodyResolution, FrameOn, GarmentCategory, GrabCutSettings, KeypointFitSettings,
                                    KeypointSettings, KeypointSource)
from dmap.hookspecs import hookimpl

__all__ = ["PersonBoxFramerConfig", "GrabCutSegmenterConfig", "KeypointFitConfig", "OnnxBodyConfig", "SmplBodyConfig"]


@dataclass
class PersonBoxFramerConfig:
    """Crop and scale the garment (or the person, or a box) into the networks' frame.

    Attributes:
        on: ``garment`` (the garment mask's box, as the networks were trained), ``person`` (the
            person mask's box) or ``box``.
        box: ``[x0, y0, x1, y1]`` in the photo file's pixels, for ``on=box``.
        size: side of the framed image (the networks': 128).
        margin: border around the box, a fraction of its larger side (the synthetic world's: 0.08).
    """

    name: str = "person_box"
    on: FrameOn = FrameOn.garment
    box: Optional[List[float]] = None
    size: int = 128
    margin: float = 0.08

    def __post_init__(self) -> None:
        self.on = as_choice(FrameOn, self.on, "framer.on")
        check_range("framer.size", self.size, 32, 1024)
        check_range("framer.margin", self.margin, 0.0, 1.0)


@dataclass
class GrabCutSegmenterConfig:
    """OpenCV GrabCut from a box or a mask; the category from the command line.

    Attributes:
        box: ``[x0, y0, x1, y1]`` around the garment, in the photo file's pixels (column, row).
        mask: a rough garment mask to start from instead of (or inside) the box: an image file of
            the photo's size, nonzero = garment.
        person_box: ``[x0, y0, x1, y1]`` around the whole person: a second cut gives the person
            mask the body fit keeps the body inside.
        person_mask: a person mask file to start that cut from instead (or inside the box).
        category: the garment's category (GrabCut cannot tell): skirt, trousers, shirt, open_shirt.
        grabcut: GrabCut's own settings.
    """

    name: str = "grabcut"
    box: Optional[List[float]] = None
    mask: str = ""
    person_box: Optional[List[float]] = None
    person_mask: str = ""
    category: Optional[GarmentCategory] = None
    grabcut: GrabCutSettings = field(default_factory=GrabCutSettings)

    def __post_init__(self) -> None:
        self.grabcut = nested(GrabCutSettings, self.grabcut)
        if self.category is not None:
            self.category = as_choice(GarmentCategory, self.category, "segmenter.category")


@dataclass
class KeypointFitConfig:
    """anny fitted to 2D keypoints and the person silhouette.

    Attributes:
        keypoints: where the 2D keypoints come from (a JSON file or a keypoint model).
        fit: the fit's settings (``dmap.frontend.settings.KeypointFitSettings``).
        threads: torch CPU threads (0 = leave torch's setting).
    """

    name: str = "keypoint_fit"
    keypoints: KeypointSettings = field(default_factory=KeypointSettings)
    fit: KeypointFitSettings = field(default_factory=KeypointFitSettings)
    threads: int = 0

    def __post_init__(self) -> None:
        self.keypoints = nested(KeypointSettings, self.keypoints)
        self.fit = nested(KeypointFitSettings, self.fit)
        check_range("body_estimator.threads", self.threads, 0)


@dataclass
class OnnxBodyConfig:
    """A human-mesh-recovery network meeting dmap's ONNX body contract (anny parameters and camera).

    Attributes:
        model_path: the ``.onnx`` file (a path or an asset URI).
        resolution: the anny mesh of the estimate.
        threads: onnxruntime intra-op threads (0 = its default).
    """

    name: str = "onnx"
    model_path: str = "???"
    resolution: BodyResolution = BodyResolution.full
    threads: int = 0

    def __post_init__(self) -> None:
        self.resolution = as_choice(BodyResolution, self.resolution, "body_estimator.resolution")


@dataclass
class SmplBodyConfig:
    """anny fitted to an SMPL body: the user's own SMPL model file and an SMPL network's parameters.

    Optional: dmap ships no SMPL file and never needs one (``docs/photo.md``, "SMPL").

    Attributes:
        model_file: the SMPL model as a ``.npz`` of its arrays (required; a ``.pkl`` is refused).
        params: an SMPL parameter file (JSON, ``dmap.frontend.smpl.read_smpl_params``), or a folder
            holding ``<input name>.json`` (required).
        fit: the anny fit's settings (``dmap.frontend.settings.KeypointFitSettings``).
        threads: torch CPU threads (0 = leave torch's setting).
    """

    name: str = "smpl"
    model_file: str = "???"
    params: str = "???"
    fit: KeypointFitSettings = field(default_factory=KeypointFitSettings)
    threads: int = 0

    def __post_init__(self) -> None:
        self.fit = nested(KeypointFitSettings, self.fit)
        check_range("body_estimator.threads", self.threads, 0)


class PersonBoxFramer:
    """``dmap.frontend.framing.frame`` with the config's box scaled to the loaded photo."""

    def __init__(self, config: PersonBoxFramerConfig) -> None:
        if config.on == FrameOn.box and (config.box is None or len(config.box) != 4):
            raise ConfigError("framer.on=box needs framer.box=[x0,y0,x1,y1] (photo pixels)")
        self.config = config

    def frame(self, inp, segmentation, ctx):
        from dmap.frontend.framing import frame
        from dmap.frontend.types import file_scale

        c = self.config
        box = None if c.box is None else tuple(float(v) * file_scale(inp) for v in c.box)
        return frame(inp, segmentation, c.size, c.margin, str(c.on), box)


class GrabCutSegmenter:
    """GrabCut of the garment (and of the person, when a person box or mask is given)."""

    def __init__(self, config: GrabCutSegmenterConfig) -> None:
        if config.box is None and not config.mask:
            raise ConfigError("segmenter=grabcut needs segmenter.box=[x0,y0,x1,y1] around the garment (photo pixels) "
                              "or segmenter.mask=<mask image>")
        if config.category is None:
            raise ConfigError("segmenter=grabcut cannot tell the garment's category: give segmenter.category="
                              "skirt, trousers, shirt or open_shirt")
        self.config = config

    def segment(self, inp, ctx):
        from dmap.frontend.grabcut import grabcut
        from dmap.frontend.types import PersonSegmentation, file_scale

        c, g = self.config, self.config.grabcut
        scale = file_scale(inp)

        def cut(box, mask_file, what):
            box = None if box is None else [float(v) * scale for v in box]
            mask = _read_mask(mask_file, inp.size, what) if mask_file else None
            return grabcut(inp.image, box, mask, g.iterations, g.work_side, g.sure_fraction, g.min_piece,
                           what=f"segmenter.{what}")

        garment = cut(c.box, c.mask, "box")
        person = None
        if c.person_box is not None or c.person_mask:
            person = cut(c.person_box, c.person_mask, "person_box") | garment
        return PersonSegmentation(garment, str(c.category), 1.0, person)


def _read_mask(path: str, size: tuple[int, int], what: str):
    """A mask image file as ``(H, W)`` bool of the photo's size (resized when the photo was reduced)."""
    import cv2
    import numpy as np

    from dmap.frontend.images import read_image

    loaded = read_image(path, max_side=1 << 30, min_side=1)
    m = loaded.image.max(axis=0) > 0.5 / 255
    h, w = size
    if m.shape != (h, w):
        if abs(m.shape[1] / m.shape[0] - w / h) > 0.01:
            raise InputError(f"segmenter.{what.replace('box', 'mask')} {path} is {m.shape[1]} x {m.shape[0]} but "
                             f"the photo is {w} x {h}")
        m = cv2.resize(m.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) >= 0.5
    return m


class KeypointFitBodyEstimator:
    """``dmap.frontend.body_fit.fit_body`` on keypoints from a file or a keypoint model."""

    def __init__(self, config: KeypointFitConfig) -> None:
        from dmap.frontend.keypoints import load_keypoint_model

        k = config.keypoints
        if k.source == KeypointSource.file and not k.file:
            raise ConfigError("body_estimator.keypoints.source=file needs body_estimator.keypoints.file=<file.json>")
        self.model = None
        if k.source == KeypointSource.model or (k.source == KeypointSource.auto and not k.file):
            self.model = load_keypoint_model(k.model)
        self.config = config

    def estimate(self, inp, segmentation, ctx):
        from dmap._torch import set_threads
        from dmap.frontend.body_fit import body_estimate, fit_body
        from dmap.frontend.framing import to_source_pixels
        from dmap.frontend.keypoints import check_keypoints, input_file, read_keypoints
        from dmap.frontend.types import file_scale, person_mask_of, source_view

        c = self.config
        set_threads(c.threads)
        photo, photo_seg, to_photo = source_view(inp, segmentation, ctx.input)
        if self.model is None:
            path = input_file(c.keypoints.file, ctx.input.name)
            keypoints = read_keypoints(path, photo.size, file_scale(photo))
        else:
            framed = check_keypoints(self.model(inp.image, segmentation.garment_mask),
                                     f"keypoint model {c.keypoints.model}")
            keypoints = to_source_pixels(framed, to_photo)
        fit = fit_body(keypoints, photo.size, person_mask_of(photo_seg), photo_seg.garment_mask, c.fit,
                       c.keypoints.min_keypoints)
        return body_estimate(fit, to_photo, inp.size, keypoints, c.fit.z_pad)


class OnnxBodyEstimator:
    """An ONNX human-mesh-recovery network (``dmap.frontend.hmr``) on the framed image."""

    def __init__(self, config: OnnxBodyConfig) -> None:
        from dmap.frontend.hmr import HmrNetwork
        from dmap.registry import resolve_asset

        self.net = HmrNetwork(resolve_asset(config.model_path), config.threads)
        self.config = config

    def estimate(self, inp, segmentation, ctx):
        return self.net.estimate(inp.image, str(self.config.resolution))


class SmplBodyEstimator:
    """anny fitted to the keypoints and silhouette of a posed SMPL body (``dmap.frontend.smpl``)."""

    def __init__(self, config: SmplBodyConfig) -> None:
        from dmap.frontend.smpl import SmplModel
        from dmap.registry import resolve_asset

        self.model = SmplModel(resolve_asset(config.model_file))
        self.config = config

    def estimate(self, inp, segmentation, ctx):
        from dmap._torch import set_threads
        from dmap.frontend.body_fit import body_estimate, fit_body
        from dmap.frontend.keypoints import input_file
        from dmap.frontend.smpl import read_smpl_params, smpl_observations
        from dmap.frontend.types import source_view

        c = self.config
        set_threads(c.threads)
        photo, photo_seg, to_photo = source_view(inp, segmentation, ctx.input)
        path = input_file(c.params, ctx.input.name, "SMPL parameter file", "body_estimator.params")
        smpl = smpl_observations(self.model, read_smpl_params(path), photo.size)
        fit = fit_body(smpl["keypoints"], photo.size, smpl["silhouette"], photo_seg.garment_mask, c.fit)
        return body_estimate(fit, to_photo, inp.size, smpl["keypoints"], c.fit.z_pad)


def _framer(config):
    return PersonBoxFramer(nested(PersonBoxFramerConfig, config))


def _segmenter(config):
    return GrabCutSegmenter(nested(GrabCutSegmenterConfig, config))


def _keypoint_fit(config):
    return KeypointFitBodyEstimator(nested(KeypointFitConfig, config))


def _onnx_body(config):
    return OnnxBodyEstimator(nested(OnnxBodyConfig, config))


def _smpl_body(config):
    return SmplBodyEstimator(nested(SmplBodyConfig, config))


@hookimpl
def dmap_register_components(registry):
    registry.add("framer", "person_box", _framer, PersonBoxFramerConfig,
                 "crops and scales the garment into the networks' 128-pixel orthographic frame (photos)")
    registry.add("segmenter", "grabcut", _segmenter, GrabCutSegmenterConfig,
                 "OpenCV GrabCut from a box or a mask; category from the command line")
    registry.add("body_estimator", "keypoint_fit", _keypoint_fit, KeypointFitConfig,
                 "anny fitted to 2D keypoints (JSON file or keypoint model) and the person silhouette")
    registry.add("body_estimator", "onnx", _onnx_body, OnnxBodyConfig,
                 "ONNX human-mesh-recovery network returning anny parameters (docs/photo.md)")
    registry.add("body_estimator", "smpl", _smpl_body, SmplBodyConfig,
                 "optional: anny fitted to an SMPL network's body, with your own SMPL model file (docs/photo.md)")
