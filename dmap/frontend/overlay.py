"""The reconstruction drawn over the photo it came from.

The meshes are seen by the framed image's orthographic camera (the body estimate's), widened to
the whole photo with ``Framing.to_source`` (:func:`photo_camera`: the crop of an orthographic camera
is one, and so is its inverse), so parts outside the crop (a head above a framed shirt) are drawn
too, at the photo's resolution (at most :data:`MAX_RENDER_SIDE` pixels), with flat Lambert shading
(the normal's component towards the camera) in one colour per mesh; a garment mask's outline can
be drawn on top. :func:`reconstruction_overlay` draws a whole reconstruction (garment blue, body
grey), :func:`mesh_overlay` any meshes.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = ["MAX_RENDER_SIDE", "GARMENT_RGB", "BODY_RGB", "photo_camera", "mesh_overlay", "reconstruction_overlay"]

MAX_RENDER_SIDE = 1024
"""Longer side (pixels) the meshes are rendered at; a larger photo gets the render enlarged."""

GARMENT_RGB = (0.25, 0.55, 1.0)
BODY_RGB = (0.85, 0.85, 0.85)


def _render(camera: Any, meshes: Sequence[tuple[np.ndarray, np.ndarray, tuple[float, float, float]]]):
    """``(H, W, 3)`` colours and ``(H, W)`` coverage of meshes seen from the front by ``camera``."""
    from dmap.render.raycast import RayCaster, cast_closest

    h, w = camera.image_shape
    casters = [RayCaster(np.asarray(v, np.float64), np.asarray(f, np.int64)) for v, f, _ in meshes]
    origins, directions = camera.pixel_rays("front")
    hits = cast_closest(casters, origins, directions)
    rgb = np.zeros((h * w, 3), np.float32)
    for k, (v, f, colour) in enumerate(meshes):
        v, f = np.asarray(v, np.float64), np.asarray(f, np.int64)
        normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        mine = hits.hit & (hits.mesh == k)
        light = 0.35 + 0.65 * np.abs(normals[hits.face[mine], 2])
        rgb[mine] = light[:, None] * np.asarray(colour, np.float32)
    return rgb.reshape(h, w, 3), hits.hit.reshape(h, w)


def photo_camera(camera: Any, to_source: np.ndarray, size: tuple[int, int], scale: float = 1.0) -> Any:
    """The orthographic camera of the whole photo that sees what the framed ``camera`` sees.

    Args:
        camera: the framed image's orthographic camera.
        to_source: framed pixel -> photo pixel (a scale and a shift).
        size: ``(H, W)`` of the photo.
        scale: pixels of the returned camera per photo pixel.
    """
    from dmap.geometry.camera import OrthographicCamera

    a, x0, y0 = float(to_source[0, 0]), float(to_source[0, 2]), float(to_source[1, 2])
    s = camera.pixel_size / a                       # metres per photo pixel
    h, w = size
    centre = (camera.center[0] + ((w / 2.0 - x0) / a - camera.width / 2.0) * camera.pixel_size,
              camera.center[1] - ((h / 2.0 - y0) / a - camera.height / 2.0) * camera.pixel_size)
    hs, ws = max(1, round(h * scale)), max(1, round(w * scale))
    return OrthographicCamera(height=hs, width=ws, extent=s * w, center=centre, z_front=camera.z_front,
                              z_back=camera.z_back)


def mesh_overlay(photo: np.ndarray, camera: Any, to_source: np.ndarray,
                 meshes: Sequence[tuple[np.ndarray, np.ndarray, tuple[float, float, float]]],
                 outline: np.ndarray | None = None, opacity: float = 0.65) -> np.ndarray:
    """Meshes seen by the framed camera, drawn over the whole photo.

    Args:
        photo: ``(3, H, W)`` float RGB in [0, 1].
        camera: the framed image's orthographic camera (``BodyEstimate.camera``).
        to_source: framed pixel -> photo pixel (``Framing.to_source``).
        meshes: ``(vertices (V, 3), faces (F, 3), rgb colour)`` per mesh, world metres.
        outline: ``(H, W)`` bool mask in the photo's pixels whose outline is drawn in white, or ``None``.
        opacity: of the meshes over the photo.

    Returns:
        ``(H, W, 3)`` uint8 RGB.
    """
    import cv2

    h, w = photo.shape[1:]
    scale = min(1.0, MAX_RENDER_SIDE / max(h, w))
    colours, covered = _render(photo_camera(camera, to_source, (h, w), scale), meshes)
    if scale < 1.0:
        colours = cv2.resize(colours, (w, h), interpolation=cv2.INTER_LINEAR)
        covered = cv2.resize(covered.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    base = np.moveaxis(np.asarray(photo, np.float32), 0, -1)
    alpha = opacity * np.clip(np.asarray(covered, np.float32), 0.0, 1.0)[..., None]
    out = np.ascontiguousarray(((1.0 - alpha) * base + alpha * colours) * 255.0).clip(0, 255).astype(np.uint8)
    if outline is not None:
        contours, _ = cv2.findContours(np.asarray(outline, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, (255, 255, 255), max(1, round(max(h, w) / 400)))
    return out


def reconstruction_overlay(result: Any, photo: Any) -> np.ndarray:
    """A reconstruction (``dmap.types.Reconstruction``) over the photo it was made from.

    Args:
        result: the reconstruction: its final garment and body, seen by the observations' camera,
            mapped back with ``result.observations.framing.to_source``.
        photo: the input as given to the pipeline (``ctx.input``).

    Returns:
        ``(H, W, 3)`` uint8 RGB; the garment blue, the body grey, the segmented garment outlined.

    Raises:
        InputError: the observations have no camera.
    """
    from dmap.errors import InputError
    from dmap.frontend.framing import warp_to_source

    obs = result.observations
    camera = obs.camera
    if camera is None:
        raise InputError("reconstruction_overlay: the observations have no camera")
    mesh = result.garment.mesh
    meshes = [(mesh.vertices, mesh.mesh_faces, GARMENT_RGB), (result.body.vertices, result.body.faces, BODY_RGB)]
    to_source = np.asarray(obs.framing.to_source, np.float64)
    mask, _ = warp_to_source(obs.segmentation.garment_mask.astype(np.float32), to_source, photo.image.shape[1:],
                             nearest=True)
    return mesh_overlay(photo.image, camera, to_source, meshes, outline=mask > 0.5)
