"""Rigid frames about the vertical axis, and the body frame in which a garment prior may work.

The observations are back-projected into the *world* frame of the image (the camera looks along
``-z``, ``y`` is up). The same garment on the same body seen from another direction therefore has a
UV position map ``U`` that differs by a rotation about ``y``, and a prior trained on world-frame
maps must learn every view direction from the data. In the **body frame** the garment is expressed
relative to the body under it: the frame in which the body model builds the estimated body from
its shape and pose parameters, before the body's placement in the world (for anny bodies: before
the heading and translation; for a synthetic sample: before its ``view_angle``). A prior trained in
the body frame sees every garment facing the same way, which removes that variation from what it
has to learn. The paper does not say in which frame its prior works; dmap records the frame of each
trained prior (``"world"`` or ``"body"``, metadata ``frame``).

The transform between the frames is a rotation about the vertical axis (``y``) and a translation,
``x_world = R x_body + t`` (:class:`YawFrame`), estimated by least squares between the body as the
model builds it from the parameters and the body estimate's world vertices (:func:`body_frame`).
Tilt of the body (a body estimator that leans the whole body) stays in the residual, reported in
:attr:`YawFrame.residual`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dmap._checks import to_numpy
from dmap.errors import InputError

__all__ = ["FRAMES", "PRIOR_TARGETS", "YawFrame", "body_frame", "fit_yaw_frame", "rotation_y"]

FRAMES = ("world", "body")
"""Frames a garment prior can be trained in (metadata ``frame``; absent means ``"world"``)."""

PRIOR_TARGETS = ("position", "residual")
"""What a garment prior's UV maps hold (metadata ``target``; absent means ``"position"``): the posed
positions, or the posed positions minus the rest garment skinned to the body (body frame only)."""


def rotation_y(angle: float) -> np.ndarray:
    """``(3, 3)`` rotation about the world y axis (right-handed)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class YawFrame:
    """``x_world = R_y(yaw) x_local + translation``.

    Attributes:
        yaw: rotation about ``y`` in radians (right-handed, :func:`rotation_y`).
        translation: ``(3,)`` metres.
        residual: RMS distance in metres left by the fit (0 for an exact rigid yaw + translation).
    """

    yaw: float = 0.0
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    residual: float = 0.0

    @property
    def rotation(self) -> np.ndarray:
        """``(3, 3)`` rotation matrix."""
        return rotation_y(self.yaw)

    def to_world(self, points: Any) -> np.ndarray:
        """``(..., 3)`` local points to world points (float32)."""
        p = np.asarray(to_numpy(points), np.float64)
        return (p @ self.rotation.T + np.asarray(self.translation)).astype(np.float32)

    def to_local(self, points: Any) -> np.ndarray:
        """``(..., 3)`` world points to local points (float32)."""
        p = np.asarray(to_numpy(points), np.float64)
        return ((p - np.asarray(self.translation)) @ self.rotation).astype(np.float32)

    def _uv(self, uv_map: Any, mask: Any, fn) -> np.ndarray:
        uv = np.asarray(to_numpy(uv_map), np.float32)
        m = np.asarray(to_numpy(mask)).astype(bool)
        if uv.ndim != 4 or uv.shape[1] != 3 or uv.shape[0] != m.shape[0] or uv.shape[2:] != m.shape[1:]:
            raise InputError(f"a UV map must be (P, 3, R, R) with a (P, R, R) mask, got {uv.shape} and {m.shape}")
        out = uv.copy()
        cells = np.moveaxis(uv, 1, -1)[m]                     # (n, 3) positions of the masked cells
        moved = np.moveaxis(out, 1, -1)
        moved[m] = fn(cells)
        return out

    def uv_to_local(self, uv_map: Any, mask: Any) -> np.ndarray:
        """A ``(P, 3, R, R)`` UV map's masked cells to the local frame; other cells are kept as they are
        (the sentinel stays the sentinel)."""
        return self._uv(uv_map, mask, self.to_local)

    def uv_to_world(self, uv_map: Any, mask: Any) -> np.ndarray:
        """Inverse of :meth:`uv_to_local`."""
        return self._uv(uv_map, mask, self.to_world)

    def to_dict(self) -> dict[str, Any]:
        return {"yaw": float(self.yaw), "translation": [float(v) for v in self.translation],
                "residual": float(self.residual)}


