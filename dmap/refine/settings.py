"""Settings of the garment and body refinements (paper Sec. 4.3.3-4.3.4), importable without torch.

:class:`GarmentRefinerSettings` is every setting of the method: the two phases (``ndf``: the neural
displacement field, Eq. nn; ``vertices``: the free vertices), each switchable with its iterations
and learning rate, the weights of the terms of Eq. (postrefine) (``weights``) and how often
visibility is recomputed. The ``displacement_field`` garment refiner's config extends it, so its
override paths are these field paths (``garment_refiner.ndf.iterations=100``).

:class:`BodyRefineSettings` is every setting of the body refinement (Eq. bodyrefine): the weights of
its terms (:class:`BodyLossWeights`), the iterations and the learning rates of pose, shape and
translation; the ``anny_fit`` body refiner's config extends it (``body_refiner.weights.order=2``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dmap._settings import check_range, nested

__all__ = ["LossWeights", "FieldConfig", "VertexConfig", "GarmentRefinerSettings", "BodyLossWeights",
           "BodyRefineSettings"]


@dataclass
class LossWeights:
    """Weights of the terms of Eq. (postrefine); 0 switches a term off.

    The image terms are means over the points they see, in centimetres (squared) so that a
    weight of 1 makes a 1 cm misfit cost 1; the physics terms are the energies of
    ``dmap.physics`` in joules against G_rest's flat pattern.

    Attributes:
        mask: L_mask, outside part: every vertex projecting outside the garment mask of a view is
            pulled back by its distance to the mask (``dmap.geometry.silhouette.SilhouetteDistance``,
            not where the body hides it), squared, in cm^2.
        coverage: L_mask, inside part: every garment pixel that no face of the garment covers pulls
            its nearest projected vertex (cm^2 of image distance).
        depth: L_depth: visible vertices against the garment depth D^g at their pixel (cm^2).
        normal: L_normal: ``1 - cos`` between a visible vertex's normal and N_F / N_B at its pixel.
        uv: L_uv in the image: a visible vertex's own panel coordinates against C = (u, v, side) at
            its pixel, in centimetres of fabric (UV units times the category's scale), squared.
        uv_map: L_uv as Eq. (luv) writes it: the UV map of G read at the observed cells of M~
            against U~ (cm^2).
        strain, bending, gravity, collision: L_phys (Eq. lphys), joules: St. Venant-Kirchhoff
            membrane strain and bending against the flat pattern of G_rest, gravitational potential,
            the cubic penalty of the body's collision margin.
    """

    mask: float = 1.0
    coverage: float = 0.5
    depth: float = 1.0
    normal: float = 1.0
    uv: float = 0.3
    uv_map: float = 1.0
    strain: float = 5.0
    bending: float = 5.0
    gravity: float = 1.0
    collision: float = 50.0

    def __post_init__(self) -> None:
        for key, value in vars(self).items():
            check_range(f"weights.{key}", value, 0.0)


@dataclass
class FieldConfig:
    """The first phase: a neural displacement field ``Delta V = f_phi(V, V_rest)`` (Eq. nn).

    Attributes:
        enabled: run this phase (``false``: the vertex-only ablation, Fig. 8e).
        iterations: Adam steps on the field's parameters phi.
        lr: Adam's learning rate.
        hidden: width of the MLP's hidden layers.
        layers: number of hidden layers.
        frequencies: octaves of the sinusoidal encoding of V and V_rest (0: the coordinates alone);
            the lowest has a period of 2 m, so a few octaves stay smooth at garment scale.
        scale: metres of displacement per unit of the MLP's output (its last layer starts at 0, so
            the field starts as the identity).
    """

    enabled: bool = True
    iterations: int = 60
    lr: float = 2e-3
    hidden: int = 128
    layers: int = 3
    frequencies: int = 4
    scale: float = 0.05

    def __post_init__(self) -> None:
        check_range("ndf.iterations", self.iterations, 0)
        check_range("ndf.lr", self.lr, 0.0, low_open=True)
        check_range("ndf.hidden", self.hidden, 1)
        check_range("ndf.layers", self.layers, 1)
        check_range("ndf.frequencies", self.frequencies, 0, 12)
        check_range("ndf.scale", self.scale, 0.0, low_open=True)


@dataclass
class VertexConfig:
    """The second phase: the vertex positions themselves (fine detail the field smooths away).

    Attributes:
        enabled: run this phase (``false``: the field-only ablation, Fig. 8d).
        iterations: Adam steps on the vertex offsets.
        lr: Adam's learning rate, metres per step.
    """

    enabled: bool = True
    iterations: int = 40
    lr: float = 2e-4

    def __post_init__(self) -> None:
        check_range("vertices.iterations", self.iterations, 0)
        check_range("vertices.lr", self.lr, 0.0, low_open=True)


@dataclass
class GarmentRefinerSettings:
    """Every setting of the garment refinement (paper Sec. 4.3.3).

    Attributes:
        ndf: the displacement-field phase (:class:`FieldConfig`).
        vertices: the free-vertex phase (:class:`VertexConfig`).
        weights: the terms of Eq. (postrefine) (:class:`LossWeights`), the same in both phases.
        visibility_every: iterations between two visibility updates (the ray caster finds which
            vertices each view sees and which garment pixels no face covers).
        visibility_tolerance: metres a vertex may lie behind the first surface on its ray (the
            garment or the body) and still count as seen.
        sliver_angle: degrees; faces of G_rest's pattern with a smaller angle get no strain term
            (their near-singular rest shape makes its gradient explode).
        strain_trust: a face of G_rest's pattern that the prior's garment stretches or compresses by
            more than this (an edge, ``|l / l_rest - 1|``) gets the prior's triangle as its rest shape
            in the strain term instead (a fitted pattern does not describe every face of the garment
            fitted to U~; 0: always the pattern, as the paper).
        max_step: metres; a phase whose vertices move further than this from the prior's garment
            in one iteration, or produce NaN, stops with ``NumericalError``.
        progress: show a progress bar per phase.
        seed: seed of the field's initial weights.
    """

    ndf: FieldConfig = field(default_factory=FieldConfig)
    vertices: VertexConfig = field(default_factory=VertexConfig)
    weights: LossWeights = field(default_factory=LossWeights)
    visibility_every: int = 10
    visibility_tolerance: float = 0.01
    sliver_angle: float = 2.0
    strain_trust: float = 0.03
    max_step: float = 0.05
    progress: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        self.ndf = nested(FieldConfig, self.ndf)
        self.vertices = nested(VertexConfig, self.vertices)
        self.weights = nested(LossWeights, self.weights)
        check_range("visibility_every", self.visibility_every, 1)
        check_range("visibility_tolerance", self.visibility_tolerance, 0.0)
        check_range("sliver_angle", self.sliver_angle, 0.0, 30.0)
        check_range("strain_trust", self.strain_trust, 0.0)
        check_range("max_step", self.max_step, 0.0, low_open=True)


@dataclass
class BodyLossWeights:
    """Weights of the terms of Eq. (bodyrefine); 0 switches a term off.

    Geometric residuals are in centimetres (a 1 cm misfit costs 1, squared where squared); the
    priors are in the units of the parameters.

    Attributes:
        mask: L_mask, outside part: every vertex of a body part that the garment covers
            (``BodyRefineSettings.clothed_fraction``) and that no other part of the body hides is
            pulled back inside the garment masks by its distance to them, squared (cm^2, mean over
            those vertices).
        coverage: L_mask, inside part: every garment pixel where the garment wraps the body (its
            front and back surfaces, seen in the two views, are ``min_thickness`` apart) and that
            the body does not cover pulls the nearest projected body vertex (cm^2 of image distance).
        order: L_order (Eq. lorder): ``ReLU(D^g - D^b + delta)`` at every body vertex that projects
            onto garment pixels, front and mirrored back (cm, mean over those vertices).
        joints: L_joint: squared image distance of the body's projected COCO keypoints to the
            observed 2D keypoints (cm^2 at the keypoint's depth, mean over the visible ones).
        shape: the shape regulariser: ``||beta - beta_0||^2`` over the six anny phenotype values
            (each in [0, 1]) against the estimate's.
        pose: the pose prior: ``||theta - theta_0||^2`` over the rotation vectors of every posed bone
            but the root (radians^2) against the estimate's.
    """

    mask: float = 1.0
    coverage: float = 0.1
    order: float = 1.0
    joints: float = 1.0
    shape: float = 10.0
    pose: float = 1.0

    def __post_init__(self) -> None:
        for key, value in vars(self).items():
            check_range(f"weights.{key}", value, 0.0)


@dataclass
class BodyRefineSettings:
    """Every setting of the body refinement (paper Sec. 4.3.4, Eq. bodyrefine).

    Attributes:
        weights: the terms (:class:`BodyLossWeights`).
        iterations: Adam steps on pose, shape and translation together (0: the body is only
            re-rendered).
        pose_lr: Adam's learning rate of the bone rotation vectors (radians per step).
        shape_lr: of the anny phenotype values (per step; they stay clamped to [0, 1]).
        translation_lr: of the body's translation (metres per step).
        order_margin: delta of Eq. (lorder), metres: the body may lie this far in front of the
            garment surface before the order term counts it.
        clothed_fraction: a body part counts as covered by the garment (the mask term keeps it
            inside the garment masks) when at least this fraction of its pixels in the estimate's
            S_F and S_B are garment pixels.
        min_thickness: metres between the garment's front and back surfaces (D_F^g and D_B^g at the
            same pixel) above which the body is taken to fill the pixel (the coverage term).
        visibility_every: iterations between two renders of the current body (its depth decides
            which vertices another part of the body hides, and which pixels it covers).
        hidden_tolerance: metres behind the body's own surface at which a vertex counts as hidden.
        max_step: metres; an iteration that moves a vertex further than this, or produces NaN,
            stops with ``NumericalError``.
        progress: show a progress bar.
    """

    weights: BodyLossWeights = field(default_factory=BodyLossWeights)
    iterations: int = 100
    pose_lr: float = 0.01
    shape_lr: float = 0.01
    translation_lr: float = 0.002
    order_margin: float = 0.005
    clothed_fraction: float = 0.95
    min_thickness: float = 0.1
    visibility_every: int = 10
    hidden_tolerance: float = 0.01
    max_step: float = 0.1
    progress: bool = False

    def __post_init__(self) -> None:
        self.weights = nested(BodyLossWeights, self.weights)
        check_range("iterations", self.iterations, 0)
        for key in ("pose_lr", "shape_lr", "translation_lr", "max_step"):
            check_range(key, getattr(self, key), 0.0, low_open=True)
        check_range("order_margin", self.order_margin, 0.0)
        check_range("clothed_fraction", self.clothed_fraction, 0.0, 1.0)
        check_range("min_thickness", self.min_thickness, 0.0)
        check_range("visibility_every", self.visibility_every, 1)
        check_range("hidden_tolerance", self.hidden_tolerance, 0.0)
