"""Image-space losses of the garment refinement (paper Eq. postrefine), on projected vertices.

No rasteriser: the losses are evaluated at the garment's vertices projected into each view (front
and mirrored back, those of ``PartialUVMap.views``), and the ray caster (``dmap.render.raycast``)
says which vertices a view sees and which garment pixels no face covers. Visibility is
recomputed every few iterations (:meth:`ImageLosses.update`), the losses every iteration
(:meth:`ImageLosses.__call__`), so a step costs a few gathers and ``grid_sample`` calls.

Terms (:class:`dmap.refine.settings.LossWeights` has their weights):

- ``mask``: the distance outside the garment masks of every vertex
  (:class:`dmap.geometry.silhouette.SilhouetteDistance`, 0 where the body hides it), squared;
- ``coverage``: every garment pixel whose ray misses the garment pulls its nearest projected
  vertex, the squared image distance (the soft silhouette's other half);
- ``depth``, ``normal``: a visible vertex against D^g and N at its pixel (bilinear, where all four
  neighbouring pixels are garment pixels; depth only where N faces the camera), ``normal`` as
  ``1 - cos`` of its vertex normal;
- ``uv``: a visible vertex's own panel coordinates against C = (u, v) at its pixel where C's side
  is its panel's; its gradient moves the projection along the image gradient of C;
- ``uv_map``: Eq. (luv), the UV map of G read at the centres of the observed cells of M~ against
  U~: each observed centre's face and barycentric weights in G's pattern are found once.

Geometric residuals are in centimetres and squared (a 1 cm misfit costs 1); depth and UV through a
robust penalty that is flat beyond a centimetre or two.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from dmap.geometry.silhouette import SilhouetteDistance
from dmap.physics.energies import vertex_normals
from dmap.render.raycast import RayCaster, merge_closest
from dmap.types import GarmentMeshData, Observations

__all__ = ["ImageLosses", "uv_map_weights", "match_nearest", "coverage_gap"]

CM = 100.0
"""Centimetres per metre: the unit of the residuals."""

_DEPTH_OUTLIER_CM = 5.0
"""A vertex further than this from D^g at its pixel sees another layer there (no depth term)."""

_DEPTH_SCALE_CM = 1.0
_UV_SCALE_CM = 2.0
"""Scales ``c`` of the robust (Cauchy) penalty ``c^2 log(1 + r^2 / c^2)`` of the depth and UV
residuals: quadratic below ``c``, flat beyond, so that the pixels where a bilinear sample blends
two layers or two parts of a panel (a few percent, up to 20 cm of fabric) do not steer the fit."""

_MIN_FACING = 0.3
"""The depth term skips pixels whose normal N is more oblique than this (``n_z``): there a fraction of
a pixel is centimetres of depth, and bilinear D^g is no measurement of the vertex's."""


def _rays_through(camera: Any, pixels: np.ndarray, view: str) -> tuple[np.ndarray, np.ndarray]:
    """Rays of ``view`` through continuous ``pixels (N, 2)``: origins on the view plane, unit directions."""
    origins = np.asarray(camera.unproject(pixels, np.zeros(len(pixels)), view), np.float64)
    ahead = np.asarray(camera.unproject(pixels, np.ones(len(pixels)), view), np.float64)
    directions = ahead - origins
    return origins, directions / np.linalg.norm(directions, axis=1, keepdims=True)


def _robust(squared: torch.Tensor, scale: float) -> torch.Tensor:
    """Cauchy penalty ``c^2 log(1 + r^2 / c^2)`` of squared residuals (``r^2`` for small ``r``)."""
    return scale * scale * torch.log1p(squared / (scale * scale))


def _sample(image: torch.Tensor, pixels: torch.Tensor) -> torch.Tensor:
    """Bilinear samples ``(C, N)`` of ``image (C, H, W)`` at continuous ``pixels (N, 2)`` (centres at j + 0.5)."""
    h, w = image.shape[-2:]
    grid = torch.stack([2.0 * pixels[:, 0] / w - 1.0, 2.0 * pixels[:, 1] / h - 1.0], -1)
    return F.grid_sample(image[None], grid[None, None].to(image), mode="bilinear", padding_mode="zeros",
                         align_corners=False)[0, :, 0]


