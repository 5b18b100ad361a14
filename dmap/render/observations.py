"""Render the image-space observations of a synthetic sample (paper Sec. 4.1, 4.2).

One call casts one ray per pixel for the front and the (mirrored) back view of a camera, against
the garment and the body separately, and derives every image the pipeline's stages consume or are
trained on: garment masks, normals ``N``, depth ``D^g``, UV-coordinate images ``C``, body part
segmentations ``S`` and body depth ``D^b``, 2D keypoints and a shaded RGB image.

Per-view arrays are stacked along a leading view axis of size 2: index 0 = front, 1 = back
(``dmap.geometry.camera.VIEWS``). All frames and sign conventions follow ``docs/conventions.md``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dmap.geometry.camera import VIEWS
from dmap.render.raycast import RayCaster, RayHits
from dmap.render.shading import Appearance, sample_appearance, shade_image


@dataclasses.dataclass(frozen=True)
class Observations:
    """Rendered observations of one sample; ``V = 2`` views (0 front, 1 mirrored back).

    Attributes:
        camera: the camera that rendered them.
        garment_mask: ``(2, H, W) bool`` garment pixels that are the first hit among garment and
            body (the garment visible in front of the body).
        garment_silhouette: ``(2, H, W) bool`` pixels whose ray hits the garment at all (the body
            ignored); a superset of ``garment_mask``.
        garment_normals: ``(2, 3, H, W) float32`` unit normals ``N`` in the view's camera frame
            (interpolated vertex normals, turned to face the camera where the ray sees the inside of
            the garment, so ``n_z >= 0`` up to interpolation); 0 outside ``garment_mask``.
        garment_depth: ``(2, H, W) float32`` garment depth ``D^g`` (``z_front - Z`` front,
            ``Z - z_back`` back), 0 outside ``garment_mask``.
        garment_coords: ``(2, 3, H, W) float32`` UV-coordinate image ``C = (u, v, side)``: the
            pattern coordinates interpolated in the hit face and its panel side (+1 front panel, -1
            back panel); 0 outside ``garment_mask``, so ``garment_mask == (C[:, 2] != 0)``.
        garment_face: ``(2, H, W) int64`` hit garment face, -1 outside ``garment_mask``.
        body_mask: ``(2, H, W) bool`` pixels hitting the body rendered alone (no garment).
        body_parts: ``(2, H, W) int64`` part segmentation ``S`` of the body alone: the part id of the
            hit face's corner nearest the hit (largest barycentric weight); 0 = background.
        body_depth: ``(2, H, W) float32`` body depth ``D^b`` of the body alone; 0 outside body_mask.
        body_normals: ``(2, 3, H, W) float32`` camera-frame normals of the body alone; 0 outside.
        keypoints2d: ``(K, 2) float32`` front-view pixel coordinates ``(x, y)`` of the 3D
            keypoints (COCO order as given), or None.
        keypoints_visible: ``(K,) bool`` whether each keypoint projects inside the image, or None.
        shaded_rgb: ``(3, H, W) float32`` in ``[0, 1]``: the front view shaded (the "photo"), or
            None when shading was not asked for.
        appearance: the lights and materials used for ``shaded_rgb``, or None.
    """

    camera: object
    garment_mask: np.ndarray
    garment_silhouette: np.ndarray
    garment_normals: np.ndarray
    garment_depth: np.ndarray
    garment_coords: np.ndarray
    garment_face: np.ndarray
    body_mask: np.ndarray
    body_parts: np.ndarray
    body_depth: np.ndarray
    body_normals: np.ndarray
    keypoints2d: np.ndarray | None
    keypoints_visible: np.ndarray | None
    shaded_rgb: np.ndarray | None
    appearance: Appearance | None


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals.

    Args:
        vertices: ``(V, 3)`` positions.
        faces: ``(F, 3)`` counter-clockwise (seen from outside) vertex indices.

    Returns:
        ``(V, 3) float64`` unit normals (0 for unused vertices).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 area
    n = np.zeros_like(v)
    for k in range(3):
        for c in range(3):
            n[:, c] += np.bincount(f[:, k], weights=fn[:, c], minlength=len(v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)


def _interp(hits: RayHits, values: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-corner values ``(F, 3, C)`` at the hits ``(N, C)``."""
    face = np.where(hits.hit, hits.face, 0)
    return np.einsum("nk,nkc->nc", hits.barycentric.astype(np.float64), values[face])


