"""``summary.png``: one image of a run, drawn with OpenCV.

Top row: the input image, the garment mask over it, the front and back normal maps (N_F, N_B; RGB =
``(n + 1) / 2``). Middle row: the pattern-coordinate maps C_F and C_B (red = ``u``, green = ``v``,
blue = front panel), then the reconstruction (garment coloured by its pattern coordinates and shaded
by its normals, body grey) rendered with ``dmap.render`` by the observations' camera over the input
(front) and over N_B (back), the observed garment outline in white. Bottom row: the recovered
sewing pattern (``dmap.output.pattern``), front and back side by side, seams in their colours.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dmap.output.pattern import Pattern, segment_points, signed_area, grain_line, panel_offsets, seam_colour
from dmap.types import Reconstruction

__all__ = ["TILE", "summary_image", "write_summary"]

TILE = 192
"""Side of one tile in pixels."""


def _bgr(hex_colour: str) -> tuple[int, int, int]:
    r, g, b = (int(hex_colour[k:k + 2], 16) for k in (1, 3, 5))
    return b, g, r


def _tile(rgb: np.ndarray, title: str) -> np.ndarray:
    """An ``(H, W, 3)`` float RGB image in [0, 1] as a titled ``TILE x TILE`` BGR uint8 tile."""
    import cv2

    img = (np.clip(rgb, 0.0, 1.0) * 255).astype(np.uint8)[..., ::-1]
    img = cv2.resize(np.ascontiguousarray(img), (TILE, TILE), interpolation=cv2.INTER_NEAREST)
    cv2.putText(img, title, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, title, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def _normals_rgb(n: np.ndarray | None, mask: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray:
    if n is None or mask is None:
        return np.zeros((*shape, 3))
    return np.where(mask[..., None], (np.moveaxis(n, 0, -1) + 1.0) * 0.5, 0.0)


def _coords_rgb(c: np.ndarray, mask: np.ndarray) -> np.ndarray:
    rgb = np.stack([(c[0] + 1) * 0.5, (c[1] + 1) * 0.5, np.where(c[2] > 0, 1.0, 0.25)], -1)
    return np.where(mask[..., None], rgb, 0.0)


def _render(result: Reconstruction) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The reconstruction seen by the observations' camera: ``(2, H, W, 3)`` colours and
    ``(2, H, W)`` coverage (front, mirrored back), or ``None`` without a camera."""
    from dmap.render import render_observations

    camera = result.observations.camera
    if camera is None:
        return None
    mesh, body = result.garment.mesh, result.body
    faces = np.asarray(mesh.faces, np.int64)
    obs = render_observations(camera, mesh.vertices, mesh.mesh_faces, np.asarray(mesh.panel_uv)[faces],
                              np.asarray(mesh.panel_side)[faces[:, 0]], body.vertices, body.faces, shade=False)
    colours, covered = [], []
    for k in range(2):
        g, b = obs.garment_mask[k], obs.body_mask[k] & ~obs.garment_mask[k]
        light_g = 0.35 + 0.65 * np.clip(obs.garment_normals[k][2], 0, 1)
        light_b = 0.35 + 0.65 * np.clip(obs.body_normals[k][2], 0, 1)
        rgb = _coords_rgb(obs.garment_coords[k], g) * light_g[..., None]
        rgb = np.where(b[..., None], 0.75 * light_b[..., None], rgb)
        colours.append(rgb)
        covered.append(g | b)
    return np.stack(colours), np.stack(covered), obs.garment_mask


