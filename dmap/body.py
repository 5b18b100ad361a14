"""The body model: anny in the dmap world frame, with shapes, poses, part labels and keypoints.

This is the body of the method (the body estimate's mesh, the body frame, skinning, the ISP's rest
anchor all rebuild bodies with it); the synthetic world samples its bodies from it
(:mod:`dmap.synth.body`).

anny (NAVER, Apache 2.0) is Z-up with the front at -Y and its origin at the pelvis. Every array
returned here is in the dmap world frame of ``docs/conventions.md``: y up, the person faces +z,
+x is the person's left, and the feet of the body in its *rest* pose (anny's identity pose, the
A-pose with the arms ~48 degrees below horizontal) stand on y = 0. The floor offset of a shape is
kept with that shape, so posing never moves the floor.

A body is fully described by two small arrays that a dataset sample stores:

* ``shape``: :class:`BodyShape`, the six anny phenotype values (gender, age, muscle, weight,
  height, proportions), each in [0, 1];
* ``pose``: ``(len(POSE_BONES), 3)`` float32 rotation vectors (axis * angle, radians), one per
  bone of :data:`POSE_BONES`, expressed in **world axes** (the bone's rotation relative to its
  parent at the reference A-pose, about world-aligned axes). The zero pose is the A-pose.

anny is imported lazily, inside :func:`get_anny` (it starts warp), so importing this module is cheap.
"""

from __future__ import annotations

import functools
import os
import pathlib
import threading
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from dmap._checks import check_array
from dmap.errors import InputError

PART_NAMES: tuple[str, ...] = (
    "head",
    "upper_torso",
    "lower_torso",
    "upper_arm_left",
    "upper_arm_right",
    "lower_arm_left",
    "lower_arm_right",
    "hand_left",
    "hand_right",
    "upper_leg_left",
    "upper_leg_right",
    "lower_leg_left",
    "lower_leg_right",
    "foot_left",
    "foot_right",
)
"""Body parts of the segmentation S_F, S_B; part id ``k`` (1-based) is ``PART_NAMES[k - 1]``."""

def flip_permutation(names: Sequence[str]) -> np.ndarray:
    """Index of each name's mirror image (``left`` <-> ``right`` in the name; others map to
    themselves): body parts, keypoints."""
    def mirror(n: str) -> str:
        return n.replace("left", "\0").replace("right", "left").replace("\0", "right")

    return np.asarray([list(names).index(mirror(n)) if mirror(n) in names else i for i, n in enumerate(names)])


SHAPE_NAMES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
"""anny phenotype parameters that make up a :class:`BodyShape` (each in [0, 1])."""

POSE_BONES: tuple[str, ...] = (
    "root",
    "spine03",
    "spine01",
    "neck01",
    "head",
    "upperarm01.L",
    "upperarm01.R",
    "lowerarm01.L",
    "lowerarm01.R",
    "wrist.L",
    "wrist.R",
    "upperleg01.L",
    "upperleg01.R",
    "lowerleg01.L",
    "lowerleg01.R",
    "foot.L",
    "foot.R",
)
"""anny bones a pose rotates, in the row order of a pose array; every other bone keeps the A-pose.
Present in both resolutions."""

RESOLUTIONS: tuple[str, ...] = ("full", "low")

_ANNY_KWARGS: dict[str, dict[str, str]] = {
    "full": {},
    "low": {"topology": "notoes_collapse10pc", "rig": "anny-notoes"},
}