def _normals_image(camera, view, hits, corner_normals, face_camera, H, W):
    n = _interp(hits, corner_normals)
    if face_camera:
        n[hits.hit & ~hits.front_facing] *= -1.0
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    n = camera.to_camera_normals(n, view)
    n[~hits.hit] = 0.0
    return n.T.reshape(3, H, W)


def render_observations(
    camera,
    garment_vertices: np.ndarray,
    garment_mesh_faces: np.ndarray,
    face_uv: np.ndarray,
    face_side: np.ndarray,
    body_vertices: np.ndarray | None = None,
    body_faces: np.ndarray | None = None,
    body_part_ids: np.ndarray | None = None,
    keypoints3d: np.ndarray | None = None,
    *,
    shade: bool = True,
    appearance: Appearance | None = None,
    rng: np.random.Generator | int | None = None,
    normals_face_camera: bool = True,
) -> Observations:
    """Render front and back observations of a garment on a body.

    Args:
        camera: ``OrthographicCamera`` or ``PerspectiveCamera``.
        garment_vertices: ``(V, 3)`` welded garment vertices (world, metres).
        garment_mesh_faces: ``(F, 3)`` faces into ``garment_vertices`` (``vertex_of_panel[faces]``).
        face_uv: ``(F, 3, 2)`` per-corner pattern ``(u, v)`` (``panel_uv[faces]``).
        face_side: ``(F,)`` int8 panel side per face (+1 front, -1 back).
        body_vertices: ``(Vb, 3)`` body vertices, or None for a garment alone.
        body_faces: ``(Fb, 3)`` body faces.
        body_part_ids: ``(Vb,)`` int part id per body vertex (1-based; 0 = none).
        keypoints3d: ``(K, 3)`` 3D joints (e.g. COCO), or None.
        shade: whether to make ``shaded_rgb`` (front view).
        appearance: the lights and materials; drawn from ``rng`` when None.
        rng: numpy Generator or seed for :func:`sample_appearance`.
        normals_face_camera: flip the normal where a ray sees the back of a face (inside of the
            garment), as an image normal estimator would report it.

    Returns:
        :class:`Observations`.
    """
    gv = np.asarray(garment_vertices, dtype=np.float64)
    gf = np.asarray(garment_mesh_faces, dtype=np.int64)
    face_uv = np.asarray(face_uv, dtype=np.float64)
    face_side = np.asarray(face_side)
    if face_uv.shape != (len(gf), 3, 2):
        raise ValueError(f"face_uv must have shape {(len(gf), 3, 2)}, got {face_uv.shape}")
    if face_side.shape != (len(gf),):
        raise ValueError(f"face_side must have shape {(len(gf),)}, got {face_side.shape}")
    has_body = body_vertices is not None
    if has_body:
        bv = np.asarray(body_vertices, dtype=np.float64)
        bf = np.asarray(body_faces, dtype=np.int64)
        parts = (np.ones(len(bv), dtype=np.int64) if body_part_ids is None
                 else np.asarray(body_part_ids, dtype=np.int64))
        if parts.shape != (len(bv),):
            raise ValueError(f"body_part_ids must have shape {(len(bv),)}, got {parts.shape}")

    H, W = camera.height, camera.width
    garment = RayCaster(gv, gf)
    body = RayCaster(bv, bf) if has_body else None
    g_corner_n = vertex_normals(gv, gf)[gf]  # (F, 3, 3)
    b_corner_n = vertex_normals(bv, bf)[bf] if has_body else None

    out = {k: [] for k in ("gm", "gs", "gn", "gd", "gc", "gfi", "bm", "bp", "bd", "bn")}
    for view in VIEWS:
        o, d = camera.pixel_rays(view)
        hg = garment.cast(o, d)
        hb = body.cast(o, d) if has_body else None
        sil = hg.hit
        vis = sil & ~(hb.t < hg.t) if has_body else sil.copy()

        depth = np.zeros(H * W)
        depth[vis] = camera.depth_of(hg.points(o, d)[vis], view)
        normals = _normals_image(camera, view, hg, g_corner_n, normals_face_camera, H, W)
        normals[:, ~vis.reshape(H, W)] = 0.0
        uv = _interp(hg, face_uv)
        side = np.where(hg.hit, face_side[np.where(hg.hit, hg.face, 0)], 0).astype(np.float64)
        coords = np.concatenate([uv, side[:, None]], 1)
        coords[~vis] = 0.0
        out["gm"].append(vis.reshape(H, W))
        out["gs"].append(sil.reshape(H, W))
        out["gn"].append(normals)
        out["gd"].append(depth.reshape(H, W))
        out["gc"].append(coords.T.reshape(3, H, W))
        out["gfi"].append(np.where(vis, hg.face, -1).reshape(H, W))

        if has_body:
            bmask = hb.hit
            bdepth = np.zeros(H * W)
            bdepth[bmask] = camera.depth_of(hb.points(o, d)[bmask], view)
            corner = np.argmax(hb.barycentric, axis=1)
            face = np.where(bmask, hb.face, 0)
            bparts = np.where(bmask, parts[bf[face, corner]], 0)
            bnormals = _normals_image(camera, view, hb, b_corner_n, False, H, W)
        else:
            bmask = np.zeros(H * W, dtype=bool)
            bdepth = np.zeros(H * W)
            bparts = np.zeros(H * W, dtype=np.int64)
            bnormals = np.zeros((3, H, W))
        out["bm"].append(bmask.reshape(H, W))
        out["bp"].append(bparts.reshape(H, W))
        out["bd"].append(bdepth.reshape(H, W))
        out["bn"].append(bnormals)

    st = {k: np.stack(v) for k, v in out.items()}
    kp2d = kp_vis = None
    if keypoints3d is not None:
        kp = np.asarray(keypoints3d, dtype=np.float64).reshape(-1, 3)
        pix, _ = camera.project(kp, "front")
        kp2d = pix.astype(np.float32)
        kp_vis = (pix[:, 0] >= 0) & (pix[:, 0] < W) & (pix[:, 1] >= 0) & (pix[:, 1] < H)

    rgb = None
    if shade:
        appearance = appearance if appearance is not None else sample_appearance(rng)
        body_visible = st["bm"][0] & ~st["gm"][0]
        rgb = shade_image(appearance, st["gm"][0], st["gn"][0], st["gc"][0, :2],
                          body_visible, st["bn"][0])
    else:
        appearance = None

    return Observations(
        camera=camera,
        garment_mask=st["gm"],
        garment_silhouette=st["gs"],
        garment_normals=st["gn"].astype(np.float32),
        garment_depth=st["gd"].astype(np.float32),
        garment_coords=st["gc"].astype(np.float32),
        garment_face=st["gfi"].astype(np.int64),
        body_mask=st["bm"],
        body_parts=st["bp"].astype(np.int64),
        body_depth=st["bd"].astype(np.float32),
        body_normals=st["bn"].astype(np.float32),
        keypoints2d=kp2d,
        keypoints_visible=kp_vis,
        shaded_rgb=rgb,
        appearance=appearance,
    )


__all__ = ["Observations", "render_observations", "vertex_normals"]
