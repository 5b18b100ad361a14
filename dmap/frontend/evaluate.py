"""The body fit measured on synthetic samples: the fitted body against the true one.

The fit is given what a photo would give it, taken from the sample's ground truth: the 2D
keypoints of the true body projected into the sample's image with Gaussian pixel noise
(``noise_px``), the person silhouette (the garment's visible pixels and the body's rendered alone)
and the garment mask. It is not given the camera: it frames its own, as on a photo. The error is
the mean distance between corresponding vertices of the fitted and the true body after both are
shifted so that their roots (the midpoint of the hips, anny's COCO regressor) coincide: an
orthographic image says nothing about the depth of the body, and the fitted camera places it
where it likes, so only the root-relative shape and pose are measured. The A-pose start of the fit
(average shape, rigidly aligned) is measured the same way (``rest_cm``).

With ``estimated=True`` nothing comes from the ground truth but the error's reference: the
keypoints (thresholded as the pipeline thresholds them), the garment mask and the person mask are
the photo network's on the sample's RGB render (``dmap.photo.keypoints.estimate_person``), as
``experiment=from_rgb`` gives them to the fit.

``python examples/photo.py body-fit`` prints the table of ``docs/photo.md``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from dmap.frontend.settings import KeypointFitSettings

__all__ = ["FitCase", "fit_case", "root_aligned_error_cm", "sample_keypoints", "measure_body_fit"]


def root_aligned_error_cm(vertices: np.ndarray, reference: np.ndarray, keypoint_weights: np.ndarray,
                          scaled: bool = False) -> float:
    """Mean vertex distance (cm) of two bodies of the same mesh after aligning their roots (hip midpoints).

    Args:
        vertices, reference: ``(V, 3)``.
        keypoint_weights: ``(K, V)`` COCO regressor of the mesh (``BodyModel._keypoint_regressor``).
        scaled: also scale ``vertices`` about their root by the least-squares factor onto
            ``reference`` (what is left when the body's size, which an orthographic image does not
            show, is taken out).
    """
    from dmap.frontend.keypoints import KEYPOINT_NAMES

    hips = [KEYPOINT_NAMES.index("left_hip"), KEYPOINT_NAMES.index("right_hip")]
    a, b = np.asarray(vertices, np.float64), np.asarray(reference, np.float64)
    ra = (keypoint_weights[hips] @ a).mean(0)
    rb = (keypoint_weights[hips] @ b).mean(0)
    a, b = a - ra, b - rb
    if scaled:
        a = a * (np.sum(a * b) / max(np.sum(a * a), 1e-12))
    return float(np.linalg.norm(a - b, axis=1).mean() * 100.0)


def sample_keypoints(sample: Any, noise_px: float, rng: np.random.Generator, in_frame_only: bool) -> np.ndarray:
    """``(K, 3)`` keypoints of a sample's true body in its image, with Gaussian noise.

    Args:
        in_frame_only: mark the keypoints outside the image unknown (what a keypoint model
            running on the image could see); otherwise all are known (a person marked on a
            photo that shows all of them).
    """
    kp = np.asarray(sample.renders["keypoints2d"], np.float64).copy()
    kp[:, :2] += rng.normal(0.0, noise_px, (len(kp), 2))
    kp[:, 2] = kp[:, 2] if in_frame_only else 1.0
    return kp


@dataclass(frozen=True)
class FitCase:
    """One sample's result: ``category``, ``index``, ``fit_cm`` (root-aligned vertex error of the fit),
    ``rest_cm`` (of the A-pose start), ``fit_scaled_cm`` and ``rest_scaled_cm`` (the same with the
    size taken out), ``seconds`` and ``keypoints`` (how many were known)."""

    category: str
    index: int
    fit_cm: float
    rest_cm: float
    fit_scaled_cm: float
    rest_scaled_cm: float
    seconds: float
    keypoints: int


def fit_case(sample: Any, settings: KeypointFitSettings | None = None, noise_px: float = 1.0, seed: int = 0,
             in_frame_only: bool = False, silhouette: bool = True, estimated: bool = False,
             min_keypoints: int = 4) -> FitCase:
    """Fit one sample's body from its keypoints and silhouettes and measure it (module docstring).

    Raises:
        InputError: fewer than ``min_keypoints`` keypoints (only with ``estimated``).
    """
    from dataclasses import replace

    from dmap.body import BodyModel
    from dmap.frontend.body_fit import fit_body

    resolution = str(sample.body_params["resolution"])
    settings = replace(settings or KeypointFitSettings(), output_resolution=resolution)
    r = sample.renders
    if estimated:
        from dmap.photo.keypoints import estimate_keypoints, estimate_person

        rgb = np.asarray(r["rgb"], np.float32)
        seen = estimate_person(rgb)
        garment, person = seen.garment_mask, seen.person_mask | seen.garment_mask
        kp = estimate_keypoints(rgb).astype(np.float64)  # thresholded; the network's pass is reused
    else:
        garment = r["garment_mask_front"]
        person = garment | (r["body_parts_front"] > 0)
        kp = sample_keypoints(sample, noise_px, np.random.default_rng([seed, sample.index]), in_frame_only)
    t0 = time.perf_counter()
    fit = fit_body(kp, garment.shape, person if silhouette else None, garment if silhouette else None, settings,
                   min_keypoints)
    seconds = time.perf_counter() - t0
    weights = np.asarray(BodyModel(resolution)._keypoint_regressor[0], np.float64)
    truth = np.asarray(sample.body_vertices, np.float64)
    errors = [root_aligned_error_cm(body.vertices, truth, weights, scaled)
              for scaled in (False, True) for body in (fit, fit.start)]
    return FitCase(sample.category, int(sample.index), errors[0], errors[1], errors[2], errors[3], seconds,
                   int((kp[:, 2] > 0).sum()))


def measure_body_fit(samples: Iterable[Any], settings: KeypointFitSettings | None = None, noise_px: float = 1.0,
                     in_frame_only: bool = False, silhouette: bool = True, log: Any = None,
                     estimated: bool = False, min_keypoints: int = 4) -> list[FitCase]:
    """:func:`fit_case` of every sample (``log``: called with each case); with ``estimated`` a sample
    whose keypoints are too few is skipped (``log`` gets its one-line reason)."""
    from dmap.errors import InputError

    cases = []
    for sample in samples:
        try:
            case = fit_case(sample, settings, noise_px, in_frame_only=in_frame_only, silhouette=silhouette,
                            estimated=estimated, min_keypoints=min_keypoints)
        except InputError as exc:
            if not estimated:
                raise
            if log is not None:
                log(f"{sample.category}/{sample.index:06d}: skipped: {exc}")
            continue
        cases.append(case)
        if log is not None:
            log(case)
    return cases