# proper rotation anny -> world, (x, y, z) -> (x, z, -y): world = A2W @ anny
A2W = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def cache_dirs() -> dict[str, pathlib.Path]:
    """Point anny's and warp's caches at persistent folders and return them.

    Existing ``ANNY_CACHE_DIR`` / ``WARP_CACHE_PATH`` environment variables win; otherwise they are
    set to ``~/.cache/dmap/anny`` and ``~/.cache/dmap/warp``. anny's first build of the full model
    takes about a minute and writes ~800 MB; later loads take 0.3 s from the compact cache file.
    warp kernels (the cloth solver's) compile once (~40 s) into the warp cache. Call this before
    anny or warp are imported (:func:`get_anny` and :func:`dmap._warp.init_warp` do); if they already are,
    their cache paths are updated in place (warp's only if it is not yet initialised).

    Returns:
        ``{"anny": path, "warp": path}``.
    """
    home = pathlib.Path.home() / ".cache" / "dmap"
    anny_dir = pathlib.Path(os.environ.setdefault("ANNY_CACHE_DIR", str(home / "anny")))
    warp_dir = pathlib.Path(os.environ.setdefault("WARP_CACHE_PATH", str(home / "warp")))
    import sys

    if "anny.paths" in sys.modules:
        sys.modules["anny.paths"].set_anny_cache_path(anny_dir)
    if "warp" in sys.modules:
        warp = sys.modules["warp"]
        context = sys.modules.get("warp._src.context")
        if context is not None and getattr(context, "runtime", None) is None:
            warp.config.kernel_cache_dir = str(warp_dir)
    return {"anny": anny_dir, "warp": warp_dir}


_LOCK = threading.Lock()


@functools.lru_cache(maxsize=None)
def get_anny(resolution: str = "full") -> Any:
    """The anny model of one resolution, built once per process (float64, CPU, eval mode).

    Args:
        resolution: ``"full"`` (13,718 vertices) or ``"low"`` (1,229 vertices, no toes).

    Returns:
        an ``anny.Anny`` torch module.
    """
    _check_resolution(resolution)
    cache_dirs()
    with _LOCK:
        import anny

        model = anny.Anny(**_ANNY_KWARGS[resolution])
        model.eval()
    return model


def _check_resolution(resolution: str) -> None:
    if resolution not in RESOLUTIONS:
        raise InputError(f"BodyModel resolution must be one of {RESOLUTIONS}, got {resolution!r}")


@dataclass(frozen=True)
class BodyShape:
    """anny phenotype values of one body (each in [0, 1]; 0.5 is anny's average).

    ``gender`` 0 is male, 1 female; ``age`` 0.5 is anny's child/young-adult blend, adults lie in
    about [0.6, 1] (0.667 = "young", 1 = "old").
    """

    gender: float = 0.5
    age: float = 0.75
    muscle: float = 0.5
    weight: float = 0.5
    height: float = 0.5
    proportions: float = 0.5

    def __post_init__(self) -> None:
        for name in SHAPE_NAMES:
            value = getattr(self, name)
            if not (0.0 <= float(value) <= 1.0):
                raise InputError(f"BodyShape.{name} must lie in [0, 1], got {value}")
            object.__setattr__(self, name, float(value))

    def to_array(self) -> np.ndarray:
        """``(6,)`` float32 in :data:`SHAPE_NAMES` order (what a dataset sample stores)."""
        return np.array([getattr(self, n) for n in SHAPE_NAMES], dtype=np.float32)

    @classmethod
    def from_array(cls, values: Sequence[float] | np.ndarray) -> "BodyShape":
        """Inverse of :meth:`to_array`."""
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.shape[0] != len(SHAPE_NAMES):
            raise InputError(f"BodyShape array must have {len(SHAPE_NAMES)} values, got {values.shape[0]}")
        return cls(**{n: float(v) for n, v in zip(SHAPE_NAMES, values)})

    def to_dict(self) -> dict[str, float]:
        """Plain dict of the six values."""
        return {n: getattr(self, n) for n in SHAPE_NAMES}

    def key(self) -> tuple[float, ...]:
        """Hashable key, rounded to float32 so a stored shape maps to the same cached rest body."""
        return tuple(float(v) for v in self.to_array())


def rest_pose() -> np.ndarray:
    """The zero pose (anny's A-pose): ``(len(POSE_BONES), 3)`` float32 zeros."""
    return np.zeros((len(POSE_BONES), 3), dtype=np.float32)


