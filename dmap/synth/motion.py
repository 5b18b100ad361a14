"""Procedural body motions for the synthetic world: A-pose rest, walk, turn and dance.

A :class:`Motion` is a sequence of poses at 60 fps in the format of :mod:`dmap.body`
(``(len(POSE_BONES), 3)`` rotation vectors in world axes: x the person's left, y up, z front).
Every motion starts exactly at the rest A-pose (frame 0 is the zero pose) and blends into its
target movement over ``blend_frames`` with a smoothstep ramp, so a garment draped on the rest
body can follow it. A motion is a pure function of ``(kind, num_frames, params)``; these few
numbers are what a dataset sample stores (:meth:`Motion.spec`), and :func:`make_motion` rebuilds
the poses from them.

Plausibility: every rotation is clipped to a per-bone angle limit (:data:`JOINT_LIMITS`); legs
swing in the sagittal plane (walk) or outwards only (dance), never across the body, and at most
one leg is lifted sideways at a time; arms are lowered from the A-pose by at most 20 degrees (the
A-pose hangs them ~48 degrees below horizontal), which keeps a gap between arm and torso.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from dmap._checks import check_array
from dmap.errors import InputError
from dmap.body import POSE_BONES

FPS: int = 60
"""Frames per second of every motion."""

MOTION_KINDS: tuple[str, ...] = ("a_pose", "walk", "turn", "dance")

KIND_WEIGHTS: dict[str, float] = {"a_pose": 0.1, "walk": 0.4, "turn": 0.2, "dance": 0.3}
"""Sampling probability of each kind in :func:`sample_motion` when no kind is given."""

JOINT_LIMITS: dict[str, float] = {
    "root": np.pi,
    "spine03": 0.25,
    "spine01": 0.2,
    "neck01": 0.3,
    "head": 0.4,
    "upperarm01.L": 1.0,
    "upperarm01.R": 1.0,
    "lowerarm01.L": 1.2,
    "lowerarm01.R": 1.2,
    "wrist.L": 0.5,
    "wrist.R": 0.5,
    "upperleg01.L": 0.7,
    "upperleg01.R": 0.7,
    "lowerleg01.L": 1.2,
    "lowerleg01.R": 1.2,
    "foot.L": 0.4,
    "foot.R": 0.4,
}
"""Largest rotation angle (radians) a motion gives each bone of ``POSE_BONES``."""

MAX_ARM_LOWERING: float = np.deg2rad(20.0)
"""Largest lowering of the arms from the A-pose (radians)."""

_B = {name: i for i, name in enumerate(POSE_BONES)}


@dataclass(frozen=True)
class Motion:
    """A pose sequence at :data:`FPS` frames per second.

    Attributes:
        kind: one of :data:`MOTION_KINDS`.
        poses: ``(T, len(POSE_BONES), 3)`` float32 rotation vectors (world axes); ``poses[0]`` is
            the rest A-pose (all zeros).
        params: the scalar parameters :func:`make_motion` was called with (amplitudes, phase,
            cadence, ...).
        blend_frames: frames over which the motion ramps up from the rest pose.
        fps: frames per second.
    """

    kind: str
    poses: np.ndarray
    params: Mapping[str, float] = field(default_factory=dict)
    blend_frames: int = 40
    fps: int = FPS

    def __post_init__(self) -> None:
        if self.kind not in MOTION_KINDS:
            raise InputError(f"Motion.kind must be one of {MOTION_KINDS}, got {self.kind!r}")
        check_array("Motion", "poses", self.poses, (None, len(POSE_BONES), 3), "float")

    @property
    def num_frames(self) -> int:
        """T, the number of frames."""
        return int(self.poses.shape[0])

    def pose(self, frame_index: int) -> np.ndarray:
        """``(len(POSE_BONES), 3)`` pose of one frame (indices past the end hold the last pose)."""
        if frame_index < 0:
            raise InputError(f"frame_index must be >= 0, got {frame_index}")
        return self.poses[min(frame_index, self.num_frames - 1)]

    def spec(self) -> dict[str, Any]:
        """Compact parameters that re-create this motion with :func:`Motion.from_spec`."""
        return {
            "kind": self.kind,
            "num_frames": self.num_frames,
            "blend_frames": self.blend_frames,
            "params": {k: float(v) for k, v in self.params.items()},
        }

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any]) -> "Motion":
        """Inverse of :meth:`spec`."""
        return make_motion(
            spec["kind"], int(spec["num_frames"]), blend_frames=int(spec.get("blend_frames", 40)), **spec["params"]
        )


def _rotvec_compose(*rotvecs: np.ndarray) -> np.ndarray:
    """Compose ``(T, 3)`` rotation vectors, the first applied last (``R = R_0 R_1 ...``)."""
    from scipy.spatial.transform import Rotation

    result = Rotation.from_rotvec(rotvecs[0])
    for r in rotvecs[1:]:
        result = result * Rotation.from_rotvec(r)
    return result.as_rotvec()


def _axis(angle: np.ndarray, axis: int) -> np.ndarray:
    """``(T,)`` angles about world axis 0/1/2 -> ``(T, 3)`` rotation vectors."""
    out = np.zeros((np.size(angle), 3))
    out[:, axis] = angle
    return out


def _clip_limits(poses: np.ndarray) -> np.ndarray:
    """Scale each bone's rotation vector down to its :data:`JOINT_LIMITS` angle."""
    limits = np.array([JOINT_LIMITS[b] for b in POSE_BONES])[None, :, None]
    angle = np.linalg.norm(poses, axis=-1, keepdims=True)
    scale = np.minimum(1.0, limits / np.maximum(angle, 1e-12))
    return poses * scale


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _arms(poses: np.ndarray, lower: float, swing_l: np.ndarray, swing_r: np.ndarray,
          raise_l: np.ndarray | None = None, raise_r: np.ndarray | None = None,
          elbow_l: np.ndarray | None = None, elbow_r: np.ndarray | None = None) -> None:
    """Write upper/lower arm rotations: lowering/raising about z, then forward swing about x.

    Positive ``swing`` moves the arm forward; positive ``raise`` lifts it sideways (towards the
    horizontal); ``lower`` (>= 0) lowers both arms towards the body; positive ``elbow`` flexes the
    forearm forward.
    """
    t = poses.shape[0]
    zeros = np.zeros(t)
    raise_l = zeros if raise_l is None else raise_l
    raise_r = zeros if raise_r is None else raise_r
    side_l = -lower + raise_l  # left arm is at +x: rotating about -z lowers it
    side_r = lower - raise_r
    poses[:, _B["upperarm01.L"]] = _rotvec_compose(_axis(-swing_l, 0), _axis(side_l, 2))
    poses[:, _B["upperarm01.R"]] = _rotvec_compose(_axis(-swing_r, 0), _axis(side_r, 2))
    if elbow_l is not None:
        poses[:, _B["lowerarm01.L"]] = _axis(-elbow_l, 0)
    if elbow_r is not None:
        poses[:, _B["lowerarm01.R"]] = _axis(-elbow_r, 0)


