"""How far 3D points lie outside the observed garment silhouettes (a free-space constraint).

The garment mask of a view says where the garment is *not*: a point of the garment that projects
outside the mask of any view would have been seen there. :class:`SilhouetteDistance` measures, for
world points, the image distance from their projection to the nearest garment pixel of each
view (0 inside the mask), converted to metres at the point's depth and summed over the views. It
is differentiable with respect to the points (torch), so the DISP guidance can push completed
cells that the observations cannot see directly (the sides of a garment, an occluded leg) back
inside the silhouettes (``dmap.diffusion.guidance.DISPGuidance``, ``garment_prior.guidance.silhouette_weight``).

The distance image is OpenCV's exact Euclidean distance transform (``cv2.distanceTransform``,
``DIST_L2``, ``DIST_MASK_PRECISE``) of the background, from pixel centre to the nearest garment
pixel centre, sampled bilinearly at the projected point (pixel centres at ``j + 0.5``) and lowered by half a
pixel, clamped at 0; a point projecting beyond the image border takes the value at the nearest
border point plus its distance to the image (the garment masks end at the border, so the space
beyond it is free too, and a garment hanging out of the frame is pulled back). A point
anywhere on a garment pixel's square, its border included, is inside (without that, bilinear
sampling would pull every point on the outermost garment pixels inwards by up to half a pixel).

A garment mask shows the garment where it is *visible*; behind the body a view says nothing. With
``occluders`` (the body's depth image per view, ``BodyEstimate.depth_front`` / ``depth_back``) a
point whose pixel shows the body and which lies more than ``hidden_tolerance`` behind the body's
surface there is hidden in that view, and the view's distance for it is 0. Without them a point
behind the body (the back hem behind the thighs seen from the front, the inside of a collar behind
the neck) counts as outside the front mask and is pulled towards it, although only the back view
can see it.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch

from dmap._checks import to_numpy

__all__ = ["SilhouetteDistance"]


class SilhouetteDistance:
    """Distance of world points outside the garment silhouettes of one or two views.

    Args:
        camera: the views' camera (:class:`dmap.geometry.camera.Camera`).
        silhouettes: ``{view: (H, W) bool garment mask}`` with view ``"front"`` or ``"back"``
            (the back mask as the back view sees it, mirrored). Views with an empty mask are
            left out (no constraint).
        occluders: optional ``{view: (H, W) float}`` depth along the view axis of what may hide
            the garment (the body rendered alone, 0 where there is none), same layout as the
            masks; a point more than ``hidden_tolerance`` metres behind it is hidden in that view.
        hidden_tolerance: metres behind the occluder's surface before a point counts as hidden.

    Raises:
        ValueError: a mask or occluder image has the wrong shape or is not finite, or no view has
            a garment pixel.
    """

    def __init__(self, camera: Any, silhouettes: Mapping[str, Any], occluders: Mapping[str, Any] | None = None,
                 hidden_tolerance: float = 0.005) -> None:
        import cv2

        self.camera = camera
        self.views: list[str] = []
        self.distance_images: dict[str, torch.Tensor] = {}
        self.occluder_depth: dict[str, torch.Tensor] = {}
        self.hidden_tolerance = float(hidden_tolerance)
        for view, depth in (occluders or {}).items():
            if view not in ("front", "back"):
                raise ValueError(f"SilhouetteDistance: occluder view {view!r} is not front or back")
            d = np.asarray(to_numpy(depth), dtype=np.float32)
            if d.shape != (camera.height, camera.width):
                raise ValueError(f"SilhouetteDistance: the {view} occluder depth is {d.shape} but the camera "
                                 f"renders {(camera.height, camera.width)}")
            if not np.isfinite(d).all():
                raise ValueError(f"SilhouetteDistance: the {view} occluder depth has NaN or inf")
            if (d > 0).any():
                self.occluder_depth[view] = torch.from_numpy(d)
        for view, mask in silhouettes.items():
            if view not in ("front", "back"):
                raise ValueError(f"SilhouetteDistance: view {view!r} is not front or back")
            m = np.asarray(to_numpy(mask)).astype(bool)
            if m.shape != (camera.height, camera.width):
                raise ValueError(f"SilhouetteDistance: the {view} mask is {m.shape} but the camera renders "
                                 f"{(camera.height, camera.width)}")
            if not m.any():
                continue
            # distance of every pixel to the nearest garment pixel (0 on the garment)
            dt = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            self.distance_images[view] = torch.from_numpy(dt.astype(np.float32))
            self.views.append(view)
        if not self.views:
            raise ValueError("SilhouetteDistance: every garment mask is empty")

    def __call__(self, points: torch.Tensor, reduce: str = "sum") -> torch.Tensor:
        """Distance outside the silhouettes, summed over the views (or their minimum).

        Args:
            points: ``(N, 3)`` world points (metres), a torch tensor (gradients flow through).
            reduce: ``"sum"`` over the views, or ``"min"``: the distance outside the view that is
                closest to seeing the point on the garment (0 when any view's mask covers it or,
                with occluders, any view's body hides it), or ``"max"``: the distance outside the
                view that sees the point furthest out (with occluders: out if any view that can
                see the point shows free space there).

        Returns:
            ``(N,)`` metres: for each view, the image distance from the point's projection to the
            garment pixels (module docstring) times the metres per pixel at its depth, reduced
            over the views.
        """
        if points.ndim != 2 or points.shape[-1] != 3:
            raise ValueError(f"SilhouetteDistance: points must be (N, 3), got {tuple(points.shape)}")
        if reduce not in ("sum", "min", "max"):
            raise ValueError(f"SilhouetteDistance: reduce must be 'sum', 'min' or 'max', got {reduce!r}")
        per_view = []
        for view in self.views:
            pix, depth = self.camera.project(points, view)
            img = self.distance_images[view].to(points)
            h, w = img.shape
            inside = torch.stack([pix[:, 0].clamp(0.0, float(w)), pix[:, 1].clamp(0.0, float(h))], -1)
            beyond = (pix - inside).norm(dim=-1)  # pixels outside the image, 0 within it
            grid = torch.stack([2.0 * inside[:, 0] / w - 1.0, 2.0 * inside[:, 1] / h - 1.0], -1)
            d = torch.nn.functional.grid_sample(img[None, None], grid[None, None], mode="bilinear",
                                                padding_mode="border", align_corners=False)[0, 0, 0]
            d = (d - 0.5).clamp_min(0.0) + beyond
            occ = self.occluder_depth.get(view)
            if occ is not None:  # hidden behind the body in this view: the view says nothing
                col = pix[:, 0].detach().floor().long()
                row = pix[:, 1].detach().floor().long()
                within = (col >= 0) & (col < w) & (row >= 0) & (row < h)
                occ_d = occ.to(points)[row.clamp(0, h - 1), col.clamp(0, w - 1)]
                hidden = within & (occ_d > 0) & (depth.detach() > occ_d + self.hidden_tolerance)
                d = torch.where(hidden, torch.zeros_like(d), d)
            per_view.append(d * self.camera.metres_per_pixel(depth))
        stacked = torch.stack(per_view)
        if reduce == "sum":
            return stacked.sum(0)
        return stacked.min(0).values if reduce == "min" else stacked.max(0).values
