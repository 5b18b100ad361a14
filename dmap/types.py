"""Data that flows between the stages of the reconstruction (paper Fig. 2).

Every type is a frozen dataclass whose array fields are NumPy arrays, checked on construction (type,
shape, dtype, finiteness): stages exchange NumPy, whatever they compute with inside (a torch stage
converts its tensors with ``.detach().cpu().numpy()`` before it returns them). Cameras satisfy
:class:`dmap.geometry.camera.Camera`. Frames and units follow ``docs/conventions.md``:
metres, world y up with the person facing +z; images ``(C, H, W)`` for one sample; the back view is
mirrored so that it overlays the front; UV maps ``(2, 3, R, R)`` with front panel first.

The symbols of the paper are given once per field: N_F, N_B (normals), S_F, S_B (body part
segmentation), D^b (body depth), C (pattern coordinates), D^g (garment depth), U~ and M~ (partial
UV map and mask), M (panel mask), z (ISP latent), G_rest (rest garment), G (posed garment).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Any, Mapping

import numpy as np

from dmap._checks import check_array as _check_any_array
from dmap._checks import check_choice
from dmap._checks import check_optional as _check_any_optional
from dmap.geometry.camera import Camera

CATEGORIES: tuple[str, ...] = ("skirt", "trousers", "shirt", "open_shirt")
"""Garment categories, in the index order used by category-conditioned networks."""

VIEWS: tuple[str, ...] = ("front", "back")

Array = np.ndarray
"""A NumPy array: the data passed between stages (torch tensors are refused with a hint)."""

check_array = partial(_check_any_array, numpy=True)
check_optional = partial(_check_any_optional, numpy=True)


def check_camera(owner: str, camera: Any) -> None:
    """``camera`` is ``None`` or satisfies :class:`~dmap.geometry.camera.Camera` (one-line error)."""
    if camera is not None and not isinstance(camera, Camera):
        from dmap.errors import InputError

        raise InputError(f"{owner}.camera is a {type(camera).__name__}, which is not a dmap.geometry.camera.Camera "
                         "(height, width, z_front, z_back, parallel_rays, project, unproject, ...)")


def category_index(category: str) -> int:
    """Index of ``category`` in :data:`CATEGORIES` (raises a clear error for unknown names)."""
    check_choice("garment", "category", category, CATEGORIES)
    return CATEGORIES.index(category)


@dataclass(frozen=True)
class ImageInput:
    """The input of one reconstruction.

    Attributes:
        image: RGB image, ``(3, H, W)`` float in [0, 1].
        camera: the camera that took the image (:class:`~dmap.geometry.camera.Camera`), used to render
            the body and to back-project pixels, or ``None``; for a photo the body estimator frames one.
        category: garment category if known, else ``None`` (the segmenter decides).
        name: a label for outputs and logs.

    A synthetic sample's ground truth is not part of the input: it rides beside it, in
    :class:`RunContext`.
    """

    image: Array
    camera: Camera | None = None
    category: str | None = None
    name: str = "input"

    def __post_init__(self) -> None:
        check_array("ImageInput", "image", self.image, (3, "H", "W"), "float")
        check_camera("ImageInput", self.camera)
        values = self.image
        if values.size and (values.min() < -1e-3 or values.max() > 1.0 + 1e-3):
            from dmap.errors import InputError

            raise InputError(
                f"ImageInput.image values span [{values.min():.3g}, {values.max():.3g}]; "
                "give an RGB image scaled to [0, 1]"
            )
        if self.category is not None:
            check_choice("ImageInput", "category", self.category, CATEGORIES)

    @property
    def size(self) -> tuple[int, int]:
        """``(H, W)`` of the image."""
        return int(self.image.shape[1]), int(self.image.shape[2])


@dataclass(frozen=True)
class Segmentation:
    """Output of the segmenter.

    Attributes:
        garment_mask: ``(H, W)`` bool, the target garment's visible pixels.
        category: one of :data:`CATEGORIES`.
        score: confidence in [0, 1].
    """

    garment_mask: Array
    category: str
    score: float = 1.0

    def __post_init__(self) -> None:
        check_array("Segmentation", "garment_mask", self.garment_mask, ("H", "W"), "bool")
        check_choice("Segmentation", "category", self.category, CATEGORIES)
        if not bool(self.garment_mask.sum() > 0):
            from dmap.errors import InputError

            raise InputError(
                "Segmentation.garment_mask is empty: the segmenter found no garment; "
                "check the image or pass a mask"
            )


@dataclass(frozen=True)
class Framing:
    """Output of the framer: the input in the frame the networks take (between segmenter and
    normal estimator).

    Attributes:
        input: the framed input: the image cropped and scaled so that the person fills the
            networks' image, and the camera of that crop (the crop of an orthographic camera is
            an orthographic camera); unchanged by the ``identity`` framer.
        segmentation: the segmentation in the framed image (same ``(H, W)`` as ``input.image``).
        to_source: ``(3, 3)`` float, the homogeneous map from framed pixel coordinates
            ``(x, y, 1)`` (``docs/conventions.md``) to those of the original image, with which
            results are mapped back onto it; the identity when nothing was framed.
    """

    input: ImageInput
    segmentation: Segmentation
    to_source: Array = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        check_array("Framing", "to_source", self.to_source, (3, 3), "float")
        image, mask = self.input.size, tuple(self.segmentation.garment_mask.shape)
        if image != mask:
            from dmap.errors import InputError

            raise InputError(f"Framing: the framed image is {image[0]}x{image[1]} but its garment mask is "
                             f"{mask[0]}x{mask[1]}; frame both the same way")


@dataclass(frozen=True)
class NormalMaps:
    """Garment normals of the front and (optionally) the back view.

    Attributes:
        front: N_F, ``(3, H, W)`` float, unit vectors in the front camera frame, 0 outside.
        front_mask: ``(H, W)`` bool, pixels where ``front`` is defined.
        back: N_B, ``(3, H, W)`` float in the mirrored back camera frame (``n_z > 0`` faces the
            back camera), or ``None`` before the back-normal model ran.
        back_mask: ``(H, W)`` bool, or ``None``.
    """

    front: Array
    front_mask: Array
    back: Array | None = None
    back_mask: Array | None = None

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        check_array("NormalMaps", "front", self.front, (3, "H", "W"), "float", sizes)
        check_array("NormalMaps", "front_mask", self.front_mask, ("H", "W"), "bool", sizes)
        check_optional("NormalMaps", "back", self.back, (3, "H", "W"), "float", sizes)
        check_optional("NormalMaps", "back_mask", self.back_mask, ("H", "W"), "bool", sizes)
        if (self.back is None) != (self.back_mask is None):
            from dmap.errors import InputError

            raise InputError("NormalMaps.back and NormalMaps.back_mask must be given together")


@dataclass(frozen=True)
class BodyEstimate:
    """The body under the garment and its renders (paper Sec. 4.1).

    Attributes:
        model: body model name (``'anny'`` built in, ``'smpl'`` as an optional plugin).
        params: the body model's parameters (shape and pose), name -> float array; enough to
            rebuild ``vertices`` with the model.
        vertices: ``(Vb, 3)`` float, posed body in world coordinates, metres.
        faces: ``(Fb, 3)`` int.
        part_ids: ``(Vb,)`` int, body part per vertex, 1..15 (``dmap.body.PART_NAMES``).
        part_seg_front: S_F, ``(H, W)`` int, part id of the body seen alone from the front, 0 = none.
        part_seg_back: S_B, ``(H, W)`` int, same for the (mirrored) back view.
        depth_front: D_F^b, ``(H, W)`` float, metres along the view axis, 0 where no body.
        depth_back: D_B^b, ``(H, W)`` float.
        keypoints2d: ``(K, 3)`` float, COCO keypoints (column, row, visibility) or ``None``.
        camera: the camera of the image (:class:`~dmap.geometry.camera.Camera`); a photo's body
            estimator frames it, a synthetic sample carries its own.
    """

    model: str
    params: Mapping[str, Array]
    vertices: Array
    faces: Array
    part_ids: Array
    part_seg_front: Array
    part_seg_back: Array
    depth_front: Array
    depth_back: Array
    keypoints2d: Array | None = None
    camera: Camera | None = None

    def __post_init__(self) -> None:
        s: dict[str, int] = {}
        check_array("BodyEstimate", "vertices", self.vertices, ("Vb", 3), "float", s)
        check_array("BodyEstimate", "faces", self.faces, (None, 3), "int", s)
        check_array("BodyEstimate", "part_ids", self.part_ids, ("Vb",), "int", s)
        for name in ("part_seg_front", "part_seg_back"):
            check_array("BodyEstimate", name, getattr(self, name), ("H", "W"), "int", s)
        for name in ("depth_front", "depth_back"):
            check_array("BodyEstimate", name, getattr(self, name), ("H", "W"), "float", s)
        check_optional("BodyEstimate", "keypoints2d", self.keypoints2d, (None, 3), "float")
        for key, value in self.params.items():
            if not isinstance(value, np.ndarray):
                from dmap.errors import InputError

                raise InputError(f"BodyEstimate.params[{key!r}] must be a NumPy array, got {type(value).__name__}")
        check_camera("BodyEstimate", self.camera)


@dataclass(frozen=True)
class MappingOutput:
    """Pixel-to-pattern and pixel-to-3D mapping (paper Sec. 4.2).

    Attributes:
        coords_front: C_F, ``(3, H, W)`` float, per pixel ``(u, v, side)``: panel coordinates in
            [-1, 1]^2 and ``side > 0`` front panel, ``< 0`` back panel; 0 outside ``mask_front``.
        coords_back: C_B, ``(3, H, W)`` float, same for the back view.
        depth_front: D_F^g, ``(H, W)`` float, garment depth in metres along the front view axis.
        depth_back: D_B^g, ``(H, W)`` float.
        mask_front: ``(H, W)`` bool, garment pixels of the front view.
        mask_back: ``(H, W)`` bool, garment pixels of the back view.
    """

    coords_front: Array
    coords_back: Array
    depth_front: Array
    depth_back: Array
    mask_front: Array
    mask_back: Array

    def __post_init__(self) -> None:
        s: dict[str, int] = {}
        for name in ("coords_front", "coords_back"):
            check_array("MappingOutput", name, getattr(self, name), (3, "H", "W"), "float", s)
        for name in ("depth_front", "depth_back"):
            check_array("MappingOutput", name, getattr(self, name), ("H", "W"), "float", s)
        for name in ("mask_front", "mask_back"):
            check_array("MappingOutput", name, getattr(self, name), ("H", "W"), "bool", s)


@dataclass(frozen=True)
class PartialUVMap:
    """The partial UV position map and its mask assembled by back-projection.

    Attributes:
        positions: U~, ``(2, 3, R, R)`` float, world position (metres) of each observed UV cell;
            panel 0 = front, 1 = back; unobserved cells hold the sentinel -1.
        mask: M~, ``(2, R, R)`` bool, observed cells.
        views: the views whose pixels were back-projected, a non-empty subset of :data:`VIEWS` in
            that order (``("front",)`` for the front-only ablation). Their garment masks and the
            camera are in :class:`Observations` (``silhouettes``, ``camera``).
    """

    positions: Array
    mask: Array
    views: tuple[str, ...] = VIEWS

    def __post_init__(self) -> None:
        s: dict[str, int] = {}
        check_array("PartialUVMap", "positions", self.positions, (2, 3, "R", "R"), "float", s)
        check_array("PartialUVMap", "mask", self.mask, (2, "R", "R"), "bool", s)
        if not self.views or tuple(v for v in VIEWS if v in self.views) != tuple(self.views):
            from dmap.errors import InputError

            raise InputError(f"PartialUVMap.views is {self.views!r}; give a non-empty subset of {VIEWS}, in that order")
        if not bool(self.mask.sum() > 0):
            from dmap.errors import InputError

            raise InputError(
                "PartialUVMap.mask is empty: no pixel was mapped to the pattern; "
                "check the garment mask and the mapping model"
            )

    @property
    def resolution(self) -> int:
        """R, the UV map resolution."""
        return int(self.mask.shape[-1])


@dataclass(frozen=True)
class GarmentMeshData:
    """A garment mesh with its sewing pattern (conventions.md, Meshes).

    Attributes:
        category: garment category.
        vertices: ``(V, 3)`` float, welded 3D vertices in metres.
        panel_uv: ``(P, 2)`` float, pattern (u, v) of each panel vertex in [-1, 1]^2.
        panel_side: ``(P,)`` int, +1 front panel, -1 back panel.
        faces: ``(F, 3)`` int, triangles over panel vertices (each in one panel).
        vertex_of_panel: ``(P,)`` int, welded vertex of each panel vertex.
    """

    category: str
    vertices: Array
    panel_uv: Array
    panel_side: Array
    faces: Array
    vertex_of_panel: Array

    def __post_init__(self) -> None:
        s: dict[str, int] = {}
        check_choice("GarmentMeshData", "category", self.category, CATEGORIES)
        check_array("GarmentMeshData", "vertices", self.vertices, ("V", 3), "float", s)
        check_array("GarmentMeshData", "panel_uv", self.panel_uv, ("P", 2), "float", s)
        check_array("GarmentMeshData", "panel_side", self.panel_side, ("P",), "int", s)
        check_array("GarmentMeshData", "faces", self.faces, (None, 3), "int", s)
        check_array("GarmentMeshData", "vertex_of_panel", self.vertex_of_panel, ("P",), "int", s)

    @property
    def mesh_faces(self) -> Array:
        """``(F, 3)`` faces over the welded vertices."""
        return self.vertex_of_panel[self.faces]


@dataclass(frozen=True)
class RestGarment:
    """The garment in its rest state, recovered from the ISP latent (paper Sec. 4.3.1).

    Attributes:
        latent: z*, ``(D,)`` float, the fitted ISP latent code.
        panel_mask: M, ``(2, R, R)`` bool, complete front/back panel masks.
        mesh: G_rest, the rest garment mesh with its pattern.
    """

    latent: Array
    panel_mask: Array
    mesh: GarmentMeshData

    def __post_init__(self) -> None:
        check_array("RestGarment", "latent", self.latent, (None,), "float")
        check_array("RestGarment", "panel_mask", self.panel_mask, (2, "R", "R"), "bool")


@dataclass(frozen=True)
class PosedGarment:
    """The deformed garment G on the body.

    Attributes:
        mesh: the posed mesh (same topology and pattern as the rest mesh).
        uv_map: U^, ``(2, 3, R, R)`` float, the completed UV position map it was sampled from, or
            ``None`` after refinement moved the vertices off the map.
        uv_mask: ``(2, R, R)`` bool or ``None``.
    """

    mesh: GarmentMeshData
    uv_map: Array | None = None
    uv_mask: Array | None = None

    def __post_init__(self) -> None:
        s: dict[str, int] = {}
        check_optional("PosedGarment", "uv_map", self.uv_map, (2, 3, "R", "R"), "float", s)
        check_optional("PosedGarment", "uv_mask", self.uv_mask, (2, "R", "R"), "bool", s)


@dataclass(frozen=True)
class GarmentEstimate:
    """A garment in both its states: what the garment prior returns and the garment refiner refines.

    Attributes:
        rest: z*, M and G_rest (a refiner that refits the rest garment returns the new one).
        posed: G, on the body in the world frame (same topology as ``rest.mesh``).
        diagnostics: what the stage that made it reports about this estimate for inspection and
            tests (e.g. ``disp``: ``timings`` per step, ``guidance``, ``carved``, ``cut``); no stage
            reads it.
    """

    rest: RestGarment
    posed: PosedGarment
    diagnostics: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Observations:
    """Everything estimated from the image, in the networks' frame: what the garment prior and the
    refiners see.

    Attributes:
        framing: the framed input and segmentation (:class:`Framing`).
        normals: N_F and N_B.
        body: the body estimate (S, D^b, camera).
        mapping: C and D^g of both views.
        partial_uv: U~ and M~.
    """

    framing: Framing
    normals: NormalMaps
    body: BodyEstimate
    mapping: MappingOutput
    partial_uv: PartialUVMap

    @property
    def input(self) -> ImageInput:
        """The framed input."""
        return self.framing.input

    @property
    def segmentation(self) -> Segmentation:
        """The segmentation in the framed image."""
        return self.framing.segmentation

    @property
    def category(self) -> str:
        """The garment category: the input's when given, else the segmenter's."""
        return self.input.category or self.segmentation.category

    @property
    def camera(self) -> Camera | None:
        """The camera U~ was back-projected with: the body estimate's, else the input's."""
        return self.body.camera or self.input.camera

    @property
    def silhouettes(self) -> dict[str, Array]:
        """``{view: (H, W) bool}``, the garment masks of the views in ``partial_uv.views`` (the back
        one as the back view sees it, mirrored): a prior may use them as free space (the garment
        is not outside them)."""
        return {view: getattr(self.mapping, f"mask_{view}") for view in self.partial_uv.views}


@dataclass(frozen=True)
class RunContext:
    """What one reconstruction knows besides the stage inputs; every stage method receives it last.

    Stages keep no per-input state: what depends on the input comes through a method's arguments
    or this context, so one pipeline may reconstruct several inputs at once.

    Attributes:
        input: the input as given to the pipeline (before the framer).
        ground_truth: synthetic samples only: the sample (``dmap.synth.dataset.SyntheticSample``),
            read by the oracle test doubles, the baselines that borrow its pattern, and scoring
            (``dmap.evaluate.score``); ``None`` for a photo. Real estimators never look at it.
        seed: the run's seed (``seed`` of the reconstruct config); a stage that draws random
            numbers per input seeds them from it (with its own seed and the input's name).
    """

    input: ImageInput
    ground_truth: Any = None
    seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.input, ImageInput):
            from dmap.errors import InputError

            raise InputError(f"RunContext.input must be an ImageInput, got {type(self.input).__name__}")


@dataclass(frozen=True)
class Reconstruction:
    """The result of one reconstruction.

    Attributes:
        observations: all intermediate estimates.
        prior: rest and completed garment from the garment prior (DISP).
        garment: the final posed garment (refined, or the prior's without refinement).
        rest: the final rest garment (refitted by the garment refiner, or the prior's).
        body: the final body (refined or estimated).
        timings: seconds per stage.
    """

    observations: Observations
    prior: GarmentEstimate
    garment: PosedGarment
    rest: RestGarment
    body: BodyEstimate
    timings: Mapping[str, float] = field(default_factory=dict)
