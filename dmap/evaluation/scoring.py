"""The scoring of a reconstructed garment against a sample's ground truth, and the sample's descriptors.

:func:`score` gives the metrics of every dmap table (``docs/evaluation.md`` says what each measures
and at which resolution). :func:`describe` gives what the plots put the error against: how loose
the true garment is, the view angle and the body's pose.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

METRICS = ("chamfer_cm", "chamfer_points_cm", "iou", "iou_fine", "normal_consistency")
"""The keys of :func:`score` (``iou_fine`` when asked for), in table order."""

FINE_PIXEL_M = 0.002
"""Largest pixel footprint (metres) of the renders of ``iou_fine``."""

MAX_FINE_SIDE = 4096
"""Largest image side of the fine renders (a 4 m garment still renders at 1 mm pixels)."""

DESCRIPTORS = ("looseness_cm", "view_deg", "pose_deg", "motion")
"""The keys of :func:`describe`."""


def score(garment: Any, truth: Any, fine_pixel_m: float | None = None, body: Any = None) -> dict[str, float]:
    """Metrics of a reconstructed garment against a sample's ground truth.

    A garment reconstructed in a camera of its own (a body estimated from the image, as the photo
    front end does) is first brought into the sample's frame by :func:`image_aligned`; with the
    sample's own camera (the oracle body, refined or not) it is scored as it is.

    Args:
        garment: the garment mesh (``dmap.types.GarmentMeshData``, world frame, metres; usually
            ``Reconstruction.garment.mesh``).
        truth: the sample (``dmap.synth.dataset.SyntheticSample`` or any object with ``camera``,
            ``observations.garment_silhouette``, ``garment_vertices`` and ``garment.mesh_faces``):
            its posed garment G, its camera and its rendered garment silhouettes.
        fine_pixel_m: the largest pixel footprint of the renders of ``iou_fine`` (metres; ``dmap-evaluate``
            gives :data:`FINE_PIXEL_M`); ``None``: no ``iou_fine`` (``dmap-reconstruct``'s
            ``summary.json`` and the scripts).
        body: the reconstruction's body (``Reconstruction.body``, a ``dmap.types.BodyEstimate``):
            a garment made in another camera than the sample's is aligned first
            (:func:`image_aligned`); ``None``: no alignment.

    Returns:
        ``chamfer_cm`` (point-to-surface CD, cm), ``chamfer_points_cm`` (point-to-point CD with its
        sampling floor, for comparison with papers that report it), ``iou`` (silhouette IoU at the
        sample's own image resolution: one view when the camera's rays are parallel, where the
        mirrored back silhouette equals the front one, else the mean of both), ``iou_fine`` (the
        same IoU with both garments rendered by a camera whose pixels are at most
        ``fine_pixel_m`` wide, :func:`fine_camera`; only when ``fine_pixel_m`` is given) and
        ``normal_consistency``; ``image_aligned: 1.0`` when the garment was moved by
        :func:`image_aligned` (absent otherwise).
    """
    from dmap.metrics import compare_meshes, mask_iou

    v = np.asarray(garment.vertices, np.float32)
    aligned = None
    if body is not None:
        v, aligned = image_aligned(v, body, truth, garment.mesh_faces)
    f = np.asarray(garment.mesh_faces, np.int64)
    gt_v = np.asarray(truth.garment_vertices, np.float32)
    gt_f = np.asarray(truth.garment.mesh_faces, np.int64)
    camera = truth.camera
    views = (0,) if camera.parallel_rays else (0, 1)
    pred = silhouettes(camera, v, f)
    gt_sil = truth.observations.garment_silhouette
    iou = float(np.mean([mask_iou(pred[i], gt_sil[i]) for i in views]))
    out = {}
    if fine_pixel_m is not None:
        fine = fine_camera(camera, gt_v, fine_pixel_m)
        pred_fine, gt_fine = silhouettes(fine, v, f), silhouettes(fine, gt_v, gt_f)
        out["iou_fine"] = float(np.mean([mask_iou(pred_fine[i], gt_fine[i]) for i in views]))
    surface = compare_meshes((v, f), (gt_v, gt_f))  # one sampling for all
    out = {"chamfer_cm": surface["chamfer_cm"], "chamfer_points_cm": surface["chamfer_points_cm"], "iou": iou,
           **out, "normal_consistency": surface["normal_consistency"]}
    if aligned:  # marked only when it moved: the oracle-body rows keep their keys
        out["image_aligned"] = 1.0
    return out


def image_aligned(vertices: np.ndarray, body: Any, truth: Any, faces: Any = None) -> tuple[np.ndarray, bool]:
    """A garment reconstructed in the camera of an estimated body, moved into the sample's frame.

    An orthographic image fixes a garment only up to its camera: where the image's pixels lie in
    the world, their size in metres, and the depth of the whole scene, which it does not show at
    all. A body estimator that fits its own camera (``keypoint_fit``, an ONNX body network)
    reconstructs the garment in that camera's world, which differs from the sample's by a scale
    and a shift. Each vertex keeps its pixel: projected by the estimate's camera, unprojected by the
    sample's; its depth is scaled by the ratio of the two cameras' pixel sizes, and the one thing the
    image cannot tell, the garment's depth as a whole, is taken from the truth: the garment is
    shifted along the view axis so that its surface's mean depth (area-weighted) is the true
    garment's. Everything else (its shape, its relief in depth, its place in the image) stays the
    reconstruction's. The ``image_aligned`` rows of the tables are scored so (docs/evaluation.md).

    Args:
        vertices: ``(V, 3)`` the reconstructed garment, world frame of ``body.camera``.
        body: the reconstruction's ``BodyEstimate`` (its ``camera``).
        truth: the sample (``camera``, ``garment_vertices``, ``garment.mesh_faces``).
        faces: ``(F, 3)`` the reconstructed garment's triangles (``None``: the vertices' mean depth).

    Returns:
        the vertices in the sample's frame and whether they moved (``False``: the body has the
        sample's camera, or no camera, and the vertices are returned as they are).

    Raises:
        ValueError: the cameras differ and one of them is not orthographic (a perspective
            estimate is not aligned by a pixel scale alone).
    """
    own, theirs = getattr(body, "camera", None), truth.camera
    v = np.asarray(vertices, np.float64)
    if own is None or own.to_dict() == theirs.to_dict():
        return np.asarray(vertices, np.float32), False
    if not (own.parallel_rays and theirs.parallel_rays):
        raise ValueError("cannot align a reconstruction made in another camera unless both cameras are orthographic")
    pixels, depth = own.project(v, "front")
    k = float(theirs.metres_per_pixel(np.zeros(1))[0] / own.metres_per_pixel(np.zeros(1))[0])
    true_v = np.asarray(truth.garment_vertices, np.float64)
    # the move scales every length by k, so the area weights of the garment's own frame serve
    shift = (_mean_depth(true_v, theirs.depth_of(true_v, "front"), truth.garment.mesh_faces)
             - _mean_depth(v, depth * k, faces))
    moved = theirs.unproject(pixels, depth * k + shift, "front")
    return np.asarray(moved, np.float32), True


def _mean_depth(points: np.ndarray, depth: np.ndarray, faces: Any) -> float:
    """Mean depth of a surface, each triangle weighted by its area (its vertices' mean without faces)."""
    d = np.asarray(depth, np.float64)
    if faces is None:
        return float(d.mean())
    f = np.asarray(faces, np.int64)
    p = np.asarray(points, np.float64)[f]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    return float((d[f].mean(1) * area).sum() / max(area.sum(), 1e-12))


def silhouettes(camera: Any, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(2, H, W) bool`` front and (mirrored) back silhouettes of a mesh seen by ``camera``.

    The pixels whose ray hits the mesh at all: ``Observations.garment_silhouette`` of
    ``dmap.render.observations.render_observations`` for the mesh alone, cast with the same
    ray caster (``dmap.render.raycast.RayCaster``) without the normal, depth and UV images that
    function also makes (a tenth of its time at the fine resolution).
    """
    from dmap.geometry.camera import VIEWS
    from dmap.render.raycast import RayCaster

    caster = RayCaster(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    shape = (camera.height, camera.width)
    return np.stack([caster.cast(*camera.pixel_rays(view)).hit.reshape(shape) for view in VIEWS])


def fine_camera(camera: Any, vertices: np.ndarray, max_pixel_m: float = FINE_PIXEL_M) -> Any:
    """``camera`` with ``k`` times as many pixels per side, ``k`` the smallest integer for which a
    pixel is at most ``max_pixel_m`` wide on the garment ``vertices``.

    Each pixel of ``camera`` becomes ``k x k`` pixels of the result (the same image plane, centre
    and depth range), so the two renders cover the same view. For a perspective camera the widest
    footprint is the one at the farthest garment vertex of either view.

    Args:
        camera: ``dmap.geometry.camera.OrthographicCamera`` or ``PerspectiveCamera``.
        vertices: ``(V, 3)`` the garment the pixels must resolve (world, metres).
        max_pixel_m: the largest pixel footprint wanted.

    Raises:
        ValueError: ``max_pixel_m`` is not positive, or the camera is of another kind.
    """
    if not max_pixel_m > 0:
        raise ValueError(f"max_pixel_m must be positive, got {max_pixel_m}")
    v = np.asarray(vertices, np.float64)
    depth = np.concatenate([camera.depth_of(v, view) for view in ("front", "back")])
    widest = float(np.max(camera.metres_per_pixel(depth)))
    k = max(1, math.ceil(widest / max_pixel_m - 1e-9))
    k = min(k, max(1, MAX_FINE_SIDE // max(camera.height, camera.width)))
    return scaled_camera(camera, k)


def scaled_camera(camera: Any, k: int) -> Any:
    """``camera`` with ``k`` times the pixels per side and ``k`` times smaller pixels.

    Raises:
        ValueError: ``k`` is below 1, or the camera has neither an ``extent`` (orthographic) nor a
            ``focal`` (perspective).
    """
    if k < 1:
        raise ValueError(f"the scale factor must be >= 1, got {k}")
    fields = {"height": camera.height * k, "width": camera.width * k}
    if hasattr(camera, "focal"):
        fields["focal"] = camera.focal * k  # the width of a pixel at depth d is d / focal
    elif not hasattr(camera, "extent"):  # an orthographic camera's extent spans the width: unchanged
        raise ValueError(f"cannot scale a {type(camera).__name__}: expected an orthographic or a perspective camera")
    return dataclasses.replace(camera, **fields)


def describe(sample: Any) -> dict[str, Any]:
    """What the error of a sample is plotted against; ``None`` for what the sample does not have.

    Returns:
        ``looseness_cm``: mean distance of the true garment's vertices to the body surface (cm;
        needs ``body_vertices`` and ``body_faces``); ``view_deg``: the view's rotation about the
        vertical axis (degrees, ``view_angle``); ``pose_deg``: the mean rotation of the posed bones
        away from the A-pose (degrees, ``body_params["pose"]``, rotation vectors); ``motion``: the
        kind of motion the pose was taken from (``info["motion"]``).
    """
    out: dict[str, Any] = {k: None for k in DESCRIPTORS}
    body_v, body_f = getattr(sample, "body_vertices", None), getattr(sample, "body_faces", None)
    if body_v is not None and body_f is not None:
        from dmap.metrics import closest_on_surface

        d, _ = closest_on_surface(np.asarray(sample.garment_vertices, np.float64), np.asarray(body_v), np.asarray(body_f))
        out["looseness_cm"] = float(100.0 * d.mean())
    view = getattr(sample, "view_angle", None)
    if view is not None:
        out["view_deg"] = float(math.degrees(view))
    pose = (getattr(sample, "body_params", None) or {}).get("pose")
    if pose is not None:
        rotvec = np.asarray(pose, np.float64).reshape(-1, 3)
        out["pose_deg"] = float(np.degrees(np.linalg.norm(rotvec, axis=1).mean()))
    motion = (getattr(sample, "info", None) or {}).get("motion")
    out["motion"] = None if motion is None else str(motion)
    return out
