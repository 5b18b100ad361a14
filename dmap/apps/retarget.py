"""Retargeting a reconstructed garment onto bodies of other poses and shapes (paper Sec. 5.4).

dmap recovers the garment G, its rest state G_rest with its sewing pattern, and the body under it
as separate models, so the garment can be moved onto another anny body. :func:`retarget` takes a
``dmap-reconstruct`` run folder and one or more target bodies (a pose, a shape, or frames of one
of the synthetic world's motions) and, for each target in turn, starting from the previous result:

1. **Skinning transfer** (:func:`skin_step`). Each garment vertex takes the anny skinning weights
   of its nearest body vertices, from G_rest on the A-pose body of the source shape
   (:func:`dmap.geometry.skinning.garment_skinning_weights`; head and hands never lend weights, nor
   the arms to a skirt or trousers; diffused over the garment mesh). A change of shape first moves
   every garment vertex by the displacement of its nearest body vertices between the two shapes in
   the current pose (inverse-distance weighted, diffused the same way); a change of pose then
   moves it by linear-blend skinning from the current pose to the target pose, both with the target
   shape's bones. For the body's own vertices both steps are exact.
2. **Relaxation** (``method=relax``, the default; :func:`relax_garment`). The skinned garment is
   relaxed on the target body by Adam on its vertices, minimising dmap's cloth energies
   (``dmap.physics``: strain and bending against the flat pattern of G_rest, gravity, and the
   collision penalty with the target body). The reconstructed garment is the image's equilibrium,
   not the energy model's (friction, the waistband, reconstruction error): the residual force of
   strain, bending and gravity at the source garment on the source body is kept as a constant load,
   turned with each vertex's skinning rotation (``relax.balance``), so a retarget that changes
   nothing moves nothing, and only what the new body changes is relaxed. Collision is not balanced:
   a vertex inside the body is pushed out. Last, the vertices still inside the body are projected
   to ``relax.clearance`` outside it.
3. Or a **short cloth simulation** (``method=simulate``, :class:`ClothSimulator`): newton's VBD
   solver with the synthetic world's recipe (``dmap.synth.drape``: the SNUG fabric, the pattern's
   rest shape, contact with the body, the waistband clamp of skirts and trousers), started from the
   skinned garment with its inside vertices pushed out, settled on the target body for
   ``simulate.frames`` frames; along a motion the body then moves frame by frame (every frame in
   between is simulated), as in the synthetic world. ``method=skin`` stops after the skinning.

:func:`write_retarget` writes the result atomically (``docs/retargeting.md`` describes the files).
Everything runs on the CPU; torch, anny and warp are imported when used.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from dmap._settings import Choice, as_choice, check_range, nested, settings_dict
from dmap.apps._runfolder import RunFolder, open_run_folder
from dmap.errors import ConfigError, InputError, NumericalError
from dmap.types import GarmentMeshData

__all__ = [
    "BodyMesh",
    "BodyTarget",
    "ClothSimulator",
    "RelaxSettings",
    "RetargetFrame",
    "RetargetMethod",
    "RetargetResult",
    "RetargetSettings",
    "SimulateSettings",
    "SkinningSettings",
    "SourceGarment",
    "body_targets",
    "read_pose_file",
    "relax_garment",
    "retarget",
    "skin_step",
    "write_animated_glb",
    "write_retarget",
]

RETARGET_FORMAT_VERSION = 1
"""``format_version`` of ``retarget.json``."""


# --------------------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------------------


class RetargetMethod(Choice):
    """How the skinned garment is brought to rest on the target body."""

    skin = "skin"
    relax = "relax"
    simulate = "simulate"


@dataclass
class SkinningSettings:
    """The skinning transfer (:func:`dmap.geometry.skinning.garment_skinning_weights`).

    Attributes:
        k: nearest body vertices whose weights (and shape displacements) a garment vertex averages.
        smoothing: Jacobi iterations of diffusion of the weights and displacements along the garment.
    """

    k: int = 8
    smoothing: int = 50

    def __post_init__(self) -> None:
        check_range("skinning.k", self.k, 1)
        check_range("skinning.smoothing", self.smoothing, 0)


@dataclass
class RelaxSettings:
    """The physics relaxation (:func:`relax_garment`).

    Attributes:
        iterations: L-BFGS iterations on the garment's vertices, at most. 50 came closer to the
            synthetic world's drape than 200 (0.68 against 0.74 cm of CD on 8 validation garments,
            ``docs/retargeting.md``): more iterations slide further along the fabric's soft modes
            towards the static equilibrium of the energy model, which a moving garment does not reach.
        refresh: iterations between two searches of each vertex's closest body face (the plane of
            its collision term).
        tolerance: the relaxation stops once no vertex's force exceeds this fraction of a mean
            vertex's weight.
        strain, bending, gravity, collision: weights of the energies (``dmap.physics.PhysicsLoss``).
        collision_stiffness: J/m^3 of the cubic collision penalty (the refiner's is 250; a stiffer
            one resolves the deeper penetrations a pose change makes within the iterations).
        balance: keep the source garment's residual force of strain, bending and gravity as a
            load that turns with each vertex (the source is then an equilibrium on the source body).
        sliver_angle: degrees; faces of the pattern with a smaller angle get no strain term.
        clearance: metres; after the relaxation, vertices still inside the body are moved to this
            distance outside it (0: left where they are).
        max_step: metres; a vertex that moves further within one round of ``refresh``
            iterations stops the relaxation with an error (divergence).
    """

    iterations: int = 50
    refresh: int = 20
    tolerance: float = 1e-3
    strain: float = 1.0
    bending: float = 1.0
    gravity: float = 1.0
    collision: float = 1.0
    collision_stiffness: float = 2.0e4
    balance: bool = True
    sliver_angle: float = 2.0
    clearance: float = 0.002
    max_step: float = 0.1

    def __post_init__(self) -> None:
        check_range("relax.iterations", self.iterations, 0)
        check_range("relax.refresh", self.refresh, 1)
        check_range("relax.tolerance", self.tolerance, 0.0, low_open=True)
        for key in ("strain", "bending", "gravity", "collision", "collision_stiffness", "clearance"):
            check_range(f"relax.{key}", getattr(self, key), 0.0)
        check_range("relax.sliver_angle", self.sliver_angle, 0.0, 30.0)
        check_range("relax.max_step", self.max_step, 0.0, low_open=True)


@dataclass
class SimulateSettings:
    """The short cloth simulation (:class:`ClothSimulator`; the fabric, contact and solver settings
    are the synthetic world's, ``dmap.synth.drape.DrapeSettings``).

    Attributes:
        frames: frames (at 60 fps) simulated on each target body that is not a motion frame, and on
            the first frame of a motion, before the result is read.
        substeps: solver steps per frame.
        iterations: VBD iterations per step.
        collider: ``same`` collides with the body model of the run, ``low`` with the 1,229-vertex anny.
    """

    frames: int = 30
    substeps: int = 8
    iterations: int = 6
    collider: str = "same"

    def __post_init__(self) -> None:
        check_range("simulate.frames", self.frames, 0)
        check_range("simulate.substeps", self.substeps, 1)
        check_range("simulate.iterations", self.iterations, 1)
        if self.collider not in ("same", "low"):
            raise ConfigError(f"simulate.collider={self.collider!r} is not one of same, low")


@dataclass
class RetargetSettings:
    """Everything :func:`retarget` does besides choosing the targets.

    Attributes:
        method: ``relax`` (default), ``simulate`` or ``skin`` (skinning alone).
        skinning, relax, simulate: the settings of each step.
        threads: torch CPU threads during the retarget (0: leave torch's setting). One is fastest for
            a garment of a few thousand vertices (two threads were 10 to 20 times slower on the
            2-core machine while another job ran).
    """

    method: RetargetMethod = RetargetMethod.relax
    skinning: SkinningSettings = field(default_factory=SkinningSettings)
    relax: RelaxSettings = field(default_factory=RelaxSettings)
    simulate: SimulateSettings = field(default_factory=SimulateSettings)
    threads: int = 1

    def __post_init__(self) -> None:
        check_range("threads", self.threads, 0)
        self.method = as_choice(RetargetMethod, self.method, "method")
        self.skinning = nested(SkinningSettings, self.skinning)
        self.relax = nested(RelaxSettings, self.relax)
        self.simulate = nested(SimulateSettings, self.simulate)


# --------------------------------------------------------------------------------------------------
# The source garment and the targets
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SourceGarment:
    """A reconstruction read back for retargeting; garment and body in the body's own frame.

    Attributes:
        run: the run folder.
        garment: G in the body frame (``dmap.geometry.frames``: as anny builds the body from its
            parameters, before the body's placement in the world).
        rest: G_rest (on the A-pose body of the source shape; its pattern is the strain's rest shape).
        frame: the yaw and translation that place the body frame in the run's world.
        resolution: the anny resolution of the run's body (``full`` or ``low``).
        shape: the source body's :class:`dmap.body.BodyShape`.
        pose: ``(len(POSE_BONES), 3)`` float32, the source body's pose.
    """

    run: RunFolder
    garment: GarmentMeshData
    rest: GarmentMeshData
    frame: Any
    resolution: str
    shape: Any
    pose: np.ndarray

    @classmethod
    def load(cls, source: "str | os.PathLike | RunFolder") -> "SourceGarment":
        """Read and check a run folder (every file retargeting needs).

        Raises:
            InputError: a file is missing, the run is of an earlier dmap, the body is no anny body,
                or ``body.ply`` is not the body of ``body.json``.
        """
        from dmap._warp import init_warp
        from dmap.body import POSE_BONES, RESOLUTIONS, BodyModel, BodyShape
        from dmap.geometry.frames import fit_yaw_frame

        init_warp()  # anny starts warp: quietly, so that an error stays one line
        run = source if isinstance(source, RunFolder) else open_run_folder(source)
        garment, rest = run.garment, run.rest
        params = run.body_params
        where = run.path / "body.json"
        if run.body_model != "anny" or "shape" not in params or "pose" not in params:
            raise InputError(f"{where}: retargeting needs an anny body with 'shape' and 'pose' parameters, got model "
                             f"{run.body_model!r} with {sorted(params)}")
        resolution = str(params.get("resolution", "full"))
        if resolution not in RESOLUTIONS:
            raise InputError(f"{where}: unknown anny resolution {resolution!r} (one of {', '.join(RESOLUTIONS)})")
        pose = np.asarray(params["pose"], np.float32)
        if pose.shape != (len(POSE_BONES), 3):
            raise InputError(f"{where}: the pose must be ({len(POSE_BONES)}, 3) rotation vectors, got {pose.shape}")
        shape = BodyShape.from_array(np.asarray(params["shape"], np.float64))
        local = BodyModel(resolution).vertices(shape, pose)
        world, _ = run.body_mesh
        if world.shape != local.shape:
            raise InputError(f"{run.path / 'body.ply'} has {len(world)} vertices but the anny parameters of body.json "
                             f"build {len(local)}; the run folder is inconsistent, re-run dmap-reconstruct")
        frame = fit_yaw_frame(local, world)
        if frame.residual > 0.005:
            raise InputError(f"{run.path / 'body.ply'} is not the body of body.json ({100 * frame.residual:.1f} cm "
                             "apart after a rigid fit); re-run dmap-reconstruct")
        as_local = dataclasses.replace(garment, vertices=frame.to_local(garment.vertices))
        return cls(run, as_local, rest, frame, resolution, shape, pose)


@dataclass(frozen=True)
class BodyTarget:
    """One body to retarget to.

    Attributes:
        shape: its :class:`dmap.body.BodyShape`.
        pose: ``(len(POSE_BONES), 3)`` float32 rotation vectors (world axes, ``dmap.body``).
        frame: the motion frame it is, or ``None`` for a single pose.
    """

    shape: Any
    pose: np.ndarray
    frame: int | None = None


def read_pose_file(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A pose file: a JSON object of bone name -> rotation vector ``[x, y, z]`` (radians, world axes).

    The bones are those of :data:`dmap.body.POSE_BONES`; bones the file leaves out keep the source
    body's rotation.

    Raises:
        InputError: the file is missing, not such an object, or names unknown bones (named, with
            the valid ones).
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"pose file {p} does not exist; give pose=<JSON file of bone name -> [x, y, z]>")
    try:
        data = json.loads(p.read_text())
    except (ValueError, UnicodeDecodeError):
        raise InputError(f"pose file {p} is not valid JSON; it must map bone names to [x, y, z] rotation "
                         "vectors") from None
    if not isinstance(data, dict):
        raise InputError(f"pose file {p} must hold a JSON object of bone name -> [x, y, z] rotation vector")
    return _check_bones(data, f"pose file {p}")


def _check_bones(bones: Mapping[str, Any], what: str) -> dict[str, np.ndarray]:
    from dmap.body import POSE_BONES

    unknown = [str(b) for b in bones if b not in POSE_BONES]
    if unknown:
        raise InputError(f"{what} names unknown bones {', '.join(unknown)}; the bones a pose rotates are "
                         f"dmap.body.POSE_BONES: {', '.join(POSE_BONES)}")
    out = {}
    for bone, value in bones.items():
        try:
            vector = np.asarray(value, np.float32).reshape(-1)
        except (TypeError, ValueError):
            vector = np.zeros(0)
        if vector.shape != (3,) or not np.isfinite(vector).all():
            raise InputError(f"{what}: bone {bone} needs a rotation vector of 3 numbers (radians), got {value!r}")
        out[str(bone)] = vector
    return out


def _shape(source: SourceGarment, shape: Any) -> Any:
    from dmap.body import SHAPE_NAMES, BodyShape

    if shape is None:
        return source.shape
    if isinstance(shape, BodyShape):
        return shape
    if isinstance(shape, Mapping):
        unknown = [str(k) for k in shape if k not in SHAPE_NAMES]
        if unknown:
            raise InputError(f"unknown shape parameters {', '.join(unknown)}; anny's are {', '.join(SHAPE_NAMES)}")
        values = source.shape.to_dict()
        values.update({k: float(v) for k, v in shape.items() if v is not None})
        return BodyShape(**values)
    return BodyShape.from_array(shape)


def _pose(source: SourceGarment, pose: Any) -> np.ndarray:
    from dmap.body import POSE_BONES

    if pose is None:
        return source.pose.copy()
    if isinstance(pose, (str, os.PathLike)):
        pose = read_pose_file(pose)
    if isinstance(pose, Mapping):
        out = source.pose.copy()
        for bone, vector in _check_bones(pose, "the pose").items():
            out[POSE_BONES.index(bone)] = vector
        return out
    out = np.asarray(pose, np.float32)
    if out.shape != (len(POSE_BONES), 3):
        raise InputError(f"a pose array must be ({len(POSE_BONES)}, 3) rotation vectors (dmap.body.POSE_BONES), "
                         f"got {out.shape}")
    return out


def body_targets(source: SourceGarment, pose: Any = None, shape: Any = None, motion: Any = None,
                 frames: Sequence[int] | None = None) -> list[BodyTarget]:
    """The target bodies of a retarget.

    Args:
        source: the source garment (its body's shape and pose are what the targets change).
        pose: ``None`` (the source pose), a ``(len(POSE_BONES), 3)`` array, a mapping of bone name ->
            rotation vector (the other bones keep the source's rotation) or a pose file
            (:func:`read_pose_file`).
        shape: ``None`` (the source shape), a :class:`dmap.body.BodyShape`, its ``(6,)`` array, or a
            mapping of some of :data:`dmap.body.SHAPE_NAMES` to values in [0, 1] (the others keep
            the source's).
        motion: a :class:`dmap.synth.motion.Motion`, or ``None``; exclusive with ``pose``.
        frames: the motion frames to retarget to, in order (default: all of them).

    Returns:
        One :class:`BodyTarget` per frame (one for a single pose).

    Raises:
        InputError: a bad pose, shape or frame; both a pose and a motion.
    """
    target_shape = _shape(source, shape)
    if motion is None:
        if frames is not None:
            raise InputError("frames select frames of a motion; give a motion too")
        return [BodyTarget(target_shape, _pose(source, pose))]
    if pose is not None:
        raise InputError("give either a pose or a motion, not both")
    frames = list(range(motion.num_frames)) if frames is None else [int(f) for f in frames]
    if not frames:
        raise InputError("the frame range of the motion is empty")
    bad = [f for f in frames if not 0 <= f < motion.num_frames]
    if bad:
        raise InputError(f"motion frame {bad[0]} is outside the motion's {motion.num_frames} frames (0 to "
                         f"{motion.num_frames - 1})")
    return [BodyTarget(target_shape, np.asarray(motion.pose(f), np.float32), f) for f in frames]


# --------------------------------------------------------------------------------------------------
# Skinning transfer
# --------------------------------------------------------------------------------------------------


def _body_mask(part_ids: np.ndarray, category: str) -> np.ndarray:
    """Body vertices that lend skinning weights to a garment of ``category``."""
    from dmap.body import part_mask
    from dmap.geometry.skinning import LOWER_BODY_CATEGORIES, SKINNING_ARMS, SKINNING_NEVER

    excluded = SKINNING_NEVER + (SKINNING_ARMS if category in LOWER_BODY_CATEGORIES else ())
    return ~part_mask(part_ids, excluded)


class _Skinner:
    """The garment's skinning weights and the anny bodies and bone transforms it is skinned with
    (cached per shape and pose)."""

    def __init__(self, source: SourceGarment, settings: SkinningSettings) -> None:
        from dmap.body import BodyModel
        from dmap.geometry.skinning import garment_skinning_weights

        self.model = BodyModel(source.resolution)
        self.settings = settings
        self.faces = np.asarray(source.rest.mesh_faces, np.int64)
        self._cache: dict[tuple, Any] = {}
        base = self.skinning(source.shape, source.pose)
        self.mask = _body_mask(np.asarray(base.part_ids), source.garment.category)
        self.weights = garment_skinning_weights(source.rest.vertices, base.rest_vertices, base.weights,
                                                k=settings.k, smoothing=settings.smoothing, faces=self.faces,
                                                body_mask=self.mask)

    def skinning(self, shape: Any, pose: np.ndarray) -> Any:
        """``dmap.geometry.skinning.BodySkinning`` of one body (cached)."""
        from dmap.geometry.skinning import body_skinning

        key = (shape.key(), np.asarray(pose, np.float32).tobytes())
        if key not in self._cache:
            if len(self._cache) > 8:
                self._cache.clear()
            self._cache[key] = body_skinning(self.model, shape, pose)
        return self._cache[key]


def _diffuse(values: np.ndarray, faces: np.ndarray, iterations: int, step: float = 0.5) -> np.ndarray:
    """Jacobi diffusion of per-vertex values along a mesh (as the skinning weights are diffused)."""
    from dmap.geometry.skinning import _vertex_adjacency

    if iterations <= 0:
        return values
    adjacency = _vertex_adjacency(faces, values.shape[0])
    for _ in range(int(iterations)):
        values = (1.0 - step) * values + step * (adjacency @ values)
    return values


def _polar_rotations(matrices: np.ndarray) -> np.ndarray:
    """``(V, 3, 3)`` nearest rotations of ``(V, 3, 3)`` matrices (polar decomposition by SVD)."""
    u, _, vt = np.linalg.svd(matrices)
    r = u @ vt
    flip = np.linalg.det(r) < 0
    if flip.any():
        u[flip, :, -1] *= -1.0
        r[flip] = u[flip] @ vt[flip]
    return r


def skin_step(skinner: _Skinner, vertices: np.ndarray, shape: Any, pose: np.ndarray, target: BodyTarget
              ) -> tuple[np.ndarray, np.ndarray]:
    """Move a garment from the body ``(shape, pose)`` to the target body.

    Args:
        skinner: the garment's weights and the body model.
        vertices: ``(V, 3)`` the garment on the body ``(shape, pose)``, body frame.
        shape, pose: the body the garment is on.
        target: the body to move it to.

    Returns:
        ``(vertices (V, 3) float64, rotations (V, 3, 3))``: the skinned garment, and the rotation
        of each vertex's blended bone transform (identity where the pose does not change).
    """
    from scipy.spatial import cKDTree

    from dmap.geometry.skinning import skin

    x = np.asarray(vertices, np.float64)
    k = skinner.settings.k
    if shape.key() != target.shape.key():
        before = skinner.skinning(shape, pose).posed_vertices
        after = skinner.skinning(target.shape, pose).posed_vertices
        candidates = np.flatnonzero(skinner.mask)
        kk = min(k, len(candidates))
        distance, nearest = cKDTree(before[candidates]).query(x, k=kk)
        distance, nearest = distance.reshape(len(x), kk), nearest.reshape(len(x), kk)
        inverse = 1.0 / np.maximum(distance, 1e-3)
        inverse /= inverse.sum(axis=1, keepdims=True)
        moved = np.einsum("vk,vkd->vd", inverse, (after - before)[candidates[nearest]])
        x = x + _diffuse(moved, skinner.faces, skinner.settings.smoothing)
    if np.array_equal(np.asarray(pose, np.float32), target.pose):
        return x, np.broadcast_to(np.eye(3), (len(x), 3, 3)).copy()
    source = skinner.skinning(target.shape, pose).posed_transforms
    destination = skinner.skinning(target.shape, target.pose).posed_transforms
    blended = np.einsum("vj,jab->vab", skinner.weights, destination) @ \
        np.linalg.inv(np.einsum("vj,jab->vab", skinner.weights, source))
    skinned = skin(x, skinner.weights, destination, source_transforms=source)
    return skinned, _polar_rotations(blended[:, :3, :3])


# --------------------------------------------------------------------------------------------------
# Relaxation
# --------------------------------------------------------------------------------------------------


class BodyMesh:
    """A body mesh as the relaxation's collider and for the quality measures.

    The collision's tangent plane at a garment vertex is the plane of the body face that holds its
    closest surface point, found exactly among the faces around its 4 nearest body vertices
    (``trimesh.triangles.closest_point``); the relaxation keeps that assignment for a round of
    iterations and then finds it again.

    Args:
        vertices: ``(Vb, 3)`` metres.
        faces: ``(Fb, 3)`` triangles, counter-clockwise seen from outside.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.vertices = np.asarray(vertices, np.float32)
        self.faces = np.asarray(faces, np.int64)
        v = self.vertices.astype(np.float64)
        tri = v[self.faces]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        self.normals = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
        order = np.argsort(self.faces.reshape(-1), kind="stable")
        owner = self.faces.reshape(-1)[order]
        counts = np.bincount(owner, minlength=len(v))
        width = max(int(counts.max()), 1)
        self.incident = np.full((len(v), width), -1, np.int64)  # faces around each vertex, -1 padded
        slot = np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
        self.incident[owner, slot] = order // 3
        self.tree = cKDTree(v)

    def trimesh(self) -> Any:
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    def closest_faces(self, points: np.ndarray, k: int = 4) -> np.ndarray:
        """``(N,)`` the face of the closest surface point of each point (among the faces around its
        ``k`` nearest vertices)."""
        from trimesh.triangles import closest_point

        x = np.asarray(points, np.float64)
        _, near = self.tree.query(x, k=k)
        candidates = self.incident[near].reshape(len(x), -1)  # (N, k * width)
        valid = candidates >= 0
        rows, cols = np.nonzero(valid)
        faces = candidates[rows, cols]
        tri = self.vertices.astype(np.float64)[self.faces[faces]]
        distance = np.full(candidates.shape, np.inf)
        distance[rows, cols] = np.linalg.norm(closest_point(tri, x[rows]) - x[rows], axis=1)
        return candidates[np.arange(len(x)), distance.argmin(axis=1)]

    def plane_distance(self, x: Any, faces: np.ndarray) -> Any:
        """``(N,)`` torch: signed distance of ``x`` in front of the planes of ``faces`` (positive outside)."""
        import torch

        normal = torch.as_tensor(self.normals[faces], dtype=x.dtype)
        anchor = torch.as_tensor(self.vertices[self.faces[faces, 0]], dtype=x.dtype)
        return ((x - anchor) * normal).sum(dim=-1)

    def inside(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` bool, points inside the (watertight) body (ray parity, embree)."""
        return np.asarray(self.trimesh().ray.contains_points(np.asarray(points, np.float64)), bool)


class _Energy:
    """The relaxation's cloth energies on one body: strain, bending, gravity and collision."""

    def __init__(self, rest_mesh: GarmentMeshData, settings: RelaxSettings) -> None:
        import torch

        from dmap.physics import Material
        from dmap.refine.garment import pattern_rest_state

        self.settings = settings
        self.material = Material(collision_stiffness=settings.collision_stiffness)
        rest, strain_rest = pattern_rest_state(rest_mesh, settings.sliver_angle, material=self.material)
        self.rest, self.strain_rest = rest.to(dtype=torch.float64), strain_rest.to(dtype=torch.float64)

    def internal(self, x: Any) -> Any:
        """Strain + bending + gravity (weighted), J."""
        from dmap.physics import bending_energy, gravity_energy, strain_energy

        s, m = self.settings, self.material
        return (s.strain * strain_energy(x, self.strain_rest, m) + s.bending * bending_energy(x, self.rest, m)
                + s.gravity * gravity_energy(x, self.rest, m))

    def collision(self, x: Any, body: BodyMesh, faces: np.ndarray, keep: Any = None) -> Any:
        """The weighted cubic penalty ``k relu(eps - d)^3`` of ``dmap.physics.collision_energy``, with
        ``d`` the distance in front of each vertex's body face ``faces``, over the ``keep`` vertices."""
        import torch

        m = self.material
        penalty = m.collision_stiffness * torch.relu(m.collision_eps - body.plane_distance(x, faces)).pow(3)
        if keep is not None:
            penalty = penalty * keep
        return self.settings.collision * penalty.sum()


def _balance_load(energy: _Energy, previous: np.ndarray, body: BodyMesh, rotations: np.ndarray) -> np.ndarray:
    """The residual force of the garment ``previous`` on ``body`` (strain, bending, gravity and the
    collision of the vertices outside the body), turned by ``rotations``: ``(V, 3)`` per-vertex loads."""
    import torch

    x = torch.tensor(np.asarray(previous, np.float64), requires_grad=True)
    outside = torch.as_tensor(~body.inside(previous), dtype=torch.float64)
    total = energy.internal(x) + energy.collision(x, body, body.closest_faces(previous), outside)
    (gradient,) = torch.autograd.grad(total, x)
    return np.einsum("vab,vb->va", rotations, gradient.numpy())


def relax_garment(start: np.ndarray, rest_mesh: GarmentMeshData, body: BodyMesh, settings: RelaxSettings,
                  load: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, float]]:
    """Relax a garment on a body with dmap's cloth energies (L-BFGS on the vertices).

    The minimiser runs in rounds of ``settings.refresh`` iterations (L-BFGS with a strong Wolfe line
    search); each round first finds every vertex's closest body face, the plane its collision
    term measures against, and the run stops early once no force exceeds ``settings.tolerance``
    times a mean vertex's weight.

    Args:
        start: ``(V, 3)`` the skinned garment (metres, the body's frame).
        rest_mesh: G_rest (its pattern is the rest shape of strain and bending).
        body: the target body.
        settings: the relaxation's settings.
        load: ``(V, 3)`` constant per-vertex load subtracted from the energy's gradient (the
            balance of the source garment), or ``None``.

    Returns:
        ``(vertices (V, 3) float64, diagnostics)``: the energy before and after (J), the iterations
        run, the largest remaining force (N) and the number of vertices projected out of the body.

    Raises:
        NumericalError: the relaxation diverged (non-finite values, or a vertex moved further than
            ``max_step`` from the start).
    """
    import torch

    from dmap._torch import deterministic_algorithms

    energy = _Energy(rest_mesh, settings)
    x = torch.tensor(np.asarray(start, np.float64), requires_grad=True)
    constant = None if load is None else torch.as_tensor(load, dtype=torch.float64)
    weight = float(energy.rest.vertex_mass.mean()) * energy.material.gravity
    faces = body.closest_faces(start)

    def objective(y: Any) -> Any:
        total = energy.internal(y) + energy.collision(y, body, faces)
        return total if constant is None else total - (constant * y).sum()

    diagnostics: dict[str, float] = {}
    with torch.no_grad():
        diagnostics["energy_start_j"] = float(objective(x))
    done = 0
    with deterministic_algorithms():
        optimiser = torch.optim.LBFGS([x], lr=1.0, max_iter=settings.refresh, history_size=20,
                                      tolerance_grad=settings.tolerance * weight, tolerance_change=1e-12,
                                      line_search_fn="strong_wolfe")

        def closure() -> Any:
            optimiser.zero_grad()
            total = objective(x)
            total.backward()
            return total

        while done < settings.iterations:
            faces = body.closest_faces(x.detach().numpy())  # the objective's planes for this round
            optimiser.param_groups[0]["max_iter"] = min(settings.refresh, settings.iterations - done)
            before, previous = int(optimiser.state[x].get("n_iter", 0)), x.detach().clone()
            optimiser.step(closure)
            done += max(int(optimiser.state[x].get("n_iter", 0)) - before, 1)
            moved = float((x.detach() - previous).norm(dim=1).max())
            if not torch.isfinite(x).all() or moved > settings.max_step:
                raise NumericalError(f"retarget: the relaxation diverged after {done} iterations (a vertex moved "
                                     f"{moved:.3g} m in {settings.refresh} iterations, more than "
                                     f"relax.max_step={settings.max_step:g})")
            if x.grad is not None and float(x.grad.abs().max()) <= settings.tolerance * weight:
                break
    with torch.no_grad():
        faces = body.closest_faces(x.detach().numpy())
        diagnostics["energy_end_j"] = float(objective(x))
    force = x.detach().clone().requires_grad_(True)
    (gradient,) = torch.autograd.grad(objective(force), force)
    diagnostics["iterations"] = float(done)
    diagnostics["residual_force_n"] = float(gradient.norm(dim=1).max())
    result = x.detach().numpy().copy()
    diagnostics["projected_vertices"] = 0.0
    if settings.clearance > 0:
        result, moved_out = _project_out(result, body, settings.clearance)
        diagnostics["projected_vertices"] = float(moved_out)
    return result, diagnostics


def _project_out(points: np.ndarray, body: BodyMesh, clearance: float) -> tuple[np.ndarray, int]:
    """Move the points inside the body to ``clearance`` outside its nearest surface point."""
    from dmap.synth.wrap import push_out

    inside = body.inside(points)
    if not inside.any():
        return points, 0
    out = points.copy()
    out[inside] = push_out(points[inside], body, 0.0, clearance)
    return out, int(inside.sum())


# --------------------------------------------------------------------------------------------------
# Cloth simulation
# --------------------------------------------------------------------------------------------------


def _waist_vertices(rest_mesh: GarmentMeshData) -> np.ndarray:
    """Mesh vertices of the highest boundary loop of G_rest (the waistband of a skirt or trousers)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(rest_mesh.mesh_faces, np.int64)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[counts == 1]
    if len(boundary) == 0:
        return np.zeros(0, np.int64)
    n = len(rest_mesh.vertices)
    graph = coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    on = np.unique(boundary)
    heights = {lab: float(np.asarray(rest_mesh.vertices)[on[labels[on] == lab], 1].mean()) for lab in np.unique(labels[on])}
    top = max(heights, key=heights.get)
    return on[labels[on] == top].astype(np.int64)


class ClothSimulator:
    """newton's VBD cloth solver (warp, CPU) on a garment with a moving body, the synthetic world's recipe.

    The fabric (SNUG), the rest shape (the flat pattern: triangle rest poses and areas, masses, bending
    rest lengths, flat rest angles), the contact and the waistband clamp of skirts and trousers are
    those of :func:`dmap.synth.drape.drape` (:class:`dmap.synth.drape.DrapeSettings`); the garment
    starts where it is given instead of wrapped around the rest body.

    Args:
        start: ``(V, 3)`` start positions (metres, y up).
        rest_mesh: G_rest (its pattern gives the rest shape).
        collider: the body at the start (``vertices``, ``faces``); the simulation moves it.
        settings: substeps and iterations (:class:`SimulateSettings`).
    """

    def __init__(self, start: np.ndarray, rest_mesh: GarmentMeshData, collider: BodyMesh, settings: SimulateSettings) -> None:
        from dmap._warp import init_warp
        from dmap.synth.drape import DrapeSettings
        from dmap.synth.patterns import CATEGORY_SCALE

        wp = init_warp()
        import newton

        recipe = DrapeSettings(substeps=settings.substeps, iterations=settings.iterations)
        self.recipe = recipe
        faces = np.asarray(rest_mesh.mesh_faces, np.int64)
        panel_faces = np.asarray(rest_mesh.faces, np.int64)
        flat = np.asarray(rest_mesh.panel_uv, np.float64) * CATEGORY_SCALE[rest_mesh.category]
        corners = flat[panel_faces]
        shape_matrices = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]], axis=2)
        areas = 0.5 * np.abs(np.linalg.det(shape_matrices))
        edge_pairs = np.concatenate([panel_faces[:, [0, 1]], panel_faces[:, [1, 2]], panel_faces[:, [2, 0]]])
        lengths = np.linalg.norm(flat[edge_pairs[:, 0]] - flat[edge_pairs[:, 1]], axis=1)
        welded = np.sort(np.asarray(rest_mesh.vertex_of_panel)[edge_pairs], axis=1)
        unique, inverse = np.unique(welded, axis=0, return_inverse=True)
        rest_length = np.bincount(inverse.reshape(-1), weights=lengths) / np.bincount(inverse.reshape(-1))
        length_of = {(int(a), int(b)): float(l) for (a, b), l in zip(unique, rest_length)}
        mu, lam = recipe.lame
        # the synthetic world's bending: discrete-shell stiffness of the mean edge (dmap.synth.drape)
        edge_ke = recipe.bending_scale * 6.0 * recipe.bending * float(rest_length.mean()) / (2.0 * float(areas.mean()))
        x0 = np.asarray(start, np.float64)
        builder = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=(0.0, -9.81, 0.0))
        builder.add_cloth_mesh(pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=wp.vec3(0.0, 0.0, 0.0),
                               vertices=[wp.vec3(*p) for p in x0], indices=faces.reshape(-1).tolist(),
                               density=recipe.area_density, tri_ke=mu, tri_ka=lam, tri_kd=recipe.damping,
                               edge_ke=edge_ke, edge_kd=recipe.damping, particle_radius=recipe.particle_radius)
        if not np.array_equal(np.asarray(builder.tri_indices, np.int64).reshape(-1, 3), faces):
            raise InputError("the cloth solver dropped degenerate triangles of the skinned garment; use method=relax")
        builder.tri_poses = np.linalg.inv(shape_matrices).tolist()
        builder.tri_areas = areas.tolist()
        mass = np.zeros(len(x0))
        np.add.at(mass, faces.reshape(-1), np.repeat(recipe.area_density * areas / 3.0, 3))
        builder.particle_mass = mass.tolist()
        bend = np.asarray(builder.edge_indices, np.int64).reshape(-1, 4)
        builder.edge_rest_angle = [0.0] * len(bend)
        builder.edge_rest_length = [length_of.get((min(a, b), max(a, b)), 0.0) for a, b in bend[:, 2:]]
        builder.color(include_bending=True)
        self.collider_faces = collider.faces
        points = collider.vertices.astype(np.float64)
        body_mesh = newton.Mesh(points.astype(np.float32), collider.faces.reshape(-1), compute_inertia=False)
        config = newton.ModelBuilder.ShapeConfig(margin=recipe.contact_margin, mu=recipe.friction,
                                                 ke=recipe.contact_ke, kd=recipe.contact_kd)
        builder.add_shape_mesh(body=-1, mesh=body_mesh, cfg=config)
        model = builder.finalize(device="cpu")
        model.soft_contact_ke, model.soft_contact_kd, model.soft_contact_mu = \
            recipe.contact_ke, recipe.contact_kd, recipe.friction
        low, high = points.min(0) - 1.0, points.max(0) + 1.0  # room for the moving collider
        model.shape_collision_aabb_lower.assign(np.array([low], np.float32))
        model.shape_collision_aabb_upper.assign(np.array([high], np.float32))
        model.shape_collision_radius.assign(np.array([float(np.linalg.norm(high - low))], np.float32))
        pipeline = newton.CollisionPipeline(model, soft_contact_gap=recipe.contact_gap)
        self.solver = newton.solvers.SolverVBD(model, iterations=recipe.iterations, collision_pipeline=pipeline)
        self.state, self.next_state = model.state(), model.state()
        self.control = model.control()
        self.mesh = body_mesh.mesh
        self.points = points
        self.waist = _waist_vertices(rest_mesh) if rest_mesh.category in ("skirt", "trousers") else np.zeros(0, np.int64)
        self.waist_floor = (x0[self.waist, 1] - recipe.waist_drop).astype(np.float32)

    def frame(self, collider: np.ndarray | None = None) -> None:
        """Simulate one frame (1 / fps s); the collider moves linearly to ``collider`` ``(Vb, 3)`` over
        it (``None``: it stays)."""
        recipe = self.recipe
        target = self.points if collider is None else np.asarray(collider, np.float64)
        velocity = ((target - self.points) * recipe.fps).astype(np.float32)
        dt = 1.0 / recipe.fps / recipe.substeps
        for sub in range(recipe.substeps):
            if collider is not None:
                w = (sub + 1) / recipe.substeps
                self.mesh.points.assign((self.points + w * (target - self.points)).astype(np.float32))
                self.mesh.velocities.assign(velocity)
                self.mesh.refit()
            self.state.clear_forces()
            self.solver.step(self.state, self.next_state, self.control, None, dt)
            self.state, self.next_state = self.next_state, self.state
            if self.waist.size:
                q, qd = self.state.particle_q.numpy(), self.state.particle_qd.numpy()
                q[self.waist, 1] = np.maximum(q[self.waist, 1], self.waist_floor)
                qd[self.waist, 1] = np.maximum(qd[self.waist, 1], 0.0)
                self.state.particle_q.assign(q)
                self.state.particle_qd.assign(qd)
        if collider is not None and np.any(velocity):
            self.mesh.velocities.assign(np.zeros_like(velocity))
        self.points = target

    @property
    def vertices(self) -> np.ndarray:
        """``(V, 3)`` float64 current positions.

        Raises:
            NumericalError: the simulation diverged.
        """
        q = self.state.particle_q.numpy().astype(np.float64)
        if not np.isfinite(q).all():
            raise NumericalError("retarget: the cloth simulation diverged (non-finite positions); use method=relax")
        return q


# --------------------------------------------------------------------------------------------------
# Retargeting
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RetargetFrame:
    """One retargeted garment.

    Attributes:
        target: the body it was retargeted to.
        garment: the garment in the run's world frame (the pattern and topology of the run's garment).
        skinned: ``(V, 3)`` float32 the skinned garment before relaxation or simulation (world frame).
        body_vertices: ``(Vb, 3)`` float32 the target body in the run's world frame.
        body_faces: ``(Fb, 3)`` int64.
        stats: ``dmap.physics.drape_quality`` of the garment on the body (penetration, strain), plus
            ``strain_p99`` (99th percentile of the edges' ``|l / l_rest - 1|``), ``compress_max``,
            ``max_displacement_m`` (from the skinned garment) and the relaxation's diagnostics.
        seconds: wall time of the frame per step (``skin``, ``relax`` / ``simulate``, ``total``) and
            the process's CPU time of the whole frame (``cpu``; the wall time on an idle machine,
            the work being single threaded).
    """

    target: BodyTarget
    garment: GarmentMeshData
    skinned: np.ndarray
    body_vertices: np.ndarray
    body_faces: np.ndarray
    stats: Mapping[str, float]
    seconds: Mapping[str, float]


@dataclass(frozen=True)
class RetargetResult:
    """What :func:`retarget` made.

    Attributes:
        source: the source garment.
        frames: one :class:`RetargetFrame` per target, in order.
        settings: the settings used.
        motion: the motion's spec (``dmap.synth.motion.Motion.spec``) or ``None`` for a single pose.
        seconds: ``load`` (reading and checking the run, the skinning weights) and ``total``.
    """

    source: SourceGarment
    frames: tuple[RetargetFrame, ...]
    settings: RetargetSettings
    motion: Mapping[str, Any] | None
    seconds: Mapping[str, float]

    @property
    def garment(self) -> GarmentMeshData:
        """The garment of the last frame (the only one for a single pose)."""
        return self.frames[-1].garment


def quality(vertices: np.ndarray, rest_mesh: GarmentMeshData, body: BodyMesh) -> dict[str, float]:
    """Penetration and strain of a garment on a body (``dmap.physics.drape_quality`` against the
    pattern of ``rest_mesh``), plus ``strain_p99`` and ``compress_max`` of the edges."""
    from dmap.physics import drape_quality
    from dmap.refine.garment import pattern_rest_state

    rest, _ = pattern_rest_state(rest_mesh)
    stats = drape_quality(vertices, rest_mesh.mesh_faces, body.vertices, body.faces, rest)
    edges = rest.mesh_edges.numpy()
    strain = np.linalg.norm(vertices[edges[:, 1]] - vertices[edges[:, 0]], axis=1) / \
        rest.mesh_edge_rest_length.double().numpy() - 1.0
    stats["strain_p99"] = float(np.percentile(np.abs(strain), 99))
    stats["compress_max"] = float(max(0.0, -strain.min()))
    return stats


def retarget(source: "str | os.PathLike | RunFolder | SourceGarment", pose: Any = None, shape: Any = None,
             motion: Any = None, frames: Sequence[int] | None = None, method: Any = None,
             settings: RetargetSettings | None = None, log: Callable[[str], None] | None = None) -> RetargetResult:
    """Retarget a reconstructed garment to new anny bodies.

    Args:
        source: a ``dmap-reconstruct`` run folder (path, :class:`RunFolder` or :class:`SourceGarment`).
        pose, shape, motion, frames: the targets (:func:`body_targets`); nothing given retargets to
            the source body itself.
        method: ``relax``, ``simulate`` or ``skin``; overrides ``settings.method``.
        settings: :class:`RetargetSettings` (defaults when ``None``).
        log: called with a line per frame.

    Returns:
        The :class:`RetargetResult`; :func:`write_retarget` writes it.

    Raises:
        InputError: a missing or outdated run folder, a bad pose, shape or frame range.
        NumericalError: the relaxation or the simulation diverged.

    Example:
        >>> from dmap.apps.retarget import retarget, write_retarget
        >>> result = retarget("out/skirt", pose={"upperleg01.L": [-0.4, 0, 0]}, shape={"weight": 0.8})
        >>> result.frames[0].stats["penetration_fraction"]
        >>> write_retarget(result, "out/skirt_retargeted")
    """
    settings = RetargetSettings() if settings is None else dataclasses.replace(settings)
    if method is not None:
        settings.method = as_choice(RetargetMethod, method, "method")
    with _torch_threads(settings.threads):
        return _retarget(source, pose, shape, motion, frames, settings, log)


@contextmanager
def _torch_threads(threads: int) -> Iterator[None]:
    """torch's CPU thread count set to ``threads`` (0: unchanged) for the block, then restored."""
    if threads <= 0:
        yield
        return
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def _retarget(source: Any, pose: Any, shape: Any, motion: Any, frames: Sequence[int] | None,
              settings: RetargetSettings, log: Callable[[str], None] | None) -> RetargetResult:
    start = time.perf_counter()
    src = source if isinstance(source, SourceGarment) else SourceGarment.load(source)
    targets = body_targets(src, pose, shape, motion, frames)
    skinner = _Skinner(src, settings.skinning)
    energy = _Energy(src.rest, settings.relax) if settings.method == RetargetMethod.relax else None
    seconds = {"load": time.perf_counter() - start}
    vertices, body_shape, body_pose = np.asarray(src.garment.vertices, np.float64), src.shape, src.pose
    previous_frame: int | None = None
    simulator: ClothSimulator | None = None
    collider_model: Any = None
    out = []
    for target in targets:
        t0, cpu0 = time.perf_counter(), time.process_time()
        timing: dict[str, float] = {}
        body = skinner.model.forward(target.shape, target.pose)
        collider = BodyMesh(body.vertices, body.faces)
        stats: dict[str, float] = {}
        if settings.method == RetargetMethod.simulate and simulator is not None and target.frame is not None:
            skinned, _ = skin_step(skinner, vertices, body_shape, body_pose, target)
            timing["skin"] = time.perf_counter() - t0
            _follow_motion(simulator, collider_model, target, previous_frame, motion)
            result = simulator.vertices
            timing["simulate"] = time.perf_counter() - t0 - timing["skin"]
        else:
            skinned, rotations = skin_step(skinner, vertices, body_shape, body_pose, target)
            timing["skin"] = time.perf_counter() - t0
            result = skinned
            if settings.method == RetargetMethod.relax:
                assert energy is not None
                previous_body = skinner.model.forward(body_shape, body_pose)
                load = _balance_load(energy, vertices, BodyMesh(previous_body.vertices, previous_body.faces), rotations) \
                    if settings.relax.balance else None
                result, diagnostics = relax_garment(skinned, src.rest, collider, settings.relax, load)
                stats.update(diagnostics)
                timing["relax"] = time.perf_counter() - t0 - timing["skin"]
            elif settings.method == RetargetMethod.simulate:
                simulator, collider_model = _start_simulation(skinned, src.rest, skinner, target, settings.simulate)
                result = simulator.vertices
                timing["simulate"] = time.perf_counter() - t0 - timing["skin"]
        stats.update(quality(result, src.rest, collider))
        stats["max_displacement_m"] = float(np.linalg.norm(result - skinned, axis=1).max())
        timing["total"] = time.perf_counter() - t0
        timing["cpu"] = time.process_time() - cpu0
        world = src.frame.to_world
        garment = dataclasses.replace(src.garment, vertices=world(result).astype(np.float32))
        out.append(RetargetFrame(target, garment, world(skinned).astype(np.float32), world(body.vertices),
                                 np.asarray(body.faces, np.int64), stats, timing))
        if log is not None:
            what = "pose" if target.frame is None else f"frame {target.frame}"
            log(f"retarget {what}: penetration {100 * stats['penetration_fraction']:.2f}% of vertices, mean |strain| "
                f"{100 * stats['stretch_abs_mean']:.2f}%, {timing['total']:.2f} s")
        vertices, body_shape, body_pose, previous_frame = result, target.shape, target.pose, target.frame
    seconds["total"] = time.perf_counter() - start
    spec = None if motion is None else motion.spec()
    return RetargetResult(src, tuple(out), settings, spec, seconds)


def _start_simulation(skinned: np.ndarray, rest: GarmentMeshData, skinner: _Skinner, target: BodyTarget,
                      settings: SimulateSettings) -> tuple[ClothSimulator, Any]:
    """A simulator started from the skinned garment (its vertices inside the body pushed out as the
    synthetic world's wrap pushes them), settled on the target body; and its collider's body model."""
    from dmap.body import BodyModel
    from dmap.synth.wrap import WrapSettings, push_out

    model = skinner.model if settings.collider == "same" else BodyModel(settings.collider)
    body = model.forward(target.shape, target.pose)
    collider = BodyMesh(body.vertices, body.faces)
    start = push_out(np.asarray(skinned, np.float64), collider, 0.0, WrapSettings().clearance_push)
    simulator = ClothSimulator(start, rest, collider, settings)
    for _ in range(settings.frames):
        simulator.frame()
    return simulator, model


def _follow_motion(simulator: ClothSimulator, model: Any, target: BodyTarget, previous: int, motion: Any) -> None:
    """Simulate every motion frame after ``previous`` up to the target's frame (backwards for an
    earlier one), the body moving from frame to frame."""
    direction = 1 if target.frame >= previous else -1
    for f in range(previous + direction, target.frame + direction, direction):
        simulator.frame(model.vertices(target.shape, motion.pose(f)))


# --------------------------------------------------------------------------------------------------
# Output
# --------------------------------------------------------------------------------------------------


def _frame_name(stem: str, frame: RetargetFrame, suffix: str) -> str:
    return f"{stem}{suffix}" if frame.target.frame is None else f"{stem}_{frame.target.frame:04d}{suffix}"


def _summary(result: RetargetResult, files: Mapping[str, Any]) -> dict[str, Any]:
    """The content of ``retarget.json``."""
    frames = []
    for frame in result.frames:
        entry: dict[str, Any] = {"frame": frame.target.frame, "garment": _frame_name("garment", frame, ".obj"),
                                 "body": _frame_name("body", frame, ".ply")}
        entry.update({k: float(v) for k, v in frame.stats.items()})
        entry["seconds"] = {k: round(float(v), 4) for k, v in frame.seconds.items()}
        frames.append(entry)
    per_frame = [f.seconds["total"] for f in result.frames]
    first = result.frames[0]
    summary: dict[str, Any] = {
        "format_version": RETARGET_FORMAT_VERSION,
        "source": str(result.source.run.path),
        "category": result.source.garment.category,
        "method": str(result.settings.method),
        "settings": settings_dict(result.settings),
        "source_body": {"resolution": result.source.resolution, "shape": result.source.shape.to_dict(),
                        "pose": result.source.pose.tolist()},
        "target_body": {"shape": first.target.shape.to_dict()},
        "motion": None if result.motion is None else dict(result.motion),
        "files": dict(files),
        "frames": frames,
        "penetration_fraction_max": max(float(f.stats["penetration_fraction"]) for f in result.frames),
        "stretch_abs_mean_max": max(float(f.stats["stretch_abs_mean"]) for f in result.frames),
        "timings_s": {"load": round(float(result.seconds["load"]), 4), "total": round(float(result.seconds["total"]), 4),
                      "per_frame_mean": round(float(np.mean(per_frame)), 4)},
    }
    if result.motion is None:
        summary["target_body"]["pose"] = first.target.pose.tolist()
    return summary


def write_retarget(result: RetargetResult, out_dir: str | os.PathLike, config_yaml: str | None = None) -> Path:
    """Write a retarget's files atomically into ``out_dir`` (a hidden sibling folder, then moved).

    A single pose gives ``garment.obj`` (the garment with the run's panel UVs), ``garment.glb`` (the
    garment and the body), ``body.ply`` and ``body.json`` (the target body's anny parameters); a
    motion gives ``garment_<frame>.obj`` and ``body_<frame>.ply`` per frame (4 digits) and one animated
    ``garment.glb`` (morph targets, one per frame, at the motion's frame rate). Both write
    ``retarget.json`` (penetration, strain statistics and timings per frame) and, when given,
    ``config.yaml``.

    Returns:
        The folder.
    """
    import trimesh

    from dmap.io import RUN_FORMAT_VERSION, atomic_folder, write_obj_with_pattern
    from dmap.output.scene import write_glb

    out = Path(out_dir)
    with atomic_folder(out) as tmp:
        for frame in result.frames:
            write_obj_with_pattern(tmp / _frame_name("garment", frame, ".obj"), frame.garment)
            trimesh.Trimesh(frame.body_vertices, frame.body_faces, process=False).export(
                tmp / _frame_name("body", frame, ".ply"))
        files: dict[str, Any] = {"glb": "garment.glb"}
        if result.motion is None:
            frame = result.frames[0]
            write_glb(tmp / "garment.glb", frame.garment, BodyMesh(frame.body_vertices, frame.body_faces))
            record = {"format_version": RUN_FORMAT_VERSION, "model": "anny",
                      "params": {"resolution": result.source.resolution, "shape": frame.target.shape.to_array().tolist(),
                                 "pose": frame.target.pose.tolist()}}
            (tmp / "body.json").write_text(json.dumps(record, indent=2) + "\n")
        else:
            from dmap.synth.motion import FPS

            fps = float(result.motion.get("fps", FPS))
            write_animated_glb(tmp / "garment.glb", [f.garment for f in result.frames],
                               [f.body_vertices for f in result.frames], result.frames[0].body_faces, fps)
            files["frames"] = [f.target.frame for f in result.frames]
        (tmp / "retarget.json").write_text(json.dumps(_summary(result, files), indent=2) + "\n")
        if config_yaml is not None:
            (tmp / "config.yaml").write_text(config_yaml)
    return out


# --------------------------------------------------------------------------------------------------
# Animated glTF (morph targets), written without a glTF library
# --------------------------------------------------------------------------------------------------


class _GltfBuffer:
    """The binary chunk of a GLB and its buffer views and accessors."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def view(self, payload: bytes, target: int | None = None) -> int:
        while len(self.data) % 4:
            self.data.append(0)
        entry: dict[str, Any] = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(payload)}
        if target is not None:
            entry["target"] = target
        self.data.extend(payload)
        self.views.append(entry)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, kind: str, target: int | None = None, bounds: bool = False) -> int:
        component = {np.dtype(np.float32): 5126, np.dtype(np.uint32): 5125}[array.dtype]
        entry: dict[str, Any] = {"bufferView": self.view(np.ascontiguousarray(array).tobytes(), target),
                                 "componentType": component, "count": int(array.shape[0]), "type": kind}
        if bounds:
            flat = array.reshape(array.shape[0], -1)
            entry["min"] = [float(v) for v in flat.min(axis=0)]
            entry["max"] = [float(v) for v in flat.max(axis=0)]
        self.accessors.append(entry)
        return len(self.accessors) - 1


def write_animated_glb(path: str | os.PathLike, garments: Sequence[GarmentMeshData], body_vertices: Sequence[np.ndarray],
                       body_faces: np.ndarray, fps: float = 60.0) -> None:
    """Write a garment sequence and its bodies as one animated binary glTF 2.0 file.

    Each mesh (``garment``, with the run's panel UVs and the pattern texture of ``garment.glb``,
    double sided; ``body``, skin coloured) holds its first frame as its positions and every later
    frame as a morph target (the displacement from the first); one animation (``retarget``) switches
    the targets' weights with step interpolation, frame ``k`` at ``k / fps`` seconds. The garment
    is written per panel vertex, as ``garment.glb`` is (``dmap.output.scene``).

    Args:
        path: the ``.glb`` file.
        garments: the frames' garments (one topology).
        body_vertices: ``(Vb, 3)`` per frame.
        body_faces: ``(Fb, 3)`` the body's triangles.
        fps: frames per second.
    """
    import io as _io

    from PIL import Image

    from dmap.io import _texture_uv
    from dmap.output.scene import pattern_texture
    from dmap.synth.patterns import CATEGORY_SCALE

    first = garments[0]
    vop = np.asarray(first.vertex_of_panel, np.int64)
    buffer = _GltfBuffer()
    array, element = 34962, 34963
    count = len(garments)
    times = (np.arange(count, dtype=np.float32) / np.float32(fps)).astype(np.float32)
    png = _io.BytesIO()
    Image.fromarray(pattern_texture(CATEGORY_SCALE[first.category])).save(png, format="PNG")
    image_view = buffer.view(png.getvalue())

    def mesh(name: str, frames: list[np.ndarray], faces: np.ndarray, extra: dict[str, int], material: int
             ) -> dict[str, Any]:
        base = frames[0].astype(np.float32)
        primitive: dict[str, Any] = {
            "attributes": {"POSITION": buffer.accessor(base, "VEC3", array, bounds=True), **extra},
            "indices": buffer.accessor(faces.reshape(-1).astype(np.uint32), "SCALAR", element),
            "material": material, "mode": 4,
        }
        primitive["targets"] = [{"POSITION": buffer.accessor((f.astype(np.float32) - base), "VEC3", array, bounds=True)}
                                for f in frames[1:]]
        return {"name": name, "primitives": [primitive], "weights": [0.0] * (len(frames) - 1)}

    garment_frames = [np.asarray(g.vertices, np.float64)[vop] for g in garments]
    uv = _texture_uv(np.asarray(first.panel_uv), np.asarray(first.panel_side)).astype(np.float32)
    uv[:, 1] = 1.0 - uv[:, 1]  # glTF's texture origin is the top left corner
    uv_accessor = buffer.accessor(uv, "VEC2", array)
    meshes = [mesh("garment", garment_frames, np.asarray(first.faces, np.int64), {"TEXCOORD_0": uv_accessor}, 0),
              mesh("body", [np.asarray(b) for b in body_vertices], np.asarray(body_faces, np.int64), {}, 1)]
    animation: dict[str, Any] = {"name": "retarget", "samplers": [], "channels": []}
    if count > 1:
        time_accessor = buffer.accessor(times, "SCALAR", bounds=True)
        weights = np.zeros((count, count - 1), np.float32)
        weights[np.arange(1, count), np.arange(count - 1)] = 1.0
        weight_accessor = buffer.accessor(weights.reshape(-1), "SCALAR")
        for node in (0, 1):
            animation["samplers"].append({"input": time_accessor, "output": weight_accessor, "interpolation": "STEP"})
            animation["channels"].append({"sampler": node, "target": {"node": node, "path": "weights"}})
    document: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "dmap.apps.retarget"},
        "scene": 0, "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"name": "garment", "mesh": 0}, {"name": "body", "mesh": 1}],
        "meshes": meshes,
        "materials": [
            {"name": "pattern", "doubleSided": True,
             "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0, "roughnessFactor": 0.9}},
            {"name": "skin", "pbrMetallicRoughness": {"baseColorFactor": [200 / 255, 190 / 255, 180 / 255, 1.0],
                                                      "metallicFactor": 0.0, "roughnessFactor": 0.9}},
        ],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"bufferView": image_view, "mimeType": "image/png"}],
        "animations": [animation] if count > 1 else [],
        "bufferViews": buffer.views, "accessors": buffer.accessors,
        "buffers": [{"byteLength": 0}],
    }
    while len(buffer.data) % 4:
        buffer.data.append(0)
    document["buffers"][0]["byteLength"] = len(buffer.data)
    if not document["animations"]:
        del document["animations"]
    text = json.dumps(document, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    chunks = (len(text).to_bytes(4, "little") + b"JSON" + text
              + len(buffer.data).to_bytes(4, "little") + b"BIN\x00" + bytes(buffer.data))
    Path(path).write_bytes(b"glTF" + (2).to_bytes(4, "little") + (12 + len(chunks)).to_bytes(4, "little") + chunks)