@dataclass(frozen=True)
class Body:
    """One posed body in the world frame.

    Attributes:
        vertices: ``(V, 3)`` float32 posed vertices (metres, y up, front +z, rest feet at y = 0).
        faces: ``(F, 3)`` int64 triangles, counter-clockwise seen from outside.
        joints: ``(J, 3)`` float32 posed bone heads, in the order of ``joint_names``.
        joint_names: the J anny bone labels.
        keypoints: ``(K, 3)`` float32 COCO-style 3D keypoints (anny's COCO regressor, K = 23:
            the 17 COCO body points then big toe, small toe, heel per foot), named by
            ``keypoint_names``. Their 2D image keypoints are their camera projection.
        keypoint_names: the K labels.
        part_ids: ``(V,)`` int64 body part per vertex, 1..15 as in :data:`PART_NAMES`.
        shape: the :class:`BodyShape`.
        pose: ``(len(POSE_BONES), 3)`` float32 rotation vectors (world axes).
        floor_offset: metres added to y after the rotation so that the rest feet are at y = 0.
        resolution: ``"full"`` or ``"low"``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    joints: np.ndarray
    joint_names: tuple[str, ...]
    keypoints: np.ndarray
    keypoint_names: tuple[str, ...]
    part_ids: np.ndarray
    shape: BodyShape
    pose: np.ndarray
    floor_offset: float
    resolution: str = "full"

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        check_array("Body", "vertices", self.vertices, ("V", 3), "float", sizes)
        check_array("Body", "faces", self.faces, ("F", 3), "int", sizes)
        check_array("Body", "joints", self.joints, ("J", 3), "float", sizes)
        check_array("Body", "keypoints", self.keypoints, ("K", 3), "float", sizes)
        check_array("Body", "part_ids", self.part_ids, ("V",), "int", sizes)
        check_array("Body", "pose", self.pose, (len(POSE_BONES), 3), "float", sizes)

    def joint(self, name: str) -> np.ndarray:
        """``(3,)`` posed head of the anny bone ``name``."""
        return self.joints[self.joint_names.index(name)]

    def keypoint(self, name: str) -> np.ndarray:
        """``(3,)`` COCO keypoint ``name`` (e.g. ``"left_shoulder"``)."""
        return self.keypoints[self.keypoint_names.index(name)]

    def params(self) -> dict[str, Any]:
        """Compact, JSON-friendly parameters that re-create this body with :meth:`BodyModel.from_params`."""
        return {
            "resolution": self.resolution,
            "shape": self.shape.to_array().tolist(),
            "pose": self.pose.astype(np.float32).tolist(),
        }

    def trimesh(self) -> Any:
        """The body as a ``trimesh.Trimesh`` (no processing, so vertex order is kept)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def part_mask(part_ids: np.ndarray, names: Sequence[str]) -> np.ndarray:
    """Which vertices belong to any of the named parts.

    Args:
        part_ids: ``(V,)`` int part per vertex, 1-based as in :data:`PART_NAMES`.
        names: part names of :data:`PART_NAMES`.

    Returns:
        ``(V,)`` bool.
    """
    return np.isin(part_ids, [PART_NAMES.index(n) + 1 for n in names])


def _bone_part(label: str) -> str:
    """Part name of an anny bone label."""
    side = "left" if label.endswith(".L") else "right" if label.endswith(".R") else ""
    base = label.split(".")[0]
    if base in ("root", "spine05", "spine04", "spine03") or base.startswith("pelvis"):
        return "lower_torso"
    if base in ("spine02", "spine01", "clavicle"):
        return "upper_torso"
    if base.startswith("neck") or base in ("head", "eye", "jaw") or base.startswith(("tongue", "teeth")):
        return "head"
    if base in ("shoulder01", "upperarm01", "upperarm02"):
        return f"upper_arm_{side}"
    if base in ("lowerarm01", "lowerarm02"):
        return f"lower_arm_{side}"
    if base == "wrist" or base.startswith(("finger", "metacarpal")):
        return f"hand_{side}"
    if base in ("upperleg01", "upperleg02"):
        return f"upper_leg_{side}"
    if base in ("lowerleg01", "lowerleg02"):
        return f"lower_leg_{side}"
    if base == "foot" or base.startswith("toe"):
        return f"foot_{side}"
    return "head"  # unknown facial bones


