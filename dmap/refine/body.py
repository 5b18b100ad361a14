"""The body refinement (paper Sec. 4.3.4, Eq. bodyrefine): anny pose, shape and translation.

:func:`refine_body` minimises ``lambda_m L_mask + lambda_o L_order + lambda_j L_joint + lambda_beta
||beta||^2`` (plus a pose prior) over the anny parameters of the body estimate, before the garment
refiner uses the body. Like the garment refiner's image terms (:mod:`dmap.refine.losses`) every term
is evaluated at the body's vertices projected into the views (front and mirrored back, those of
``partial_uv.views``), with bilinear samples of the observed images; there is no rasteriser. The
body is re-rendered with the ray caster (:func:`render_body`) every ``visibility_every`` iterations,
for which of its vertices another part of it hides and which pixels it covers, and once at the end
for the S and D^b the refined estimate carries.

Terms (:class:`dmap.refine.settings.BodyLossWeights` has their weights):

- ``mask``: the observations carry garment masks, not a person mask: the body lies inside the
  clothed silhouette where the garment covers it. Every vertex of a *clothed* part (at least
  ``clothed_fraction`` of its pixels in the estimate's S_F, S_B are garment pixels) that the body
  itself does not hide is pulled back inside the garment masks (``SilhouetteDistance``), squared;
- ``coverage``: a garment pixel whose front and back garment surfaces (D_F^g, D_B^g) lie more than
  ``min_thickness`` apart wraps the body; when the current body does not cover it, it pulls the
  nearest projected body vertex (the soft silhouette's other half);
- ``order``: Eq. (lorder) on vertices: at a garment pixel the garment is the first surface, so every
  body vertex projecting there (hidden or not) must lie behind it: ``ReLU(D^g - d + delta)``, front
  and mirrored back;
- ``joints``: the body's COCO keypoints (anny's regressor, ``dmap.body``) projected into the front
  view against the observed 2D keypoints (``BodyEstimate.keypoints2d``). Without observed keypoints
  the estimate's own, projected, are used, so the term only holds the pose where it was (a keypoint
  estimator, issue 21, supplies them for photos; the oracle body estimator passes the sample's);
- ``shape``, ``pose``: ``||beta - beta_0||^2`` over the six phenotype values and ``||theta -
  theta_0||^2`` over every posed bone but the root, against the estimate.

The parameters are the anny pose (``(17, 3)`` rotation vectors in world axes, the root included),
the shape (clamped to [0, 1]) and a translation; the estimate's placement in the world (its yaw and
translation, ``dmap.geometry.frames.body_frame``) is kept, so the refined estimate is again anny of
its ``params`` placed rigidly, as every consumer of ``params`` expects.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch

from dmap.errors import InputError, NumericalError
from dmap.refine.losses import CM, _sample, coverage_gap, match_nearest
from dmap.refine.settings import BodyRefineSettings
from dmap.types import BodyEstimate, Observations

__all__ = ["AnnyBody", "BodyRefinement", "render_body", "perturb_body", "body_errors", "refine_body", "TERMS"]

TERMS = ("mask", "coverage", "order", "joints", "shape", "pose")

_MIN_PART_PIXELS = 5
"""A body part with fewer pixels than this in S_F and S_B together is never taken as clothed."""


def render_body(camera: Any, vertices: np.ndarray, faces: np.ndarray, part_ids: np.ndarray,
                views: tuple[str, ...] = ("front", "back")) -> dict[str, np.ndarray]:
    """The body alone, rendered by the ray caster: part segmentation S and depth D^b per view.

    As ``dmap.render.observations.render_observations`` renders a sample's body: a pixel takes the
    part of the hit face's corner nearest the hit.

    Args:
        camera: the image's camera.
        vertices: ``(V, 3)`` body vertices (world, metres); ``faces`` ``(F, 3)``; ``part_ids`` ``(V,)``.
        views: the views to render.

    Returns:
        ``{"parts_<view>": (H, W) int64, "depth_<view>": (H, W) float32}``, 0 where there is no body.
    """
    from dmap.render.raycast import RayCaster

    h, w = camera.image_shape
    faces = np.asarray(faces, np.int64)
    parts = np.asarray(part_ids, np.int64)
    caster = RayCaster(np.asarray(vertices, np.float64), faces)
    out: dict[str, np.ndarray] = {}
    for view in views:
        origins, directions = camera.pixel_rays(view)
        hits = caster.cast(origins, directions)
        depth = np.zeros(h * w)
        depth[hits.hit] = camera.depth_of(hits.points(origins, directions)[hits.hit], view)
        corner = np.argmax(hits.barycentric, axis=1)
        face = np.where(hits.hit, hits.face, 0)
        out[f"parts_{view}"] = np.where(hits.hit, parts[faces[face, corner]], 0).reshape(h, w).astype(np.int64)
        out[f"depth_{view}"] = depth.reshape(h, w).astype(np.float32)
    return out


class AnnyBody:
    """anny as a differentiable function of pose, shape and translation, placed like an estimate.

    Args:
        body: an anny body estimate (``params`` with ``shape``, ``pose`` and optionally
            ``resolution``) whose vertices are the anny body of its parameters, rotated about y and
            translated (``dmap.geometry.frames.body_frame``).

    Raises:
        InputError: no anny parameters, or the vertices are not the body they build.
    """

    def __init__(self, body: BodyEstimate) -> None:
        from dmap.body import A2W, BodyModel, BodyShape
        from dmap.geometry.frames import body_frame

        params = body.params or {}
        if body.model != "anny" or "shape" not in params or "pose" not in params:
            raise InputError(f"body_refiner=anny_fit refines an anny body estimate with 'shape' and 'pose' "
                             f"parameters, got model {body.model!r} with {sorted(params)}; use body_refiner=none")
        self.resolution = str(np.asarray(params.get("resolution", "full")))
        self.model = BodyModel(self.resolution)
        frame = body_frame(body)
        if frame.residual > 1e-3:
            raise InputError(f"body_refiner: the body estimate's vertices are {frame.residual * CM:.2g} cm from the "
                             f"anny body of its parameters placed rigidly; it cannot be refined through them")
        self.rotation = torch.as_tensor(frame.rotation, dtype=torch.float64)
        self.translation = torch.as_tensor(frame.translation, dtype=torch.float64)
        self.shape0 = torch.as_tensor(np.asarray(params["shape"], np.float64).reshape(-1))
        self.pose0 = torch.as_tensor(np.asarray(params["pose"], np.float64).reshape(-1, 3))
        # the floor offset of the starting shape stays fixed while the shape moves: the translation
        # absorbs the difference, and :meth:`estimate` writes it back into the placement
        self.floor = float(self.model.floor_offset(BodyShape.from_array(self.shape0.numpy())))
        self.a2w = torch.as_tensor(A2W, dtype=torch.float64)
        self.bones = torch.as_tensor(self.model._pose_bone_index)
        weights, _ = self.model._keypoint_regressor
        self.keypoint_weights = torch.as_tensor(np.asarray(weights, np.float64))
        self.faces = np.asarray(body.faces, np.int64)
        self.part_ids = np.asarray(body.part_ids, np.int64)

    def __call__(self, shape: torch.Tensor, pose: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
        """World vertices ``(V, 3)`` float64 of the body (gradients flow to all three).

        Args:
            shape: ``(6,)`` phenotype values in [0, 1] (``dmap.body.SHAPE_NAMES`` order).
            pose: ``(17, 3)`` rotation vectors in world axes (``dmap.body.POSE_BONES``).
            translation: ``(3,)`` metres added to the estimate's placement.
        """
        import roma

        from dmap.body import SHAPE_NAMES

        anny = self.model.anny
        matrices = torch.eye(4, dtype=anny.dtype).repeat(1, len(self.model.bone_labels), 1, 1)
        matrices[0, self.bones, :3, :3] = roma.rotvec_to_rotmat(pose.to(anny.dtype) @ self.a2w)
        out = anny(pose_parameters=matrices,
                   phenotype_kwargs={name: shape[i:i + 1].to(anny.dtype) for i, name in enumerate(SHAPE_NAMES)})
        local = out["vertices"][0] @ self.a2w.T + torch.tensor([0.0, self.floor, 0.0], dtype=torch.float64)
        return local @ self.rotation.T + self.translation + translation

    def keypoints(self, vertices: torch.Tensor) -> torch.Tensor:
        """``(K, 3)`` COCO keypoints of ``vertices`` (anny's regressor, as ``dmap.body.Body.keypoints``)."""
        return self.keypoint_weights.to(vertices) @ vertices

    def estimate(self, like: BodyEstimate, shape: np.ndarray, pose: np.ndarray, vertices: np.ndarray,
                 camera: Any) -> BodyEstimate:
        """The body estimate of new parameters and their ``vertices``, with S and D^b rendered anew.

        Everything else (keypoints2d: the observed 2D keypoints; the camera; other params) is kept.
        """
        rendered = render_body(camera, vertices, self.faces, self.part_ids)
        params = dict(like.params)
        params["shape"] = np.asarray(shape, np.float64).copy()
        params["pose"] = np.asarray(pose, np.float64).copy()
        return replace(like, params=params, vertices=np.asarray(vertices, np.float32),
                       part_seg_front=rendered["parts_front"], part_seg_back=rendered["parts_back"],
                       depth_front=rendered["depth_front"], depth_back=rendered["depth_back"])

    def build(self, like: BodyEstimate, shape: np.ndarray, pose: np.ndarray, translation: np.ndarray,
              camera: Any) -> BodyEstimate:
        """:meth:`estimate` of parameters (no gradients): the body these parameters build."""
        with torch.no_grad():
            vertices = self(torch.as_tensor(shape, dtype=torch.float64), torch.as_tensor(pose, dtype=torch.float64),
                            torch.as_tensor(translation, dtype=torch.float64)).numpy()
        return self.estimate(like, shape, pose, vertices, camera)


def perturb_body(body: BodyEstimate, rng: np.random.Generator | int = 0, shape_std: float = 0.05,
                 pose_std: float = 0.1, translation_std: float = 0.02, camera: Any = None) -> BodyEstimate:
    """A wrong body estimate: Gaussian noise on its anny shape, pose and translation, re-rendered.

    For tests and measurements of the body refiner: the observed 2D keypoints (``keypoints2d``) are
    kept, as a keypoint estimator's would not move with the body estimate.

    Args:
        body: an anny body estimate (:class:`AnnyBody`).
        rng: a generator or its seed.
        shape_std: standard deviation of each phenotype value (clamped to [0, 1] after).
        pose_std: radians, of every component of every bone's rotation vector (the root's at a
            quarter of it).
        translation_std: metres, of each component of the translation.
        camera: the camera of the renders (default: the estimate's).

    Returns:
        The perturbed :class:`BodyEstimate`.
    """
    rng = np.random.default_rng(rng)
    camera = camera or body.camera
    if camera is None:
        raise InputError("perturb_body needs a camera to render the perturbed body")
    anny = AnnyBody(body)
    shape = np.clip(anny.shape0.numpy() + rng.normal(0.0, shape_std, 6), 0.0, 1.0)
    noise = rng.normal(0.0, pose_std, anny.pose0.shape)
    noise[0] *= 0.25
    return anny.build(body, shape, anny.pose0.numpy() + noise, rng.normal(0.0, translation_std, 3), camera)


def body_errors(body: BodyEstimate, reference: BodyEstimate) -> dict[str, float]:
    """How far a body estimate is from another of the same topology (e.g. the true body).

    Returns:
        ``{"vertex_cm": mean vertex distance, "keypoint_cm": mean 3D COCO keypoint distance}``.
    """
    a, b = np.asarray(body.vertices, np.float64), np.asarray(reference.vertices, np.float64)
    if a.shape != b.shape:
        raise InputError(f"body_errors: the bodies have {len(a)} and {len(b)} vertices")
    from dmap.body import BodyModel

    resolution = str(np.asarray(reference.params.get("resolution", "full")))
    weights = np.asarray(BodyModel(resolution)._keypoint_regressor[0], np.float64)
    return {"vertex_cm": float(np.linalg.norm(a - b, axis=1).mean() * CM),
            "keypoint_cm": float(np.linalg.norm(weights @ a - weights @ b, axis=1).mean() * CM)}


@dataclass(frozen=True)
class BodyRefinement:
    """What :func:`refine_body` returns.

    Attributes:
        body: the refined body estimate (S and D^b rendered anew).
        diagnostics: ``timings`` (seconds), ``losses`` (every term at the start and the end),
            ``history`` (the objective per iteration), ``clothed_parts`` (the parts the mask term
            keeps inside the garment), ``wrapped_pixels`` (the coverage term's pixels),
            ``keypoints`` (``"observed"`` or ``"own"``) and ``kept_iteration``: the body returned is
            the one of the lowest objective seen (the last iteration's, ``iterations``, unless the
            objective rose; the terms are recomputed against the current body every
            ``visibility_every`` iterations, so Adam can climb, and a start that was already right,
            such as a ground-truth body, must not be lost).
    """

    body: BodyEstimate
    diagnostics: dict[str, Any] = field(default_factory=dict)


class _Objective:
    """Eq. (bodyrefine) as one callable of the body's vertices and parameters."""

    def __init__(self, observations: Observations, anny: AnnyBody, settings: BodyRefineSettings) -> None:
        from dmap.body import PART_NAMES

        body = observations.body
        camera = observations.camera
        if camera is None:
            raise InputError("body_refiner needs a camera (the body estimate's or the input's) to project the body")
        self.camera, self.anny, self.settings = camera, anny, settings
        self.views = tuple(observations.silhouettes)
        self.silhouettes = observations.silhouettes
        m = observations.mapping
        self.images = {view: torch.as_tensor(np.stack([getattr(m, f"mask_{view}").astype(np.float32),
                                                       getattr(m, f"depth_{view}").astype(np.float32)]))
                       for view in self.views}

        # clothed parts: most of their pixels in the estimate's S are garment pixels
        covered = np.zeros(len(PART_NAMES) + 1)
        total = np.zeros(len(PART_NAMES) + 1)
        for view in self.views:
            seg = np.asarray(getattr(body, f"part_seg_{view}"))
            total += np.bincount(seg.ravel(), minlength=len(total))[:len(total)]
            covered += np.bincount(seg[self.silhouettes[view]].ravel(), minlength=len(total))[:len(total)]
        fraction = covered / np.maximum(total, 1)
        clothed = np.flatnonzero((fraction >= settings.clothed_fraction) & (total >= _MIN_PART_PIXELS))
        clothed = clothed[clothed > 0]
        self.clothed_parts = [PART_NAMES[k - 1] for k in clothed]
        self.clothed = torch.as_tensor(np.flatnonzero(np.isin(anny.part_ids, clothed)))

        # wrapped pixels: the garment's front and back surfaces there are min_thickness apart
        self.wrapped = np.zeros(camera.image_shape, bool)
        if {"front", "back"} <= set(self.views):
            both = m.mask_front & m.mask_back
            rows, cols = np.nonzero(both)
            centres = np.stack([cols + 0.5, rows + 0.5], 1).astype(np.float64)
            front = np.asarray(camera.unproject(centres, m.depth_front[rows, cols].astype(np.float64), "front"))
            back = np.asarray(camera.unproject(centres, m.depth_back[rows, cols].astype(np.float64), "back"))
            self.wrapped[rows, cols] = np.linalg.norm(front - back, axis=1) >= settings.min_thickness

        # the observed 2D keypoints, else the estimate's own
        h, w = camera.image_shape
        if body.keypoints2d is not None:
            kp = np.asarray(body.keypoints2d, np.float64)
            self.keypoint_source = "observed"
        else:
            with torch.no_grad():
                own = anny.keypoints(torch.as_tensor(np.asarray(body.vertices, np.float64)))
            pix, _ = camera.project(own.numpy(), "front")
            pix = np.asarray(pix)
            inside = (pix[:, 0] >= 0) & (pix[:, 0] < w) & (pix[:, 1] >= 0) & (pix[:, 1] < h)
            kp = np.concatenate([pix, inside[:, None]], 1)
            self.keypoint_source = "own"
        if len(kp) != len(anny.keypoint_weights):
            raise InputError(f"body_refiner: the body estimate has {len(kp)} 2D keypoints but the body model "
                             f"regresses {len(anny.keypoint_weights)} (COCO)")
        self.keypoints = torch.as_tensor(kp[:, :2], dtype=torch.float32)
        self.keypoint_seen = torch.as_tensor(kp[:, 2] > 0.5)
        self.silhouette: Any = None
        self.uncovered: tuple[torch.Tensor, torch.Tensor] | None = None

    def update(self, vertices: np.ndarray) -> dict[str, float]:
        """Render the body at ``vertices``: which vertices it hides itself, which wrapped pixels it misses."""
        from dmap.geometry.silhouette import SilhouetteDistance

        rendered = render_body(self.camera, vertices, self.anny.faces, self.anny.part_ids, self.views)
        occluders = {view: rendered[f"depth_{view}"] for view in self.views}
        self.silhouette = SilhouetteDistance(self.camera, self.silhouettes, occluders, self.settings.hidden_tolerance)
        view = self.views[0]
        missed = self.wrapped & (rendered[f"depth_{view}"] <= 0)
        rows, cols = np.nonzero(missed)
        pix, _ = self.camera.project(np.asarray(vertices, np.float64), view)
        self.uncovered = match_nearest(np.stack([cols + 0.5, rows + 0.5], 1), np.asarray(pix), np.arange(len(vertices)))
        return {"uncovered": float(len(rows))}

    def __call__(self, x: torch.Tensor, shape: torch.Tensor, pose: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        w, s = self.settings.weights, self.settings
        zero = x.new_zeros(())
        terms = {key: zero for key in TERMS}
        if w.mask > 0 and len(self.clothed):
            outside = self.silhouette(x[self.clothed], reduce="sum") * CM
            terms["mask"] = (outside * outside).mean()
        if w.coverage > 0 and self.uncovered is not None:
            pix, depth = self.camera.project(x, self.views[0])
            terms["coverage"] = coverage_gap(self.camera, pix, depth, *self.uncovered)
        if w.order > 0:
            for view in self.views:
                pix, depth = self.camera.project(x, view)
                sampled = _sample(self.images[view], pix.detach())
                valid = sampled[0] > 0.999  # all four neighbouring pixels are garment pixels
                if valid.any():
                    ahead = torch.relu(sampled[1] - depth + s.order_margin) * CM
                    terms["order"] = terms["order"] + ahead[valid].mean() / len(self.views)
        if w.joints > 0 and self.keypoint_seen.any():
            pix, depth = self.camera.project(self.anny.keypoints(x), "front")
            gap = (pix - self.keypoints) * (self.camera.metres_per_pixel(depth) * CM)[:, None]
            terms["joints"] = (gap * gap).sum(-1)[self.keypoint_seen].mean()
        terms["shape"] = ((shape - self.anny.shape0) ** 2).sum().to(x)
        terms["pose"] = ((pose[1:] - self.anny.pose0[1:]) ** 2).sum().to(x)
        total = sum(getattr(w, key) * terms[key] for key in TERMS)
        return total, terms


def refine_body(observations: Observations, settings: BodyRefineSettings | None = None) -> BodyRefinement:
    """Refine the body estimate against the garment masks, the garment depths and the 2D keypoints.

    Args:
        observations: the observations (the body estimate to refine with its S, its camera and its
            observed 2D keypoints; the garment masks and depths D^g of the views in
            ``partial_uv.views``).
        settings: the refinement's settings (defaults: :class:`BodyRefineSettings`).

    Returns:
        :class:`BodyRefinement`: the refined estimate (new ``shape``, ``pose`` and vertices; S and
        D^b rendered anew; keypoints2d and camera kept) and its diagnostics.

    Raises:
        InputError: the body estimate is no anny estimate, or there is no camera.
        NumericalError: the optimisation diverged (``error.last_good`` holds the body of the last
            finite iteration).
    """
    from tqdm.auto import tqdm

    settings = settings or BodyRefineSettings()
    start = time.perf_counter()
    body = observations.body
    anny = AnnyBody(body)
    objective = _Objective(observations, anny, settings)
    camera = objective.camera
    delta_shape = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    pose = anny.pose0.clone().requires_grad_(True)
    translation = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    optimiser = torch.optim.Adam([{"params": [pose], "lr": settings.pose_lr},
                                  {"params": [delta_shape], "lr": settings.shape_lr},
                                  {"params": [translation], "lr": settings.translation_lr}])

    def current() -> tuple[torch.Tensor, torch.Tensor]:
        shape = (anny.shape0 + delta_shape).clamp(0.0, 1.0)
        return shape, anny(shape, pose, translation).float()

    def body_of(shape: np.ndarray, pose_now: np.ndarray, vertices: np.ndarray) -> BodyEstimate:
        return anny.estimate(body, shape, pose_now, vertices, camera)

    diagnostics: dict[str, Any] = {"timings": {}, "losses": {}, "history": [],
                                   "clothed_parts": objective.clothed_parts,
                                   "wrapped_pixels": int(objective.wrapped.sum()),
                                   "keypoints": objective.keypoint_source}
    good = (anny.shape0.numpy().copy(), anny.pose0.numpy().copy(), np.asarray(body.vertices, np.float32).copy())
    best: tuple = (float("inf"), -1, good, None)  # the lowest objective seen: value, iteration, good, translation
    bar = tqdm(range(settings.iterations), desc="body refiner", disable=not settings.progress, leave=False)
    for it in bar:
        if it % settings.visibility_every == 0:
            objective.update(good[2])
        optimiser.zero_grad()
        shape, x = current()
        total, terms = objective(x, shape, pose)
        value = float(total.detach())
        if it == 0:
            diagnostics["losses"]["start"] = {k: float(t.detach()) for k, t in terms.items()} | {"total": value}
        jump = float(np.abs(x.detach().numpy() - good[2]).max())
        if not np.isfinite(value) or not torch.isfinite(x).all() or jump > settings.max_step:
            bad = next((k for k, t in terms.items() if not torch.isfinite(t).all()), None)
            what = f"{bad} is {float(terms[bad].detach())}" if bad else \
                f"a vertex jumped {jump:.3g} m" if np.isfinite(jump) else "the vertices are not finite"
            error = NumericalError(f"body_refiner: the optimisation diverged at iteration {it} ({what}); lower "
                                   f"body_refiner.pose_lr, shape_lr or translation_lr (now {settings.pose_lr:g}, "
                                   f"{settings.shape_lr:g}, {settings.translation_lr:g})")
            error.last_good = body_of(*good)  # type: ignore[attr-defined]
            raise error
        good = (shape.detach().numpy().copy(), pose.detach().numpy().copy(), x.detach().numpy().copy())
        if value < best[0]:
            best = (value, it, good, translation.detach().numpy().copy())
        total.backward()
        optimiser.step()
        diagnostics["history"].append(value)
        if it % settings.visibility_every == 0:
            bar.set_postfix(loss=f"{value:.4g}")
    with torch.no_grad():
        shape, x = current()
        if settings.iterations == 0:
            objective.update(x.numpy())
        total, terms = objective(x, shape, pose)
    if not torch.isfinite(x).all() or not torch.isfinite(total):
        error = NumericalError("body_refiner: the optimisation diverged at its last step; lower "
                               f"body_refiner.pose_lr, shape_lr or translation_lr (now {settings.pose_lr:g}, "
                               f"{settings.shape_lr:g}, {settings.translation_lr:g})")
        error.last_good = body_of(*good)  # type: ignore[attr-defined]
        raise error
    diagnostics["losses"].setdefault("start", {k: float(t) for k, t in terms.items()} | {"total": float(total)})
    diagnostics["losses"]["end"] = {k: float(t) for k, t in terms.items()} | {"total": float(total)}
    kept, translation_out = (shape.numpy(), pose.detach().numpy(), x.numpy()), translation.detach().numpy()
    diagnostics["kept_iteration"] = settings.iterations
    if best[0] < float(total):  # Adam climbed: the objective moves as visibility is recomputed
        _, diagnostics["kept_iteration"], kept, translation_out = best
        diagnostics["losses"]["kept"] = {"total": best[0]}
    diagnostics["translation"] = translation_out.tolist()
    refined = body_of(*kept)
    diagnostics["timings"]["total"] = time.perf_counter() - start
    return BodyRefinement(refined, diagnostics)
