"""Settings of the photo front end's methods, importable without torch (the plugin configs nest them).

:class:`KeypointFitSettings` is every setting of the keypoint and silhouette fit of anny
(``dmap.frontend.body_fit``), with the weights of its terms (:class:`KeypointFitWeights`);
:class:`KeypointSettings` says where the 2D keypoints come from; :class:`GrabCutSettings` tunes
OpenCV's GrabCut (``dmap.frontend.grabcut``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dmap._settings import Choice, as_choice, check_range, nested

__all__ = ["GarmentCategory", "BodyResolution", "KeypointSource", "KeypointSettings", "KeypointFitWeights",
           "KeypointFitSettings", "GrabCutSettings", "FrameOn"]


class GarmentCategory(Choice):
    """A garment category (``dmap.types.CATEGORIES``)."""

    skirt = "skirt"
    trousers = "trousers"
    shirt = "shirt"
    open_shirt = "open_shirt"


class BodyResolution(Choice):
    """An anny mesh resolution (``dmap.body.RESOLUTIONS``)."""

    low = "low"
    full = "full"


class KeypointSource(Choice):
    """Where the 2D keypoints come from: ``auto`` (the file when one is given, else the model),
    ``file`` (a JSON file, ``dmap.frontend.keypoints``) or ``model`` (a keypoint function)."""

    auto = "auto"
    file = "file"
    model = "model"


class FrameOn(Choice):
    """What the framer frames: the garment mask's box (as the networks were trained), the person
    mask's box, or a box given in the config."""

    garment = "garment"
    person = "person"
    box = "box"


@dataclass
class KeypointSettings:
    """Where the 2D keypoints of the body fit come from.

    Attributes:
        source: :class:`KeypointSource`.
        file: a keypoint JSON file (``docs/photo.md``), or a folder holding ``<input name>.json``.
        model: ``"module:function"`` of a keypoint function ``f(image (3, H, W), garment_mask (H, W)) -> (K, 3)``
            run on the framed image (column, row, confidence in its pixels; K and order of
            ``dmap.frontend.keypoints.KEYPOINT_NAMES``); imported when the stage is built.
        min_keypoints: fewest keypoints with a positive confidence the fit accepts.
    """

    source: KeypointSource = KeypointSource.auto
    file: str = ""
    model: str = "dmap.photo.keypoints:estimate_keypoints"
    min_keypoints: int = 4

    def __post_init__(self) -> None:
        self.source = as_choice(KeypointSource, self.source, "keypoints.source")
        check_range("keypoints.min_keypoints", self.min_keypoints, 2)


@dataclass
class KeypointFitWeights:
    """Weights of the terms of the keypoint fit; 0 switches a term off.

    Image residuals are in centimetres at the starting scale (a 1 cm misfit costs 1, squared); the
    priors in the units of the parameters.

    Attributes:
        keypoints: squared image distance of the body's projected COCO keypoints to the observed
            ones, mean over the keypoints weighted by their confidence (cm^2).
        silhouette: squared distance outside the person mask of every body vertex (in an
            orthographic view every vertex lies inside the person's silhouette), mean (cm^2).
        coverage: every person pixel outside the garment mask (skin, hair, other clothes) that the
            body does not cover pulls the nearest projected vertex (cm^2).
        pose: the pose prior ``||theta||^2`` over every bone but the root, plus the root's tilt,
            towards the A-pose (radians^2).
        joint_limits: ``ReLU(|theta_b| - limit_b)^2`` over the bones, with the limits of the
            synthetic world (``dmap.synth.motion.JOINT_LIMITS``) (radians^2).
        shape: ``||beta - beta_mean||^2`` over the six anny phenotype values (anny's average
            adult, ``dmap.body.BodyShape()``).
    """

    keypoints: float = 1.0
    silhouette: float = 1.0
    coverage: float = 0.1
    pose: float = 2.0
    joint_limits: float = 100.0
    shape: float = 20.0

    def __post_init__(self) -> None:
        for key, value in vars(self).items():
            check_range(f"weights.{key}", value, 0.0)


@dataclass
class KeypointFitSettings:
    """Every setting of the keypoint and silhouette fit of anny (``dmap.frontend.body_fit``).

    Attributes:
        weights: the terms (:class:`KeypointFitWeights`).
        iterations: Adam steps on pose, shape, translation and scale together.
        pose_lr: learning rate of the bone rotation vectors and the root's yaw and tilt (radians).
        shape_lr: of the phenotype values (clamped to [0, 1]).
        translation_lr: of the body's translation (metres).
        scale_lr: of the log of the image scale (metres per pixel): orthographic images do not
            know the body's size, the shape prior does.
        fit_side: longer side (pixels) of the reduction of the photo the fit works on.
        resolution: the anny mesh the fit optimises (``low``: 1,229 vertices, ~10x faster).
        output_resolution: the mesh of the body estimate it returns (``full``: what the
            networks were trained with).
        yaw_steps: headings tried for the starting rigid alignment (every ``360 / yaw_steps`` degrees).
        visibility_every: iterations between two renders of the body (the coverage term's pixels).
        z_pad: metres between the body and the front and back camera planes.
        max_step: metres; an iteration that moves a vertex further, or NaN, stops the fit
            (``NumericalError``).
    """

    weights: KeypointFitWeights = field(default_factory=KeypointFitWeights)
    iterations: int = 120
    pose_lr: float = 0.03
    shape_lr: float = 0.02
    translation_lr: float = 0.005
    scale_lr: float = 0.01
    fit_side: int = 192
    resolution: BodyResolution = BodyResolution.low
    output_resolution: BodyResolution = BodyResolution.full
    yaw_steps: int = 36
    visibility_every: int = 10
    z_pad: float = 1.0
    max_step: float = 0.2

    def __post_init__(self) -> None:
        self.weights = nested(KeypointFitWeights, self.weights)
        self.resolution = as_choice(BodyResolution, self.resolution, "resolution")
        self.output_resolution = as_choice(BodyResolution, self.output_resolution, "output_resolution")
        check_range("iterations", self.iterations, 0)
        for key in ("pose_lr", "shape_lr", "translation_lr", "scale_lr", "z_pad", "max_step"):
            check_range(key, getattr(self, key), 0.0, low_open=True)
        check_range("fit_side", self.fit_side, 32, 2048)
        check_range("yaw_steps", self.yaw_steps, 1, 720)
        check_range("visibility_every", self.visibility_every, 1)


@dataclass
class GrabCutSettings:
    """Settings of OpenCV's GrabCut (``dmap.frontend.grabcut.grabcut``).

    Attributes:
        iterations: GrabCut iterations.
        work_side: longer side of the reduction of the photo the cut runs on.
        sure_fraction: with a start mask, pixels farther inside it than this fraction of its
            size are certain foreground.
        min_piece: pieces of the result smaller than this fraction of the largest are dropped.
    """

    iterations: int = 5
    work_side: int = 512
    sure_fraction: float = 0.15
    min_piece: float = 0.1

    def __post_init__(self) -> None:
        check_range("grabcut.iterations", self.iterations, 1, 50)
        check_range("grabcut.work_side", self.work_side, 64, 4096)
        check_range("grabcut.sure_fraction", self.sure_fraction, 0.0, 0.5)
        check_range("grabcut.min_piece", self.min_piece, 0.0, 1.0)