def make_motion(kind: str, num_frames: int = 120, blend_frames: int = 40, **params: float) -> Motion:
    """Build a motion from its kind and parameters (deterministic).

    Args:
        kind: ``"a_pose"``, ``"walk"``, ``"turn"`` or ``"dance"``.
        num_frames: T, frames including frame 0 (the rest pose).
        blend_frames: frames over which the movement ramps up from rest.
        **params: the kind's parameters (see :func:`sample_motion` for their ranges); missing ones
            take mid-range defaults. Common to all kinds: ``arm_lower`` (radians, <= 20 deg),
            ``phase`` (radians).

    Returns:
        the :class:`Motion`.
    """
    if kind not in MOTION_KINDS:
        raise InputError(f"motion kind must be one of {MOTION_KINDS}, got {kind!r}")
    if num_frames < 1:
        raise InputError(f"num_frames must be >= 1, got {num_frames}")
    p = dict(_DEFAULTS[kind])
    unknown = set(params) - set(p)
    if unknown:
        raise InputError(f"unknown {kind} motion parameters {sorted(unknown)}; known: {sorted(p)}")
    p.update({k: float(v) for k, v in params.items()})
    t = np.arange(num_frames) / FPS
    poses = np.zeros((num_frames, len(POSE_BONES), 3))
    lower = float(np.clip(p["arm_lower"], 0.0, MAX_ARM_LOWERING))

    if kind == "a_pose":
        _arms(poses, lower, np.zeros(num_frames), np.zeros(num_frames))
    elif kind == "walk":
        phi = 2.0 * np.pi * p["cadence"] * t + p["phase"]
        hip = p["hip_amplitude"] * np.sin(phi)  # > 0: left leg forward
        # knee flexes in the swing phase of each leg (leg moving forward), never hyper-extends
        knee_l = p["knee_amplitude"] * np.maximum(0.0, np.sin(phi + 0.5 * np.pi)) ** 2
        knee_r = p["knee_amplitude"] * np.maximum(0.0, np.sin(phi + 1.5 * np.pi)) ** 2
        poses[:, _B["upperleg01.L"]] = _axis(-hip, 0)
        poses[:, _B["upperleg01.R"]] = _axis(hip, 0)
        poses[:, _B["lowerleg01.L"]] = _axis(knee_l, 0)
        poses[:, _B["lowerleg01.R"]] = _axis(knee_r, 0)
        poses[:, _B["foot.L"]] = _axis(-0.5 * knee_l, 0)
        poses[:, _B["foot.R"]] = _axis(-0.5 * knee_r, 0)
        swing = p["arm_swing"] * np.sin(phi)  # arms opposite to the legs
        elbow = np.full(num_frames, p["elbow"])
        _arms(poses, lower, -swing, swing, elbow_l=elbow + 0.5 * np.maximum(-swing, 0),
              elbow_r=elbow + 0.5 * np.maximum(swing, 0))
        poses[:, _B["spine03"]] = _axis(0.3 * p["hip_amplitude"] * np.sin(phi), 1)
        poses[:, _B["spine01"]] = _axis(-0.3 * p["arm_swing"] * np.sin(phi), 1)
    elif kind == "turn":
        progress = _smoothstep((np.arange(num_frames) - blend_frames * 0.5) / max(num_frames - blend_frames * 0.5, 1))
        yaw = p["yaw"] * progress
        poses[:, _B["root"]] = _axis(yaw, 1)
        poses[:, _B["head"]] = _axis(0.3 * p["yaw"] * np.sin(np.pi * progress), 1)
        poses[:, _B["spine03"]] = _axis(0.1 * p["yaw"] * np.sin(np.pi * progress), 1)
        zeros = np.zeros(num_frames)
        _arms(poses, lower, zeros, zeros)
    else:  # dance
        phi = 2.0 * np.pi * p["tempo"] * t + p["phase"]
        raise_l = p["arm_raise"] * 0.5 * (1 + np.sin(phi))
        raise_r = p["arm_raise"] * 0.5 * (1 + np.sin(phi + np.pi * p["arm_offset"]))
        swing_l = p["arm_swing"] * np.sin(0.5 * phi)
        swing_r = -p["arm_swing"] * np.sin(0.5 * phi + np.pi * p["arm_offset"])
        elbow = p["elbow"] * 0.5 * (1 + np.cos(phi))
        _arms(poses, lower, swing_l, swing_r, raise_l, raise_r, elbow, elbow)
        # one leg at a time lifts outwards (abduction) and forwards, never across the body
        out_l = p["leg_amplitude"] * np.maximum(0.0, np.sin(phi)) ** 2
        out_r = p["leg_amplitude"] * np.maximum(0.0, -np.sin(phi)) ** 2
        fwd = p["leg_forward"]
        poses[:, _B["upperleg01.L"]] = _rotvec_compose(_axis(-fwd * out_l, 0), _axis(out_l, 2))
        poses[:, _B["upperleg01.R"]] = _rotvec_compose(_axis(-fwd * out_r, 0), _axis(-out_r, 2))
        poses[:, _B["lowerleg01.L"]] = _axis(fwd * 1.5 * out_l, 0)
        poses[:, _B["lowerleg01.R"]] = _axis(fwd * 1.5 * out_r, 0)
        poses[:, _B["spine03"]] = _rotvec_compose(_axis(p["twist"] * np.sin(phi), 1),
                                                  _axis(0.3 * p["twist"] * np.cos(phi), 2))
        poses[:, _B["head"]] = _axis(0.5 * p["twist"] * np.sin(phi + 0.5), 1)

    ramp = np.repeat(_smoothstep(np.arange(num_frames) / max(blend_frames, 1))[:, None, None], len(POSE_BONES), 1)
    if kind == "turn":  # the yaw itself starts at 0 and ramps smoothly
        ramp[:, [_B["root"], _B["head"], _B["spine03"]]] = 1.0
    poses = _clip_limits(poses * ramp)
    return Motion(kind=kind, poses=poses.astype(np.float32), params=p, blend_frames=blend_frames)