def fit_yaw_frame(local_points: Any, world_points: Any) -> YawFrame:
    """Least-squares rotation about ``y`` and translation taking ``local_points`` onto ``world_points``.

    Args:
        local_points: ``(N, 3)``.
        world_points: ``(N, 3)``, the same points (same order) in the world.

    Returns:
        The :class:`YawFrame` minimising ``sum ||R_y(yaw) p + t - q||^2``.

    Raises:
        InputError: shapes differ, fewer than 2 points, or non-finite values.
    """
    p = np.asarray(to_numpy(local_points), np.float64)
    q = np.asarray(to_numpy(world_points), np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise InputError(f"fit_yaw_frame needs two (N, 3) arrays of the same N >= 2, got {p.shape} and {q.shape}")
    if not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise InputError("fit_yaw_frame: the points hold NaN or infinite values")
    pc, qc = p - p.mean(0), q - q.mean(0)
    # R_y(a) p . q = cos(a) (px qx + pz qz) + sin(a) (pz qx - px qz): maximised at atan2(sin part, cos part).
    yaw = float(np.arctan2(np.sum(pc[:, 2] * qc[:, 0] - pc[:, 0] * qc[:, 2]),
                           np.sum(pc[:, 0] * qc[:, 0] + pc[:, 2] * qc[:, 2])))
    rot = rotation_y(yaw)
    t = q.mean(0) - p.mean(0) @ rot.T
    residual = float(np.sqrt(np.mean(np.sum((p @ rot.T + t - q) ** 2, axis=1))))
    return YawFrame(yaw, tuple(float(v) for v in t), residual)


def body_frame(body: Any) -> YawFrame:
    """The body frame of a body estimate: local = as the body model builds it from ``body.params``.

    The body model (anny, ``dmap.body.BodyModel``) rebuilds the body from the estimate's
    ``shape`` and ``pose`` parameters; the frame is the yaw + translation that takes those vertices
    onto the estimate's world ``vertices`` (:func:`fit_yaw_frame`).

    Args:
        body: a ``dmap.types.BodyEstimate`` with anny parameters (``shape``, ``pose``, optional
            ``resolution``).

    Returns:
        The frame (``residual`` in metres tells how rigid the match is).

    Raises:
        InputError: the estimate has no anny parameters, or its vertex count does not match the
            rebuilt body.
    """
    if body is None:
        raise InputError("the body frame needs a body estimate; this garment prior was trained in the body frame")
    params = getattr(body, "params", None) or {}
    if "shape" not in params or "pose" not in params:
        raise InputError(f"the body frame needs an anny body estimate with 'shape' and 'pose' parameters, "
                         f"got {sorted(params)}; use a prior trained in the world frame")
    from dmap.body import BodyModel

    resolution = str(np.asarray(params.get("resolution", "full")))
    rebuilt = BodyModel(resolution).from_params({"resolution": resolution,
                                                 "shape": np.asarray(params["shape"], np.float64).tolist(),
                                                 "pose": np.asarray(params["pose"], np.float64).tolist()})
    local = np.asarray(rebuilt.vertices, np.float64)
    world = np.asarray(to_numpy(body.vertices), np.float64)
    if local.shape != world.shape:
        raise InputError(f"the body estimate has {len(world)} vertices but its parameters build {len(local)} "
                         f"(resolution {resolution!r}); the body frame needs both from the same body model")
    return fit_yaw_frame(local, world)
