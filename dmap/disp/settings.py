"""Settings of the DISP fit (paper Sec. 4.3.1-2), importable without torch.

:class:`DISPSettings` is every setting of the method, each in one place: the nested settings of the
steps (``latent_fit``, ``sampler``, ``guidance``, ``start``, ``carving``) and the few that belong to
the fit as a whole. The ``disp`` plugin's config extends it with where the weights are and where to
run, so its override paths are these field paths (``garment_prior.sampler.num_steps``). The defaults
are the paper's method except where a docstring says *deviation*; the settings marked *not in the
paper* are switches for experiments, off by default.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dmap._settings import Choice, as_choice, check_range, nested
from dmap.diffusion.settings import GuidanceConfig, GuidanceMode, SamplerConfig
from dmap.errors import ConfigError
from dmap.isp.settings import LatentFitConfig

__all__ = ["Start", "StartConfig", "OutputMask", "CarvingConfig", "PriorBackend", "Meshing", "DISPSettings",
           "RestSource"]


class Start(Choice):
    """Where the reverse diffusion of the completion starts."""

    noise = "noise"
    nearest_fill = "nearest_fill"
    skinned_rest = "skinned_rest"


@dataclass
class StartConfig:
    """Start of the completion (not in the paper, except ``kind=noise``).

    Attributes:
        kind: ``noise`` (the paper: reverse diffusion from pure noise), ``nearest_fill`` (SDEdit:
            U~ completed by nearest-neighbour filling inside ``M``, noised to ``strength * T``, then
            the remaining sampler steps with the same guidance) or ``skinned_rest`` (the same SDEdit
            from G_rest skinned to the body estimate -- the ISP baseline's garment,
            ``dmap.geometry.skinning.skin_rest_garment`` -- rasterised into ``M`` and moved
            smoothly onto U~ where U~ is observed, ``dmap.geometry.uvmap.blend_observations``).
        strength: fraction of the schedule run from the ``nearest_fill`` or ``skinned_rest`` start.
        skin_k, skin_smoothing: skinning of the ``skinned_rest`` start (as ``isp_skinning``). A
            residual prior skins with the settings it was trained with instead, and its
            ``skinned_rest`` start is the zero residual.
    """

    kind: Start = Start.noise
    strength: float = 0.5
    skin_k: int = 8
    skin_smoothing: int = 50

    def __post_init__(self) -> None:
        self.kind = as_choice(Start, self.kind, "start.kind")
        check_range("start.strength", self.strength, 0.0, 1.0, low_open=True)
        check_range("start.skin_k", self.skin_k, 1)
        check_range("start.skin_smoothing", self.skin_smoothing, 0)


class OutputMask(Choice):
    """Mask of the completed map ``U^``."""

    panel = "panel"
    intersect = "intersect"
    predicted = "predicted"


@dataclass
class CarvingConfig:
    """Silhouette carving and the silhouette cut of the pattern (not in the paper; both off).

    Attributes:
        distance: carving, in metres (0 = off). After the completion, each face of G whose centroid
            lies further than this outside the garment masks of *every* view (free space; the
            minimum over the views, so fabric that the body hides in one view is kept; with
            ``free_space_occlusion`` the maximum over the views that can see it) marks the UV cell
            under its pattern centroid as outside the panels (unless the cell is observed); z* is
            refitted from the first z* with the mirrored hinge on those cells
            (``dmap.isp.fit.fit_latent_to_mask``, ``outside_mask``) and G_rest is meshed again; G
            reads the same ``U^``. It removes fabric that the fitted pattern has and the garment
            has not, such as a web between trouser legs or under the arms.
        rounds: how many times carving may repeat (each round looks at the faces of the new pattern;
            it stops early when no new cell is found).
        weight: weight of the carved cells' hinge in the refit, relative to the observed cells'.
        trade: observed fabric is worth more than carved space: a refit may give up at most this many
            observed cells (that the pattern covered before it) per carved cell that it removes from
            the pattern; one that gives up more is repeated with half the weight (up to four tries),
            and carving stops when none passes.
        cut: the silhouette cut, in metres (0 = off). After the completion (and carving, if on), the
            pattern is cut where the garment that ``U^`` places there lies further than this outside
            the masks: the panel SDF is raised to the free-space distance of each meshing-grid node's
            point on ``U^`` (in UV units, ``dmap.isp.meshing.rest_garment_from_latent``, ``cut``) and
            G_rest is meshed again, so the new boundary follows the silhouette between the grid
            nodes. The centres of observed cells are never cut. Faces of the cut mesh whose centroid
            on ``U^`` is still further out are dropped (they span the gap between two parts that are
            each on the masks, a sleeve and the torso, two legs); with ``meshing=outline`` a vertex
            where such a dropped strip ends in a point then gets one copy per fan of faces, so no bow
            tie is left (``dmap.disp.fit.unpinch``). Unlike carving it needs no refit and
            reaches notches that the ISP's latent space cannot draw; ``z*`` then describes the pattern
            before the cut (``RestGarment.panel_mask`` and ``mesh`` are the cut one).
    """

    distance: float = 0.0
    rounds: int = 2
    weight: float = 10.0
    trade: float = 0.5
    cut: float = 0.0

    def __post_init__(self) -> None:
        for key in ("distance", "weight", "trade", "cut"):
            check_range(f"carving.{key}", getattr(self, key), 0.0)
        check_range("carving.rounds", self.rounds, 1)


class PriorBackend(Choice):
    """What runs the UV prior ``epsilon_theta``: torch, or onnxruntime on its ONNX form."""

    torch = "torch"
    onnx = "onnx"


class Meshing(Choice):
    """How G_rest is meshed from the pattern (``dmap.isp.meshing``): the regular grid clipped by the
    SDF (the authors' way) or the traced outline re-meshed by ``triangle`` with shared seam points."""

    grid = "grid"
    outline = "outline"


@dataclass
class DISPSettings:
    """Every setting of the DISP fit (``dmap.disp.fit.fit``), by step of paper Sec. 4.3.1-2.

    Attributes:
        latent_fit: step 1, Eq. (z): the ISP latent ``z*`` and the panel mask ``M``.
        grid_resolution: step 2: cells per side of the UV grid that is clipped into ``G_rest``. The
            posed mesh reads U^ at these vertices, so the grid sets how finely the mesh follows the
            R x R map and the panel outline (the SDF's zero level). A finer grid pays off when U^ is
            accurate and hurts when it is noisy: with ``disp-v4`` and the true mapping, the skinned
            start (``experiment=disp_from_skinned``, which sets 128) gains silhouette IoU and CD at
            128 against 64, while the completion from noise (this default) loses normal consistency,
            its cell-to-cell noise no longer averaged by coarse vertices (``docs/results.md`` has
            both). Twice the grid per side gives about four times the vertices. With
            ``meshing=outline`` it is the grid on which the outline is traced.
        meshing: step 2: ``grid`` (default, the authors' way: the grid clipped by the SDF, sewn by
            matching boundary vertices) or ``outline`` (not in the paper: the SDF's zero level traced
            on the grid, split into runs by the label field, each resampled at ``edge_length`` with
            the two sides of a seam sharing their points, re-meshed by ``triangle`` with angles of at
            least 30 degrees in UV and welded by index, as the synthetic garments are meshed): one
            piece without slivers, bow ties or misoriented edges, fit for a cloth simulator
            (``docs/results.md``, "Is the rest garment fit for simulation?"). Where the outline
            method fails on a pattern, the grid method meshes it and a warning is logged.
        edge_length: step 2, ``meshing=outline``: target edge length in UV units (0 = one cell of
            ``grid_resolution``, ``2 / grid_resolution``).
        sampler: step 3: the reverse process of the completion.
        guidance: step 3: the manifold guidance towards U~, M~ and M (and the free space).
        start: step 3: where the reverse process starts (not in the paper unless ``noise``).
        output_mask: step 3: mask of ``U^``: ``panel`` (default) = ISP's ``M``, so ``U^`` has a
            position in every cell of the recovered pattern and each vertex of ``G_rest`` reads its
            own cell; ``predicted`` (the prior's own mask channel) or ``intersect`` leave holes
            wherever the prior's mask disagrees with ``M``, and the vertices there would fall back
            to the nearest filled cell, flattening the garment.
        keep_observed: step 3: replace ``U^`` by ``U~`` on the observed cells after sampling (data
            consistency, not in the paper; default off).
        seed: step 3: seed of the sampler's noise.
        free_space_occlusion: the body hides fabric (default on; ``false`` is the behaviour before
            it existed): where a view shows the body, a point more than 5 mm behind the body's
            surface (the body estimate's depth images) is hidden in that view, which then says
            nothing about it, in the free-space term of the guidance, carving and the cut alike;
            carving and the cut then take the *maximum* over the views (out as soon as a view that
            can see the point shows free space there) instead of the minimum.
        carving: steps 3b and 3c (not in the paper): silhouette carving and the silhouette cut.
        denoiser: step 3: what runs the UV prior: ``torch`` (default) or ``onnx``, onnxruntime on the
            bundle's prior exported to ONNX (``docs/onnx.md``; the ``disp`` plugin's ``onnx_model``
            names another file). onnxruntime gives no Jacobian, so ``onnx`` needs
            ``guidance.mode=jacobian_free`` (the default) and refuses ``exact`` in one line; the
            latent fit and the meshing run the ISP in torch either way.
    """

    latent_fit: LatentFitConfig = field(default_factory=LatentFitConfig)
    grid_resolution: int = 64
    meshing: Meshing = Meshing.grid
    edge_length: float = 0.0
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    guidance: GuidanceConfig = field(default_factory=GuidanceConfig)
    start: StartConfig = field(default_factory=StartConfig)
    output_mask: OutputMask = OutputMask.panel
    keep_observed: bool = False
    seed: int = 0
    free_space_occlusion: bool = True
    carving: CarvingConfig = field(default_factory=CarvingConfig)
    denoiser: PriorBackend = PriorBackend.torch

    def __post_init__(self) -> None:
        self.latent_fit = nested(LatentFitConfig, self.latent_fit)
        self.sampler = nested(SamplerConfig, self.sampler)
        self.guidance = nested(GuidanceConfig, self.guidance)
        self.start = nested(StartConfig, self.start)
        self.carving = nested(CarvingConfig, self.carving)
        self.output_mask = as_choice(OutputMask, self.output_mask, "output_mask")
        self.denoiser = as_choice(PriorBackend, self.denoiser, "denoiser")
        self.meshing = as_choice(Meshing, self.meshing, "meshing")
        check_range("grid_resolution", self.grid_resolution, 4)
        check_range("edge_length", self.edge_length, 0.0)
        if self.denoiser == PriorBackend.onnx and self.guidance.mode == GuidanceMode.exact:
            raise ConfigError("denoiser=onnx runs the UV prior in onnxruntime, which gives no Jacobian for "
                              "guidance.mode=exact; use guidance.mode=jacobian_free or denoiser=torch")


class RestSource(Choice):
    """Where a baseline's rest garment (``M`` and G_rest) comes from: the synthetic sample's ground
    truth (``dmap.testing.true_rest_garment``) or the ISP fit of DISP's steps 1-2
    (``dmap.disp.fit.rest_garment``)."""

    oracle = "oracle"
    isp = "isp"