_DEFAULTS: dict[str, dict[str, float]] = {
    "a_pose": {"arm_lower": 0.0},
    "walk": {
        "arm_lower": 0.25,
        "phase": 0.0,
        "cadence": 0.9,
        "hip_amplitude": 0.35,
        "knee_amplitude": 0.6,
        "arm_swing": 0.3,
        "elbow": 0.15,
    },
    "turn": {"arm_lower": 0.2, "yaw": 0.8},
    "dance": {
        "arm_lower": 0.1,
        "phase": 0.0,
        "tempo": 0.8,
        "arm_raise": 0.5,
        "arm_swing": 0.4,
        "arm_offset": 1.0,
        "elbow": 0.5,
        "leg_amplitude": 0.25,
        "leg_forward": 0.5,
        "twist": 0.15,
    },
}


def sample_motion(rng: np.random.Generator, kind: str | None = None, num_frames: int = 120,
                  blend_frames: int = 40) -> Motion:
    """Sample a motion: its kind (unless given) and its parameters, deterministically from ``rng``.

    Parameter ranges: walk cadence 0.7-1.1 strides/s, hip swing 15-25 deg, knee 20-45 deg, arm
    swing 8-23 deg; turn yaw +-(20-80) deg; dance tempo 0.5-1.2 Hz, arm raise up to 40 deg, legs out
    up to 20 deg; arms lowered 0-20 deg from the A-pose.

    Args:
        rng: NumPy generator.
        kind: one of :data:`MOTION_KINDS`, or ``None`` to draw one with :data:`KIND_WEIGHTS`.
        num_frames: T (frame 0 is the rest pose).
        blend_frames: frames of the ramp from the rest pose.

    Returns:
        the :class:`Motion`.
    """
    if kind is None:
        kinds = list(KIND_WEIGHTS)
        weights = np.array([KIND_WEIGHTS[k] for k in kinds])
        kind = kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))]
    if kind not in MOTION_KINDS:
        raise InputError(f"motion kind must be one of {MOTION_KINDS}, got {kind!r}")
    lower = float(rng.uniform(0.0, MAX_ARM_LOWERING))
    if kind == "a_pose":
        params = {"arm_lower": 0.0}
    elif kind == "walk":
        params = {
            "arm_lower": lower,
            "phase": float(rng.uniform(0, 2 * np.pi)),
            "cadence": float(rng.uniform(0.7, 1.1)),
            "hip_amplitude": float(np.deg2rad(rng.uniform(15, 25))),
            "knee_amplitude": float(np.deg2rad(rng.uniform(20, 45))),
            "arm_swing": float(np.deg2rad(rng.uniform(8, 23))),
            "elbow": float(np.deg2rad(rng.uniform(0, 20))),
        }
    elif kind == "turn":
        sign = 1.0 if rng.random() < 0.5 else -1.0
        params = {"arm_lower": lower, "yaw": float(sign * np.deg2rad(rng.uniform(20, 80)))}
    else:
        params = {
            "arm_lower": float(rng.uniform(0.0, 0.5 * MAX_ARM_LOWERING)),
            "phase": float(rng.uniform(0, 2 * np.pi)),
            "tempo": float(rng.uniform(0.5, 1.2)),
            "arm_raise": float(np.deg2rad(rng.uniform(0, 40))),
            "arm_swing": float(np.deg2rad(rng.uniform(0, 30))),
            "arm_offset": float(rng.choice([0.0, 1.0])),
            "elbow": float(np.deg2rad(rng.uniform(0, 40))),
            "leg_amplitude": float(np.deg2rad(rng.uniform(0, 20))),
            "leg_forward": float(rng.uniform(0.0, 1.0)),
            "twist": float(np.deg2rad(rng.uniform(0, 12))),
        }
    return make_motion(kind, num_frames, blend_frames=blend_frames, **params)