@functools.lru_cache(maxsize=None)
def _faces(resolution: str) -> np.ndarray:
    return get_anny(resolution).get_triangular_faces().cpu().numpy().astype(np.int64)


class BodyModel:
    """anny wrapped in the world frame, with cached rest bodies, part labels and keypoints.

    Construction is cheap: the anny model itself is built (or loaded from its cache) on first use
    and shared by every ``BodyModel`` of that resolution in the process.

    Args:
        resolution: ``"full"`` (13,718 vertices, for data) or ``"low"`` (1,229 vertices, for tests
            and collisions).
    """

    def __init__(self, resolution: str = "full") -> None:
        _check_resolution(resolution)
        self.resolution = resolution

    # -- lazily built, per-process data --------------------------------------------------------

    @property
    def anny(self) -> Any:
        """The underlying ``anny.Anny`` model."""
        return get_anny(self.resolution)

    @functools.cached_property
    def faces(self) -> np.ndarray:
        """``(F, 3)`` int64 triangles (anny's order is counter-clockwise seen from outside)."""
        return _faces(self.resolution).copy()  # anny triangulates its quads anew on every call

    @functools.cached_property
    def bone_labels(self) -> tuple[str, ...]:
        """anny bone labels (the joint order of :attr:`Body.joints`)."""
        return tuple(self.anny.bone_labels)

    @functools.cached_property
    def part_ids(self) -> np.ndarray:
        """``(V,)`` int64 part per vertex: the part with the largest summed skinning weight."""
        model = self.anny
        weights = model.vertex_bone_weights.detach().cpu().numpy()
        indices = model.vertex_bone_indices.detach().cpu().numpy()
        bone_part = np.array([PART_NAMES.index(_bone_part(b)) for b in self.bone_labels])
        scores = np.zeros((weights.shape[0], len(PART_NAMES)))
        rows = np.repeat(np.arange(weights.shape[0]), weights.shape[1])
        np.add.at(scores, (rows, bone_part[indices.reshape(-1)]), weights.reshape(-1))
        return (scores.argmax(axis=1) + 1).astype(np.int64)

    @functools.cached_property
    def _pose_bone_index(self) -> np.ndarray:
        return np.array([self.bone_labels.index(b) for b in POSE_BONES])

    @functools.cached_property
    def _keypoint_regressor(self) -> tuple[np.ndarray, tuple[str, ...]]:
        """``(K, V)`` keypoint regression weights and labels for this resolution."""
        import anny

        if self.resolution == "full":
            regressor = anny.KeypointsRegressor.coco(self.anny)
            return regressor.regression_weights.cpu().numpy(), tuple(regressor.labels)
        return _low_res_keypoint_weights()

    @functools.lru_cache(maxsize=256)
    def _floor_offset(self, shape_key: tuple[float, ...]) -> float:
        """Floor offset of one shape (cached)."""
        out = self._anny_forward(BodyShape.from_array(shape_key), None)
        world = out["vertices"][0].numpy() @ A2W.T
        return float(-world[:, 1].min())

    def _anny_forward(self, shape: BodyShape, pose: np.ndarray | None) -> dict[str, Any]:
        import torch

        model = self.anny
        pheno = {n: torch.tensor([v], dtype=model.dtype) for n, v in shape.to_dict().items()}
        params = None
        if pose is not None:
            params = torch.eye(4, dtype=model.dtype).repeat(1, len(self.bone_labels), 1, 1)
            params[0, self._pose_bone_index, :3, :3] = torch.as_tensor(
                _rotvec_to_matrix(np.asarray(pose, dtype=np.float64) @ A2W), dtype=model.dtype
            )
        with torch.no_grad():
            return model(pose_parameters=params, phenotype_kwargs=pheno)

    # -- public API -----------------------------------------------------------------------------

    def floor_offset(self, shape: BodyShape) -> float:
        """Metres added to world y so that the rest-pose body of ``shape`` stands on y = 0."""
        return self._floor_offset(shape.key())

    def forward(self, shape: BodyShape, pose: np.ndarray | None = None) -> Body:
        """Pose a body.

        Args:
            shape: the body's :class:`BodyShape`.
            pose: ``(len(POSE_BONES), 3)`` rotation vectors in world axes; ``None`` is the A-pose.

        Returns:
            the posed :class:`Body` in the world frame.
        """
        if pose is None:
            pose = rest_pose()
        pose = np.asarray(pose, dtype=np.float32)
        if pose.shape != (len(POSE_BONES), 3):
            raise InputError(f"pose must have shape ({len(POSE_BONES)}, 3), got {pose.shape}")
        offset = self.floor_offset(shape)
        vertices, joints = self._world(shape, pose, offset)
        weights, labels = self._keypoint_regressor
        keypoints = weights @ vertices
        return Body(
            vertices=vertices.astype(np.float32),
            faces=self.faces,
            joints=joints.astype(np.float32),
            joint_names=self.bone_labels,
            keypoints=keypoints.astype(np.float32),
            keypoint_names=labels,
            part_ids=self.part_ids,
            shape=shape,
            pose=pose,
            floor_offset=offset,
            resolution=self.resolution,
        )

    __call__ = forward

    def _world(self, shape: BodyShape, pose: np.ndarray, offset: float) -> tuple[np.ndarray, np.ndarray]:
        """Posed world vertices ``(V, 3)`` and bone heads ``(J, 3)`` (float64)."""
        shift = np.array([0.0, offset, 0.0])
        out = self._anny_forward(shape, pose)
        vertices = out["vertices"][0].numpy() @ A2W.T + shift
        joints = out["bone_poses"][0, :, :3, 3].numpy() @ A2W.T + shift
        return vertices, joints

    def vertices(self, shape: BodyShape, pose: np.ndarray | None = None) -> np.ndarray:
        """``(V, 3)`` float32 posed world vertices only (the collider update in a drape; ~10 ms)."""
        pose = rest_pose() if pose is None else np.asarray(pose, dtype=np.float32)
        return self._world(shape, pose, self.floor_offset(shape))[0].astype(np.float32)

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> Body:
        """Re-create a body from :meth:`Body.params`."""
        model = cls(params.get("resolution", "full"))
        return model.forward(BodyShape.from_array(params["shape"]), np.asarray(params["pose"], np.float32))


