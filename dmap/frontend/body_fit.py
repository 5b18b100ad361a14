"""anny fitted to 2D keypoints and the person silhouette, seen by an orthographic camera (torch).

The photo's body estimate (paper Sec. 4.1 takes it from a human-mesh-recovery network; dmap fits
it). The fit works on a *canvas*: the photo reduced to ``fit_side`` pixels on its longer side, with
a border of half that on every side, so that parts of the person outside the photo (legs below a
portrait, the head above a framed skirt) have room; in the border the person mask continues the
photo's edge pixels (a person cut by the edge goes on beyond it), the garment mask is empty.

1. **Start**: anny's average adult (``dmap.body.BodyShape()``) in the A-pose. For every heading of
   ``yaw_steps`` around the vertical, the scale and shift that best map its head and torso
   keypoints onto the observed ones are solved in closed form (weighted least squares); the best
   heading, scale and shift give the camera (metres per pixel, centre) and the starting body.
2. **Fit**: Adam on the bone rotations (``dmap.body.POSE_BONES``: the root's tilt, and every other
   bone), the heading, the six phenotype values, the translation and a scale of the body about
   its hips (orthographic images fix the size only through the shape prior, so the scale is free
   and the camera absorbs it at the end). anny is the differentiable :class:`dmap.refine.body.AnnyBody`
   of the body refiner, its silhouette term :class:`dmap.geometry.silhouette.SilhouetteDistance`,
   its coverage term ``dmap.refine.losses.match_nearest`` / ``coverage_gap``, its renders
   :func:`dmap.refine.body.render_body`. Terms (:class:`~dmap.frontend.settings.KeypointFitWeights`):
   keypoints, silhouette (every vertex inside the person mask), coverage (person pixels outside
   the garment: skin, hair, other clothes, pull the nearest vertex), the pose prior towards the
   A-pose, the joint limits of the synthetic world (``dmap.synth.motion.JOINT_LIMITS``) and the
   shape prior.
3. **Result**: the body rebuilt by ``dmap.body.BodyModel`` at ``output_resolution`` from the fitted
   shape and pose (heading folded into the root), placed where the fit put it, and the camera of
   the canvas with the scale undone (:class:`BodyFit`); :func:`body_estimate` turns it into the
   framed image's ``BodyEstimate`` with S and D^b rendered.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from dmap.errors import InputError, NumericalError
from dmap.frontend.settings import KeypointFitSettings

__all__ = ["Canvas", "BodyFit", "fit_body", "body_estimate", "rigid_start", "HEAD_TORSO"]

HEAD_TORSO = ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
              "left_hip", "right_hip")
"""Keypoints of the starting alignment (their layout hardly depends on the pose)."""

CM = 100.0


@dataclass(frozen=True)
class Canvas:
    """The photo reduced and bordered for the fit: canvas pixel = ``factor * photo pixel + pad``.

    Attributes:
        factor: canvas pixels per photo pixel.
        pad: border in canvas pixels on every side.
        size: ``(H, W)`` of the canvas, border included.
        inner: ``(H, W)`` of the reduced photo inside it.
    """

    factor: float
    pad: int
    size: tuple[int, int]
    inner: tuple[int, int]

    @classmethod
    def of(cls, photo_size: tuple[int, int], fit_side: int) -> "Canvas":
        h, w = photo_size
        factor = fit_side / float(max(h, w))
        inner = (max(1, round(h * factor)), max(1, round(w * factor)))
        pad = int(round(0.5 * max(inner)))
        return cls(factor, pad, (inner[0] + 2 * pad, inner[1] + 2 * pad), inner)

    def from_photo(self) -> np.ndarray:
        """``(3, 3)`` photo pixel -> canvas pixel."""
        return np.array([[self.factor, 0.0, self.pad], [0.0, self.factor, self.pad], [0.0, 0.0, 1.0]])

    def inside(self) -> np.ndarray:
        """``(H, W)`` bool: the canvas pixels that show the photo (not the border)."""
        out = np.zeros(self.size, bool)
        out[self.pad:self.pad + self.inner[0], self.pad:self.pad + self.inner[1]] = True
        return out

    def mask(self, mask: np.ndarray | None, extend: bool) -> np.ndarray | None:
        """A photo mask on the canvas; ``extend``: continue its edge pixels into the border."""
        import cv2

        if mask is None:
            return None
        small = cv2.resize(np.asarray(mask, np.float32), (self.inner[1], self.inner[0]),
                           interpolation=cv2.INTER_AREA) >= 0.5
        p = self.pad
        return cv2.copyMakeBorder(small.astype(np.uint8), p, p, p, p,
                                  cv2.BORDER_REPLICATE if extend else cv2.BORDER_CONSTANT, value=0).astype(bool)


@dataclass(frozen=True)
class BodyFit:
    """What :func:`fit_body` returns.

    Attributes:
        shape: ``(6,)`` fitted phenotype values (``dmap.body.SHAPE_NAMES``).
        pose: ``(17, 3)`` fitted rotation vectors, world axes, the heading in the root.
        resolution: the anny mesh of ``vertices``.
        vertices: ``(V, 3)`` float32 the body in the camera's world (metres).
        faces: ``(F, 3)`` int64; ``part_ids``: ``(V,)`` int64.
        camera: the canvas's orthographic camera (``Canvas.size`` pixels) that sees ``vertices``
            where the fit put them.
        canvas: the :class:`Canvas`.
        diagnostics: ``timings`` (seconds), ``losses`` (every term at the start and the end),
            ``yaw_deg`` (starting heading), ``scale`` (body scale the camera absorbed),
            ``keypoints_used``, ``start_rms_px`` (keypoint misfit of the rigid start, canvas pixels).
        start: the starting body (A-pose, average shape, rigidly aligned) as a :class:`BodyFit`
            of its own, for comparisons (``None`` on the start itself).
    """

    shape: np.ndarray
    pose: np.ndarray
    resolution: str
    vertices: np.ndarray
    faces: np.ndarray
    part_ids: np.ndarray
    camera: Any
    canvas: Canvas
    diagnostics: dict[str, Any] = field(default_factory=dict)
    start: "BodyFit | None" = None


def _rotation_y(angle):
    import torch

    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    return torch.stack([torch.stack([c, zero, s]), torch.stack([zero, one, zero]), torch.stack([-s, zero, c])])


def rigid_start(model_keypoints: np.ndarray, observed: np.ndarray, yaw_steps: int) -> tuple[float, float, np.ndarray, float]:
    """The heading, scale and shift that best map 3D keypoints onto observed 2D ones (orthographic).

    For each heading ``psi`` (``yaw_steps`` of them) the weighted least squares of
    ``x = a X' + b_x, y = -a Y' + b_y`` over the points ``(X', Y', Z') = R_y(psi) K`` is solved in closed
    form; head and torso keypoints (:data:`HEAD_TORSO`) are used when at least three are known, else
    all known ones.

    Args:
        model_keypoints: ``(K, 3)`` keypoints of the starting body (world, metres).
        observed: ``(K, 3)`` ``[x, y, confidence]`` in canvas pixels.
        yaw_steps: headings tried.

    Returns:
        ``(heading radians, pixels per metre a, shift (2,), weighted RMS residual in pixels)``.
    """
    from dmap.frontend.keypoints import KEYPOINT_NAMES

    weight = np.minimum(observed[:, 2], 1.0)
    torso = np.isin(KEYPOINT_NAMES, HEAD_TORSO) & (weight > 0)
    use = torso if torso.sum() >= 3 else weight > 0
    k3, obs, w = model_keypoints[use], observed[use, :2], np.sqrt(weight[use])
    best = (np.inf, 0.0, 1.0, np.zeros(2))
    for psi in np.arange(yaw_steps) * (2 * np.pi / yaw_steps):
        c, s = np.cos(psi), np.sin(psi)
        x3, y3 = c * k3[:, 0] + s * k3[:, 2], k3[:, 1]
        n = len(x3)
        design = np.zeros((2 * n, 3))
        design[:n, 0], design[:n, 1] = x3, 1.0
        design[n:, 0], design[n:, 2] = -y3, 1.0
        target = np.concatenate([obs[:, 0], obs[:, 1]])
        ww = np.concatenate([w, w])
        sol = np.linalg.lstsq(design * ww[:, None], target * ww, rcond=None)[0]
        if sol[0] <= 0:
            continue
        rms = float(np.sqrt(np.sum((ww * (design @ sol - target)) ** 2) / max(np.sum(ww ** 2), 1e-12)))
        if rms < best[0]:
            best = (rms, float(psi), float(sol[0]), sol[1:].copy())
    if not np.isfinite(best[0]):
        raise InputError("the body fit found no scale that maps the body's keypoints onto the given ones; check "
                         "the keypoints (columns and rows in pixels, left and right as the person's own)")
    return best[1], best[2], best[3], best[0]


def fit_body(keypoints: np.ndarray, photo_size: tuple[int, int], person_mask: np.ndarray | None = None,
             garment_mask: np.ndarray | None = None, settings: KeypointFitSettings | None = None,
             min_keypoints: int = 4) -> BodyFit:
    """Fit anny's pose and shape to 2D keypoints and the person silhouette of a photo.

    Args:
        keypoints: ``(K, 3)`` ``[x, y, confidence]`` in the photo's pixels
            (``dmap.frontend.keypoints``; K = 23 or the 17 COCO body points).
        photo_size: ``(H, W)`` of the photo.
        person_mask: ``(H, W)`` bool, the whole person, or ``None`` (no silhouette terms).
        garment_mask: ``(H, W)`` bool; with the person mask it tells the coverage term where the
            body shows (``None``: no coverage term).
        settings: :class:`~dmap.frontend.settings.KeypointFitSettings`.
        min_keypoints: fewest known keypoints accepted.

    Returns:
        :class:`BodyFit`.

    Raises:
        InputError: too few keypoints, masks of the wrong size.
        NumericalError: the optimisation diverged.
    """
    import torch

    from dmap.body import BodyModel, BodyShape, POSE_BONES, rest_pose
    from dmap.frontend.keypoints import check_keypoints
    from dmap.geometry.camera import OrthographicCamera
    from dmap.geometry.silhouette import SilhouetteDistance
    from dmap.refine.body import AnnyBody, render_body
    from dmap.refine.losses import coverage_gap, match_nearest
    from dmap.synth.motion import JOINT_LIMITS
    from dmap.types import BodyEstimate

    settings = settings or KeypointFitSettings()
    w = settings.weights
    started = time.perf_counter()
    kp = check_keypoints(keypoints, "body fit")
    known = int((kp[:, 2] > 0).sum())
    if known < min_keypoints:
        raise InputError(f"the body fit has {known} keypoints with a positive confidence; it needs at least "
                         f"{min_keypoints} (is there a person in the photo? see docs/photo.md)")
    for name, m in (("person_mask", person_mask), ("garment_mask", garment_mask)):
        if m is not None and np.asarray(m).shape != tuple(photo_size):
            raise InputError(f"body fit: the {name} is {np.asarray(m).shape} but the photo is {tuple(photo_size)}")
    canvas = Canvas.of(photo_size, settings.fit_side)
    observed = kp.copy()
    observed[:, :2] = kp[:, :2] * canvas.factor + canvas.pad
    person = canvas.mask(person_mask, extend=True)
    garment = canvas.mask(garment_mask, extend=False)
    if person is not None and not person.any():
        person = None

    # 1. the rigid start
    resolution = str(settings.resolution)
    model = BodyModel(resolution)
    shape0 = BodyShape().to_array().astype(np.float64)
    rest = model.forward(BodyShape(), rest_pose())
    yaw0, a, shift, start_rms = rigid_start(rest.keypoints.astype(np.float64), observed, settings.yaw_steps)
    size_h, size_w = canvas.size
    pixel = 1.0 / a
    camera = OrthographicCamera(height=size_h, width=size_w, extent=pixel * size_w,
                                center=((size_w / 2.0 - shift[0]) * pixel, (shift[1] - size_h / 2.0) * pixel),
                                z_front=3.0, z_back=-3.0)
    empty = np.zeros((1, 1))
    like = BodyEstimate("anny", {"resolution": np.asarray(resolution), "shape": shape0, "pose": np.zeros((17, 3))},
                        rest.vertices, rest.faces, rest.part_ids, empty.astype(np.int64), empty.astype(np.int64),
                        empty.astype(np.float32), empty.astype(np.float32))
    anny = AnnyBody(like)
    weight = torch.as_tensor(np.minimum(observed[:, 2], 1.0))
    target = torch.as_tensor(observed[:, :2])
    silhouette = SilhouetteDistance(camera, {"front": person}) if person is not None and w.silhouette > 0 else None
    skin = None
    if person is not None and garment is not None and w.coverage > 0:  # the photo's own pixels only
        skin = person & ~garment & canvas.inside()
    limits = torch.as_tensor([JOINT_LIMITS[b] for b in POSE_BONES], dtype=torch.float64)
    mean_shape = torch.as_tensor(shape0)

    # 2. the fit
    yaw = torch.tensor(yaw0, dtype=torch.float64, requires_grad=True)
    pose = torch.zeros((len(POSE_BONES), 3), dtype=torch.float64, requires_grad=True)  # row 0: the root's tilt
    delta_shape = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    translation = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    log_scale = torch.zeros((), dtype=torch.float64, requires_grad=True)
    optimiser = torch.optim.Adam([{"params": [pose, yaw], "lr": settings.pose_lr},
                                  {"params": [delta_shape], "lr": settings.shape_lr},
                                  {"params": [translation], "lr": settings.translation_lr},
                                  {"params": [log_scale], "lr": settings.scale_lr}])
    with torch.no_grad():
        pivot = anny.keypoints(_placed(anny, mean_shape, pose, yaw, translation))
        from dmap.frontend.keypoints import KEYPOINT_NAMES

        hips = [KEYPOINT_NAMES.index("left_hip"), KEYPOINT_NAMES.index("right_hip")]
        pivot = pivot[hips].mean(0)

    no_root_yaw = torch.ones_like(pose)
    no_root_yaw[0, 1] = 0.0  # the heading is ``yaw``: the root's own rotation only tilts

    def current() -> tuple[torch.Tensor, torch.Tensor]:
        shape = (mean_shape + delta_shape).clamp(0.0, 1.0)
        v = _placed(anny, shape, pose * no_root_yaw, yaw, translation)
        return shape, pivot + torch.exp(log_scale) * (v - pivot)

    covered: tuple | None = None

    def objective(x: torch.Tensor, shape: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        zero = x.new_zeros(())
        terms = {}
        pix, _ = camera.project(anny.keypoints(x), "front")
        gap = ((pix - target) * (pixel * CM)) ** 2
        terms["keypoints"] = (gap.sum(-1) * weight).sum() / weight.sum()
        if silhouette is not None:  # vertices beyond the canvas are unseen: no constraint
            vpix, _ = camera.project(x, "front")
            seen = ((vpix >= 0) & (vpix <= vpix.new_tensor([size_w, size_h]))).all(-1)
            terms["silhouette"] = (silhouette(x[seen]) * CM).pow(2).sum() / max(int(seen.sum()), 1)
        else:
            terms["silhouette"] = zero
        if covered is not None:
            vpix, vdepth = camera.project(x, "front")
            terms["coverage"] = coverage_gap(camera, vpix, vdepth, *covered)
        else:
            terms["coverage"] = zero
        theta = pose * no_root_yaw
        terms["pose"] = (theta ** 2).sum()
        angles = torch.sqrt((theta ** 2).sum(-1) + 1e-12)
        terms["joint_limits"] = (torch.relu(angles - limits)[1:] ** 2).sum()
        terms["shape"] = ((shape - mean_shape) ** 2).sum()
        total = sum(getattr(w, key) * value for key, value in terms.items())
        return total, terms

    diagnostics: dict[str, Any] = {"yaw_deg": float(np.degrees(yaw0)), "keypoints_used": known,
                                   "start_rms_px": start_rms, "losses": {}, "timings": {}}
    with torch.no_grad():
        start_shape, start_x = current()
    last = start_x.numpy().copy()
    for it in range(settings.iterations):
        if skin is not None and it % settings.visibility_every == 0:
            covered = _uncovered(camera, last, anny, skin, render_body, match_nearest)
        optimiser.zero_grad()
        shape, x = current()
        total, terms = objective(x, shape)
        if it == 0:
            diagnostics["losses"]["start"] = {k: float(t.detach()) for k, t in terms.items()} | \
                {"total": float(total.detach())}
        now = x.detach().numpy()
        jump = float(np.abs(now - last).max())
        if not np.isfinite(float(total.detach())) or not np.isfinite(now).all() or jump > settings.max_step:
            raise NumericalError(f"body fit: the optimisation diverged at iteration {it}; lower "
                                 f"body_estimator.fit.pose_lr or translation_lr (now {settings.pose_lr:g}, "
                                 f"{settings.translation_lr:g})")
        last = now.copy()
        total.backward()
        optimiser.step()
    with torch.no_grad():
        shape, x = current()
        total, terms = objective(x, shape)
    diagnostics["losses"]["end"] = {k: float(t) for k, t in terms.items()} | {"total": float(total)}
    diagnostics["scale"] = float(torch.exp(log_scale))
    diagnostics["timings"]["fit"] = time.perf_counter() - started

    # 3. the body at the output resolution, and the camera with the scale undone
    out = str(settings.output_resolution)
    k = float(torch.exp(log_scale))
    fitted_camera = _unscaled(camera, pivot.numpy(), k)
    result = _rebuild(out, shape.numpy(), (pose * no_root_yaw).detach().numpy(), float(yaw.detach()),
                      (x.numpy() - pivot.numpy()) / k + pivot.numpy(), anny, fitted_camera, canvas, diagnostics)
    start = _rebuild(out, start_shape.numpy(), np.zeros((len(POSE_BONES), 3)), yaw0, start_x.numpy(), anny,
                     camera, canvas, {})
    diagnostics["timings"]["total"] = time.perf_counter() - started
    return replace(result, start=start)


def _placed(anny: Any, shape: Any, pose: Any, yaw: Any, translation: Any) -> Any:
    """anny's world vertices (float64), turned by the heading about the vertical and shifted in x, y."""
    import torch

    v = anny(shape, pose, torch.zeros(3, dtype=torch.float64))
    t = torch.cat([translation, translation.new_zeros(1)])
    return v @ _rotation_y(yaw).T + t


def _uncovered(camera: Any, vertices: np.ndarray, anny: Any, skin: np.ndarray, render_body: Any,
               match_nearest: Any) -> tuple | None:
    """The coverage term's pairs: person pixels outside the garment that the body misses, and the
    nearest projected vertex of each."""
    rendered = render_body(camera, vertices, anny.faces, anny.part_ids, ("front",))
    missed = skin & (rendered["depth_front"] <= 0)
    rows, cols = np.nonzero(missed)
    pix, _ = camera.project(np.asarray(vertices, np.float64), "front")
    return match_nearest(np.stack([cols + 0.5, rows + 0.5], 1), np.asarray(pix), np.arange(len(vertices)))


def _unscaled(camera: Any, pivot: np.ndarray, k: float) -> Any:
    """The camera that sees the unscaled body where ``camera`` sees it scaled by ``k`` about ``pivot``."""
    from dmap.geometry.camera import OrthographicCamera

    centre = pivot[:2] - (pivot[:2] - np.asarray(camera.center)) / k
    return OrthographicCamera(height=camera.height, width=camera.width, extent=camera.extent / k,
                              center=(float(centre[0]), float(centre[1])), z_front=camera.z_front,
                              z_back=camera.z_back)


def _rebuild(resolution: str, shape: np.ndarray, pose: np.ndarray, yaw: float, fitted: np.ndarray, anny: Any,
             camera: Any, canvas: Canvas, diagnostics: dict) -> BodyFit:
    """The fitted body rebuilt by ``BodyModel`` at ``resolution``, the heading folded into the root, and
    placed where the fit's vertices ``fitted`` are (their keypoints' mean)."""
    from scipy.spatial.transform import Rotation

    from dmap.body import BodyModel, BodyShape
    from dmap.geometry.frames import rotation_y

    full_pose = np.asarray(pose, np.float64).copy()
    full_pose[0] = (Rotation.from_matrix(rotation_y(yaw)) * Rotation.from_rotvec(full_pose[0])).as_rotvec()
    body = BodyModel(resolution).forward(BodyShape.from_array(np.clip(shape, 0.0, 1.0)), full_pose.astype(np.float32))
    weights = anny.keypoint_weights.numpy()
    shift = (weights @ np.asarray(fitted, np.float64)).mean(0) - body.keypoints.astype(np.float64).mean(0)
    return BodyFit(shape=np.asarray(body.shape.to_array(), np.float64), pose=full_pose, resolution=resolution,
                   vertices=(body.vertices + shift).astype(np.float32), faces=body.faces, part_ids=body.part_ids,
                   camera=camera, canvas=canvas, diagnostics=diagnostics)


def body_estimate(fit: BodyFit, to_photo: np.ndarray, size: tuple[int, int], keypoints: np.ndarray | None = None,
                  z_pad: float = 1.0) -> Any:
    """The ``BodyEstimate`` of a fit for an image whose pixels map onto the photo's by ``to_photo``.

    Args:
        fit: the :class:`BodyFit`.
        to_photo: ``(3, 3)`` image pixel -> photo pixel (``Framing.to_source`` for the framed image;
            the identity for the photo itself).
        size: ``(H, W)`` of that image (a square ``to_photo`` keeps pixels square).
        keypoints: ``(K, 3)`` observed keypoints in the photo's pixels, carried into the estimate
            (in the image's pixels) for the body refiner; ``None`` leaves them out.
        z_pad: metres between the body and the camera planes.

    Returns:
        ``dmap.types.BodyEstimate`` (anny; ``params``: resolution, shape, pose) with S_F, S_B,
        D_F^b, D_B^b rendered by the image's orthographic camera, which it carries.
    """
    from dmap.frontend.framing import to_framed_pixels
    from dmap.geometry.camera import OrthographicCamera
    from dmap.refine.body import render_body
    from dmap.types import BodyEstimate

    h, w = size
    to_canvas = fit.canvas.from_photo() @ np.asarray(to_photo, np.float64)
    a, x0, y0 = to_canvas[0, 0], to_canvas[0, 2], to_canvas[1, 2]
    if abs(to_canvas[1, 1] - a) > 1e-9 * abs(a) or abs(to_canvas[0, 1]) + abs(to_canvas[1, 0]) > 0:
        raise InputError("body_estimate: the image's pixels must map onto the photo's by a scale and a shift")
    s = fit.camera.pixel_size
    centre = (fit.camera.center[0] + (a * w / 2.0 + x0 - fit.camera.width / 2.0) * s,
              fit.camera.center[1] - (a * h / 2.0 + y0 - fit.camera.height / 2.0) * s)
    z = np.asarray(fit.vertices)[:, 2]
    camera = OrthographicCamera(height=h, width=w, extent=s * a * w, center=centre,
                                z_front=float(z.max() + z_pad), z_back=float(z.min() - z_pad))
    rendered = render_body(camera, fit.vertices, fit.faces, fit.part_ids)
    kp = None
    if keypoints is not None:
        kp = to_framed_pixels(np.asarray(keypoints, np.float64), np.asarray(to_photo, np.float64))
        kp[:, 2] = np.minimum(kp[:, 2], 1.0)
    params = {"resolution": np.asarray(fit.resolution), "shape": np.asarray(fit.shape, np.float64),
              "pose": np.asarray(fit.pose, np.float64)}
    return BodyEstimate(model="anny", params=params, vertices=np.asarray(fit.vertices, np.float32),
                        faces=np.asarray(fit.faces, np.int64), part_ids=np.asarray(fit.part_ids, np.int64),
                        part_seg_front=rendered["parts_front"], part_seg_back=rendered["parts_back"],
                        depth_front=rendered["depth_front"], depth_back=rendered["depth_back"],
                        keypoints2d=None if kp is None else kp.astype(np.float32), camera=camera)