def _overlay(background: np.ndarray, render: np.ndarray, covered: np.ndarray, outline: np.ndarray) -> np.ndarray:
    import cv2

    out = np.where(covered[..., None], 0.3 * background + 0.7 * render, background)
    contours, _ = cv2.findContours(outline.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    img = np.ascontiguousarray(out.astype(np.float32))
    cv2.drawContours(img, contours, -1, (1.0, 1.0, 1.0), 1)
    return img


def _pattern_tile(pattern: Pattern, width: int, height: int) -> np.ndarray:
    """The pattern drawn into a ``(height, width, 3)`` BGR uint8 image."""
    import cv2

    img = np.full((height, width, 3), 255, np.uint8)
    offsets, (x0, y0, x1, y1) = panel_offsets(pattern)
    legend_w = 170
    s = min((width - legend_w - 20) / max(x1 - x0, 1e-6), (height - 30) / max(y1 - y0, 1e-6))

    def px(pts: np.ndarray, dx: float) -> np.ndarray:
        return np.stack([10 + (pts[:, 0] + dx - x0) * s, 20 + (y1 - pts[:, 1]) * s], -1).round().astype(np.int32)

    labels = [sm.label for sm in pattern.seams]
    for panel, dx in zip(pattern.panels, offsets):
        polys = [px(pattern.to_cm(o), dx) for o in panel.outlines]
        for outline, poly in sorted(zip(panel.outlines, polys), key=lambda op: -signed_area(op[0])):
            cv2.fillPoly(img, [poly], (230, 239, 244) if signed_area(outline) > 0 else (255, 255, 255))
        cv2.polylines(img, polys, True, (0, 0, 0), 1, cv2.LINE_AA)
        for outline, segs in zip(panel.outlines, panel.segments):
            for seg in segs:
                if seg.label is not None:
                    pts = px(pattern.to_cm(segment_points(outline, seg)), dx)
                    cv2.polylines(img, [pts], False, _bgr(seam_colour(labels, seg.label)), 3, cv2.LINE_AA)
        g = px(grain_line(pattern, panel), dx)
        cv2.arrowedLine(img, tuple(map(int, g[1])), tuple(map(int, g[0])), (60, 60, 60), 1, tipLength=0.08)
        cv2.arrowedLine(img, tuple(map(int, g[0])), tuple(map(int, g[1])), (60, 60, 60), 1, tipLength=0.08)
        cv2.putText(img, panel.name, (int(g[0][0]) + 4, int(g.mean(0)[1])), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"pattern ({x1 - x0:.0f} x {y1 - y0:.0f} cm)", (6, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                (0, 0, 0), 1, cv2.LINE_AA)
    for k, label in enumerate(sorted(set(labels))):
        y = 30 + 16 * k
        colour = _bgr(seam_colour(labels, label))
        cv2.line(img, (width - legend_w, y - 4), (width - legend_w + 16, y - 4), colour, 3)
        cv2.putText(img, label, (width - legend_w + 22, y), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return img


def summary_image(result: Reconstruction, pattern: Pattern) -> np.ndarray:
    """The summary of a run (module docstring) as a ``(2 * TILE + 3 * TILE // 2, 4 * TILE, 3)``
    BGR uint8 image."""
    obs = result.observations
    image = np.moveaxis(np.asarray(obs.input.image, np.float64), 0, -1)
    shape = image.shape[:2]
    mask = np.asarray(obs.segmentation.garment_mask)
    normals, mapping = obs.normals, obs.mapping
    masked = np.where(mask[..., None], 0.5 * image + 0.5 * np.array([1.0, 0.2, 0.2]), 0.5 * image)
    top = [_tile(image, "input"), _tile(masked, f"mask ({obs.category})"),
           _tile(_normals_rgb(normals.front, normals.front_mask, shape), "N_F"),
           _tile(_normals_rgb(normals.back, normals.back_mask, shape), "N_B")]
    back_background = _normals_rgb(normals.back, normals.back_mask, shape) * 0.6
    middle = [_tile(_coords_rgb(mapping.coords_front, mapping.mask_front), "C_F"),
              _tile(_coords_rgb(mapping.coords_back, mapping.mask_back), "C_B")]
    rendered = _render(result)
    if rendered is None or rendered[0].shape[1:3] != shape:
        middle += [_tile(image * 0.3, "no camera to render"), _tile(back_background, "no camera to render")]
    else:
        colours, covered, _ = rendered
        middle += [_tile(_overlay(image, colours[0], covered[0], mapping.mask_front), "result, front"),
                   _tile(_overlay(back_background, colours[1], covered[1], mapping.mask_back), "result, back")]
    bottom = _pattern_tile(pattern, 4 * TILE, 3 * TILE // 2)
    return np.concatenate([np.concatenate(top, 1), np.concatenate(middle, 1), bottom], 0)


def write_summary(path: Path, result: Reconstruction, pattern: Pattern) -> None:
    """Write :func:`summary_image` as PNG.

    Raises:
        OSError: the image could not be written.
    """
    import cv2

    if not cv2.imwrite(str(path), summary_image(result, pattern)):
        raise OSError(f"cannot write {path}")