def _rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """``(N, 3)`` rotation vectors -> ``(N, 3, 3)`` matrices (Rodrigues)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()


@functools.lru_cache(maxsize=1)
def _low_res_keypoint_weights() -> tuple[np.ndarray, tuple[str, ...]]:
    """COCO regression weights for the low-res mesh, transferred from the full mesh.

    anny's COCO weights live on full-mesh vertices that the low-res topology mostly drops, so each
    weighted full vertex hands its weight to the nearest low-res vertex of the default rest body.
    The result is stored next to anny's cache (a few kB) so the full model is built only once.
    """
    path = cache_dirs()["anny"] / "dmap_coco_lowres_v1.npz"
    if path.exists():
        data = np.load(path)
        return data["weights"], tuple(str(s) for s in data["labels"])
    from scipy.spatial import cKDTree

    full, low = BodyModel("full"), BodyModel("low")
    shape = BodyShape()
    full_weights, labels = full._keypoint_regressor
    full_v = full.vertices(shape)
    low_v = low.vertices(shape)
    nearest = cKDTree(low_v).query(full_v)[1]
    weights = np.zeros((full_weights.shape[0], low_v.shape[0]))
    for k in range(full_weights.shape[0]):
        np.add.at(weights[k], nearest, full_weights[k])
    weights /= weights.sum(axis=1, keepdims=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, weights=weights, labels=np.array(labels))
    return weights, labels
