"""Bodies of the synthetic world: random shapes, and the tape measurements patterns are cut to.

The body model itself (anny in the world frame, :class:`~dmap.body.BodyModel`, :class:`~dmap.body.BodyShape`,
part names, pose bones, caches) is method and lives in :mod:`dmap.body`; its names are re-exported
here so that ``from dmap.synth.body import BodyModel`` keeps working.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dmap.body import (  # noqa: F401  (re-exported: the body model's earlier home)
    A2W,
    PART_NAMES,
    POSE_BONES,
    RESOLUTIONS,
    SHAPE_NAMES,
    Body,
    BodyModel,
    BodyShape,
    cache_dirs,
    get_anny,
    part_mask,
    rest_pose,
)


def sample_shape(rng: np.random.Generator) -> BodyShape:
    """Sample a varied but plausible adult body.

    Gender is bimodal (mostly clearly male or female, some in between), age covers young to middle
    aged adults, weight/muscle/proportions spread around the average without extremes. anny's
    height parameter is very wide (0.1 -> 1.39 m, 0.9 -> 2.26 m at age 0.75), so it stays in
    [0.25, 0.65] (about 1.5-2.0 m depending on gender).

    Args:
        rng: NumPy generator (the only source of randomness).

    Returns:
        a :class:`BodyShape`.
    """
    mode = rng.random()
    if mode < 0.45:
        gender = rng.uniform(0.0, 0.2)
    elif mode < 0.9:
        gender = rng.uniform(0.8, 1.0)
    else:
        gender = rng.uniform(0.2, 0.8)

    def clipped(mean: float, std: float, lo: float, hi: float) -> float:
        return float(np.clip(rng.normal(mean, std), lo, hi))

    return BodyShape(
        gender=float(gender),
        age=float(rng.uniform(0.67, 0.9)),
        muscle=clipped(0.5, 0.15, 0.2, 0.85),
        weight=clipped(0.5, 0.15, 0.2, 0.85),
        height=clipped(0.45, 0.1, 0.25, 0.65),
        proportions=clipped(0.5, 0.15, 0.2, 0.8),
    )


def _hull_perimeter(points: np.ndarray) -> float:
    """Perimeter of the 2D convex hull of ``(N, 2)`` points (a tape measure around them)."""
    if points.shape[0] < 3:
        return 0.0
    from scipy.spatial import ConvexHull

    hull = points[ConvexHull(points).vertices]
    return float(np.linalg.norm(hull - np.roll(hull, 1, axis=0), axis=1).sum())


class _Slicer:
    """Horizontal cross-sections of a sub-mesh: the points where its edges cross a height."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, vertex_mask: np.ndarray) -> None:
        keep = vertex_mask[faces].all(axis=1)
        edges = np.concatenate([faces[keep][:, [0, 1]], faces[keep][:, [1, 2]], faces[keep][:, [2, 0]]])
        edges = np.unique(np.sort(edges, axis=1), axis=0)
        self.a, self.b = vertices[edges[:, 0]], vertices[edges[:, 1]]

    def points(self, height: float) -> np.ndarray:
        """``(N, 2)`` (x, z) crossings of the plane y = ``height``."""
        ya, yb = self.a[:, 1] - height, self.b[:, 1] - height
        cross = (ya * yb) < 0
        t = (ya[cross] / (ya[cross] - yb[cross]))[:, None]
        p = self.a[cross] + t * (self.b[cross] - self.a[cross])
        return p[:, [0, 2]]

    def girth(self, height: float) -> float:
        """Tape-measure girth (convex-hull perimeter) at ``height``."""
        return _hull_perimeter(self.points(height))


def measurements(body: Body) -> Any:
    """Tape measurements of a body, best taken in the rest pose (``BodyModel.forward(shape)``).

    Girths are convex-hull perimeters (a tape measure) of exact horizontal cross-sections of parts
    of the mesh (arms and hands excluded by their part ids): the natural waist is the narrowest
    torso section between the pelvis and the lower chest, the hips the widest section of torso plus
    upper legs between 7 cm above the crotch and the waist, the chest the widest torso section
    between the waist and 8 cm below the shoulder points. The crotch is the lowest torso/thigh point
    on the mid-plane x = 0. Results agree between the full and the low-res mesh to about 1-2 cm.

    Args:
        body: a :class:`Body`.

    Returns:
        ``dmap.synth.patterns.BodyMeasurements`` (metres) if that module is importable, else a
        dict with the same keys.
    """
    v = body.vertices.astype(np.float64)
    parts = body.part_ids
    torso_mask = part_mask(parts, ("upper_torso", "lower_torso"))
    hips_mask = torso_mask | part_mask(parts, ("upper_leg_left", "upper_leg_right"))
    torso = _Slicer(v, body.faces, torso_mask)
    hips = _Slicer(v, body.faces, hips_mask)
    thigh = _Slicer(v, body.faces, part_mask(parts, ("upper_leg_left",)))
    knee = _Slicer(v, body.faces, part_mask(parts, ("upper_leg_left", "lower_leg_left")))

    shoulder_l, shoulder_r = body.keypoint("left_shoulder"), body.keypoint("right_shoulder")
    shoulder_height = float(0.5 * (shoulder_l[1] + shoulder_r[1]))
    pelvis_y = float(body.joint("root")[1])
    knee_height = float(0.5 * (body.keypoint("left_knee")[1] + body.keypoint("right_knee")[1]))
    edge = float(np.linalg.norm(v[body.faces[:, 0]] - v[body.faces[:, 1]], axis=1).mean())
    near_mid = hips_mask & (np.abs(v[:, 0]) < max(0.01, 0.6 * edge))
    near_mid &= (v[:, 1] < pelvis_y) & (v[:, 1] > pelvis_y - 0.2)
    crotch_height = float(v[near_mid, 1].min()) if near_mid.any() else pelvis_y - 0.08

    waist_range = np.arange(pelvis_y + 0.03, shoulder_height - 0.18, 0.005)
    waist_p = np.array([torso.girth(h) for h in waist_range])
    waist_height = float(waist_range[waist_p.argmin()])
    hip_range = np.arange(crotch_height + 0.07, waist_height - 0.04, 0.005)
    hip_p = np.array([hips.girth(h) for h in hip_range])
    chest_range = np.arange(waist_height + 0.05, shoulder_height - 0.08, 0.005)
    chest_p = np.array([torso.girth(h) for h in chest_range])

    elbow_l, wrist_l = body.keypoint("left_elbow"), body.keypoint("left_wrist")
    arm_length = float(np.linalg.norm(elbow_l - shoulder_l) + np.linalg.norm(wrist_l - elbow_l))
    values = {
        "waist_circumference": float(waist_p.min()),
        "hip_circumference": float(hip_p.max()),
        "chest_circumference": float(chest_p.max()),
        "thigh_circumference": thigh.girth(crotch_height - 0.03),
        "knee_circumference": knee.girth(knee_height),
        "shoulder_width": float(np.linalg.norm(shoulder_l - shoulder_r)),
        "waist_height": waist_height,
        "hip_height": float(hip_range[hip_p.argmax()]),
        "crotch_height": crotch_height,
        "knee_height": knee_height,
        "arm_length": arm_length,
        "shoulder_height": shoulder_height,
        "neck_height": float(body.joint("neck01")[1]),
    }
    try:
        from dmap.synth.patterns import BodyMeasurements
    except ImportError:
        return values
    import dataclasses

    known = {f.name for f in dataclasses.fields(BodyMeasurements)}
    return BodyMeasurements(**{k: val for k, val in values.items() if k in known})