def match_nearest(centres: np.ndarray, pix: np.ndarray,
                  candidates: np.ndarray) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Pair each pixel centre with the nearest of some projected vertices (the soft silhouette's
    inside half: a pixel the mesh should cover but does not pulls that vertex).

    Args:
        centres: ``(N, 2)`` pixel centres (``j + 0.5, i + 0.5``).
        pix: ``(V, 2)`` projected vertices.
        candidates: indices into ``pix`` of the vertices that may be matched.

    Returns:
        ``(centres (N, 2) float32, vertices (N,) int64)`` as tensors, or ``None`` when either set is empty.
    """
    from scipy.spatial import cKDTree

    if len(centres) == 0 or len(candidates) == 0:
        return None
    _, nearest = cKDTree(pix[candidates]).query(centres)
    return torch.as_tensor(centres, dtype=torch.float32), torch.as_tensor(candidates[nearest])


def coverage_gap(camera: Any, pix: torch.Tensor, depth: torch.Tensor, centres: torch.Tensor,
                 nearest: torch.Tensor) -> torch.Tensor:
    """Mean squared image distance (cm^2 at each vertex's depth) from pixel centres to their vertices.

    Args:
        camera: the view's camera (``metres_per_pixel``).
        pix: ``(V, 2)`` projected vertices (gradients flow through); ``depth`` ``(V,)`` their depth.
        centres, nearest: the pairs of :func:`match_nearest`.

    Returns:
        A 0-dim tensor.
    """
    gap = (pix[nearest] - centres) * (camera.metres_per_pixel(depth[nearest]) * CM)[:, None]
    return (gap * gap).sum(-1).mean()


def uv_map_weights(mesh: GarmentMeshData, partial_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each observed cell centre of M~ lies on the pattern of ``mesh``.

    The panels are cast as flat meshes in UV (z = 0) and each observed centre as a ray along -z.

    Args:
        mesh: the garment (its ``panel_uv``, ``panel_side``, ``faces``, ``vertex_of_panel``).
        partial_mask: M~, ``(2, R, R)`` bool.

    Returns:
        ``cells (N, 3)`` int64 (panel, row, column) of the centres that fall on the pattern,
        ``vertices (N, 3)`` int64 welded vertices of their faces and ``weights (N, 3)`` float32
        barycentric weights: the UV map of G there is ``sum_k weights[:, k] * x[vertices[:, k]]``.
    """
    from dmap.geometry.uvmap import cell_centers

    uv = np.asarray(mesh.panel_uv, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    face_panel = np.where(np.asarray(mesh.panel_side)[faces[:, 0]] > 0, 0, 1)
    u, v = cell_centers(partial_mask.shape[-1])
    flat = np.concatenate([uv, np.zeros((len(uv), 1))], 1)
    cells, verts, weights = [], [], []
    for panel in (0, 1):
        rows, cols = np.nonzero(partial_mask[panel])
        panel_faces = faces[face_panel == panel]
        if len(rows) == 0 or len(panel_faces) == 0:
            continue
        origins = np.stack([u[cols], v[rows], np.ones(len(rows))], 1)
        directions = np.tile([0.0, 0.0, -1.0], (len(rows), 1))
        hits = RayCaster(flat, panel_faces).cast(origins, directions, max_t=2.0)
        keep = hits.hit
        cells.append(np.stack([np.full(keep.sum(), panel), rows[keep], cols[keep]], 1))
        verts.append(np.asarray(mesh.vertex_of_panel)[panel_faces[hits.face[keep]]])
        weights.append(hits.barycentric[keep])
    if not cells:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64), np.zeros((0, 3), np.float32)
    return (np.concatenate(cells).astype(np.int64), np.concatenate(verts).astype(np.int64),
            np.concatenate(weights).astype(np.float32))


class ImageLosses:
    """The image terms of Eq. (postrefine) for one garment and its observations.

    Args:
        observations: the observations (camera, garment masks, D^g, N, C, U~ and M~, the body; the
            views of ``partial_uv.views``).
        mesh: the garment being refined (topology and pattern; its vertices start the visibility).
        tolerance: metres a vertex may lie behind the first surface on its ray and count as seen.

    Raises:
        InputError: the observations have no camera.
    """

    def __init__(self, observations: Observations, mesh: GarmentMeshData, tolerance: float = 0.01) -> None:
        from dmap.errors import InputError
        from dmap.synth.patterns import CATEGORY_SCALE

        camera = observations.camera
        if camera is None:
            raise InputError("garment_refiner needs a camera (the body estimate's or the input's) to project the garment")
        self.camera = camera
        self.views = tuple(observations.partial_uv.views)
        self.tolerance = float(tolerance)
        self.faces = np.asarray(mesh.mesh_faces, np.int64)
        self.faces_t = torch.as_tensor(self.faces)
        self.fabric_cm = CM * CATEGORY_SCALE[mesh.category]  # cm of fabric per UV unit
        body = observations.body
        occluders = {view: getattr(body, f"depth_{view}") for view in self.views}
        self.silhouette = SilhouetteDistance(camera, observations.silhouettes, occluders)
        self.body_caster = RayCaster(np.asarray(body.vertices, np.float32), np.asarray(body.faces))
        self.garment_caster = RayCaster(np.asarray(mesh.vertices, np.float32), self.faces)

        # each welded vertex's panel coordinates on the front (0) and back (1) panel, where it has one
        num = len(mesh.vertices)
        self.vertex_uv = np.zeros((2, num, 2), np.float32)
        self.has_side = np.zeros((2, num), bool)
        panel = np.where(np.asarray(mesh.panel_side) > 0, 0, 1)
        self.vertex_uv[panel, mesh.vertex_of_panel] = mesh.panel_uv
        self.has_side[panel, mesh.vertex_of_panel] = True

        m = observations.mapping
        self.images: dict[str, torch.Tensor] = {}  # view -> (8, H, W): mask, D^g, N (3), C (3)
        for view in self.views:
            normals = getattr(observations.normals, view)
            if normals is None:
                normals = np.zeros((3, *camera.image_shape), np.float32)
            mask = getattr(m, f"mask_{view}")
            stack = np.concatenate([mask[None].astype(np.float32), getattr(m, f"depth_{view}")[None],
                                    normals, getattr(m, f"coords_{view}")], 0)
            self.images[view] = torch.as_tensor(np.ascontiguousarray(stack), dtype=torch.float32)
        self.has_normals = {view: getattr(observations.normals, view) is not None for view in self.views}

        partial = observations.partial_uv
        cells, self.uv_vertices, weights = uv_map_weights(mesh, np.asarray(partial.mask))
        self.uv_weights = torch.as_tensor(weights)
        self.uv_targets = torch.as_tensor(np.asarray(partial.positions)[cells[:, 0], :, cells[:, 1], cells[:, 2]],
                                          dtype=torch.float32)
        self.uv_vertices_t = torch.as_tensor(self.uv_vertices)
        self.visible: dict[str, torch.Tensor] = {}
        self.visible_uv: dict[str, torch.Tensor] = {}
        self.uncovered: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        self.update(np.asarray(mesh.vertices, np.float32))

    def update(self, vertices: np.ndarray) -> dict[str, float]:
        """Recompute what each view sees of the garment at ``vertices``.

        A vertex is visible in a view when its pixel is inside the image and nothing (garment or body)
        lies more than ``tolerance`` in front of it on its ray; a garment pixel is uncovered when its
        ray misses the garment, and is matched with the nearest projected vertex.

        Args:
            vertices: ``(V, 3)`` current positions.

        Returns:
            ``{"<view>_visible": count, "<view>_uncovered": count}``.
        """
        self.garment_caster.update(vertices)
        h, w = self.camera.image_shape
        stats: dict[str, float] = {}
        for view in self.views:
            pix, depth = self.camera.project(vertices.astype(np.float64), view)
            pix = np.asarray(pix)
            origins, directions = _rays_through(self.camera, pix, view)
            hits = merge_closest([self.garment_caster.cast(origins, directions), self.body_caster.cast(origins, directions)])
            reach = np.linalg.norm(vertices - origins, axis=1)
            inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
            seen = inside & (~hits.hit | (hits.t >= reach - self.tolerance))
            # the panel side C shows at the vertex's pixel picks which of its panel coordinates to compare
            col = np.clip(pix[:, 0].astype(np.int64), 0, w - 1)
            row = np.clip(pix[:, 1].astype(np.int64), 0, h - 1)
            side = self.images[view][7].numpy()[row, col]
            panel = np.where(side > 0, 0, 1)
            matched = seen & (side != 0) & self.has_side[panel, np.arange(len(vertices))]
            self.visible[view] = torch.as_tensor(np.flatnonzero(seen))
            self.visible_uv[view] = torch.as_tensor(np.stack([np.flatnonzero(matched), panel[matched]], 1))

            mask = self.images[view][0].numpy() > 0.5
            rows, cols = np.nonzero(mask)
            centres = np.stack([cols + 0.5, rows + 0.5], 1)
            o, d = _rays_through(self.camera, centres, view)
            missed = ~self.garment_caster.cast(o, d).hit
            match = match_nearest(centres[missed], pix, np.flatnonzero(inside))
            if match is not None:
                self.uncovered[view] = match
            else:
                self.uncovered.pop(view, None)
            stats[f"{view}_visible"] = float(seen.sum())
            stats[f"{view}_uncovered"] = float(missed.sum())
        return stats

    def __call__(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Every image term at the positions ``x``.

        Args:
            x: ``(V, 3)`` float32 garment vertices (gradients flow through).

        Returns:
            ``{"mask", "coverage", "depth", "normal", "uv", "uv_map"}``: 0-dim tensors, means over the
            views and their points (module docstring).
        """
        zero = x.new_zeros(())
        terms = {key: zero for key in ("mask", "coverage", "depth", "normal", "uv", "uv_map")}
        outside = self.silhouette(x, reduce="sum") * CM
        terms["mask"] = (outside * outside).mean()
        normals = vertex_normals(x, self.faces_t)
        for view in self.views:
            image = self.images[view]
            pix, depth = self.camera.project(x, view)
            seen = self.visible[view]
            if len(seen):
                p = pix[seen]
                sampled = _sample(image, p.detach())  # (8, N)
                valid = sampled[0] > 0.999  # all four neighbouring pixels are garment pixels
                residual = (depth[seen] - sampled[1]) * CM
                facing = sampled[4] > _MIN_FACING if self.has_normals[view] else valid
                valid_depth = valid & facing & (residual.detach().abs() < _DEPTH_OUTLIER_CM)
                if valid_depth.any():
                    terms["depth"] = terms["depth"] + _robust(residual[valid_depth] ** 2, _DEPTH_SCALE_CM).mean() / len(self.views)
                if self.has_normals[view] and valid.any():
                    n = self.camera.to_camera_normals(normals[seen], view)
                    n = n * torch.where(n[:, 2:].detach() < 0, -1.0, 1.0)  # the inside of the garment faces it
                    target = F.normalize(sampled[2:5].T, dim=-1)
                    cos = (n * target).sum(-1)
                    terms["normal"] = terms["normal"] + (1.0 - cos[valid]).mean() / len(self.views)
            matched = self.visible_uv[view]
            if len(matched):
                idx, panel = matched[:, 0], matched[:, 1]
                sampled = _sample(image[[0, 5, 6, 7]], pix[idx])  # gradient through the pixel position
                own = torch.as_tensor(self.vertex_uv)[panel, idx]
                sign = torch.where(panel == 0, 1.0, -1.0)
                valid = (sampled[0].detach() > 0.999) & (sampled[3].detach() * sign > 0.999)
                if valid.any():
                    diff = (sampled[1:3].T - own)[valid] * self.fabric_cm
                    terms["uv"] = terms["uv"] + _robust((diff * diff).sum(-1), _UV_SCALE_CM).mean() / len(self.views)
            if view in self.uncovered:
                centres, nearest = self.uncovered[view]
                terms["coverage"] = terms["coverage"] + coverage_gap(self.camera, pix, depth, centres, nearest) / len(self.views)
        if len(self.uv_targets):
            points = (self.uv_weights[..., None] * x[self.uv_vertices_t]).sum(1)
            terms["uv_map"] = ((points - self.uv_targets) * CM).pow(2).sum(-1).mean()
        return terms
