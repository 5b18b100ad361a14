"""2D keypoints of the body fit: the JSON file format and the keypoint-model hook.

dmap's keypoints are anny's COCO regressor's (``dmap.body.Body.keypoint_names``): the 17 COCO body
points, then big toe, small toe and heel of each foot (:data:`KEYPOINT_NAMES`, K = 23). A 2D keypoint
is ``(x, y, c)``: the column and row in pixels (pixel ``(i, j)`` has its centre at
``(j + 0.5, i + 0.5)``, the top-left corner of the image is ``(0, 0)``, as COCO annotations and
most tools write them) and a confidence ``c``: 0 = unknown (not used), any positive value is
used with the weight ``min(c, 1)``, so COCO's visibility flags (0 not labelled, 1 labelled but
hidden, 2 visible) and a detector's scores in [0, 1] both work.

The file (``docs/photo.md``, "Keypoint files")::

    {"image_size": [512, 512],                       # [width, height] the points were marked on
     "keypoints": {"nose": [222.0, 122.0, 2],        # name -> [x, y, c]; missing names are unknown
                   "left_shoulder": [340.0, 245.0, 2], ...}}

``keypoints`` may also be a list of K (or the 17 COCO body) ``[x, y, c]`` in :data:`KEYPOINT_NAMES`
order. With ``image_size`` the points are scaled to the image as dmap loaded it (a reduced huge
photo); without it they must be in its pixels.

A keypoint model is any function ``f(image (3, H, W) float RGB, garment_mask (H, W) bool) -> (K, 3)`` in the
same convention, named ``"module:function"``; dmap imports it when the stage is built and runs it
on the framed image (the frame its networks were trained in).
"""

from __future__ import annotations

import importlib
import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dmap.errors import ConfigError, InputError

__all__ = ["KEYPOINT_NAMES", "COCO_BODY", "read_keypoints", "input_file", "write_keypoints",
           "load_keypoint_model", "check_keypoints"]

KEYPOINT_NAMES: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
    "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
    "right_knee", "left_ankle", "right_ankle", "left_big_toe", "right_big_toe", "left_small_toe",
    "right_small_toe", "left_heel", "right_heel",
)
"""anny's COCO keypoints (``dmap.body.Body.keypoint_names``), in their order."""

COCO_BODY = 17
"""The first 17 of :data:`KEYPOINT_NAMES` are COCO's body keypoints."""


def check_keypoints(points: Any, what: str) -> np.ndarray:
    """``(K, 3)`` float64 keypoints in :data:`KEYPOINT_NAMES` order (17 COCO ones are padded as unknown).

    Raises:
        InputError: wrong shape, non-finite values or negative confidences (the message names ``what``).
    """
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] not in (COCO_BODY, len(KEYPOINT_NAMES)):
        raise InputError(f"{what}: keypoints must be ({len(KEYPOINT_NAMES)}, 3) or ({COCO_BODY}, 3) "
                         f"[x, y, confidence] rows, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{what}: keypoints hold NaN or infinite values")
    if (a[:, 2] < 0).any():
        raise InputError(f"{what}: keypoint confidences must be >= 0 (0 = unknown)")
    if len(a) == COCO_BODY:
        a = np.concatenate([a, np.zeros((len(KEYPOINT_NAMES) - COCO_BODY, 3))])
    return a


def input_file(location: str | os.PathLike, name: str, what: str = "keypoint file",
               setting: str = "body_estimator.keypoints.file") -> Path:
    """The per-input JSON file of input ``name``: ``location`` itself, or ``<location>/<name>.json``
    for a folder (keypoint files, SMPL parameter files).

    Raises:
        InputError: no such file (naming ``what`` and the ``setting`` that gives it).
    """
    p = Path(location)
    if p.is_dir():
        p = p / f"{name}.json"
    if not p.is_file():
        raise InputError(f"{what} {p} does not exist; give {setting}=<file.json or a "
                         "folder of <input name>.json> (format in docs/photo.md)")
    return p


def read_keypoints(path: str | os.PathLike, image_size: tuple[int, int], scale: float = 1.0) -> np.ndarray:
    """Read a keypoint JSON file (module docstring) for an image of ``image_size = (H, W)``.

    Args:
        path: the file.
        image_size: ``(H, W)`` of the image as dmap loaded it.
        scale: its pixels per pixel of the photo file (``dmap.frontend.types.file_scale``), used
            when the file gives no ``image_size``.

    Returns:
        ``(K, 3)`` float64 ``[x, y, c]`` in the image's pixels.

    Raises:
        InputError: not JSON, unknown names, wrong rows, or an ``image_size`` of another aspect ratio.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"keypoint file {p} is not readable JSON ({type(exc).__name__}); format in docs/photo.md") \
            from None
    if not isinstance(data, dict) or "keypoints" not in data:
        raise InputError(f"keypoint file {p} has no 'keypoints'; format in docs/photo.md")
    given = data["keypoints"]
    if isinstance(given, dict):
        unknown = sorted(set(given) - set(KEYPOINT_NAMES))
        if unknown:
            raise InputError(f"keypoint file {p}: unknown keypoint {unknown[0]!r}; names: {', '.join(KEYPOINT_NAMES)}")
        points = np.zeros((len(KEYPOINT_NAMES), 3))
        for k, name in enumerate(KEYPOINT_NAMES):
            if name in given:
                row = given[name]
                if not isinstance(row, Sequence) or len(row) not in (2, 3):
                    raise InputError(f"keypoint file {p}: {name} must be [x, y] or [x, y, confidence], got {row!r}")
                points[k] = [*row, 1.0] if len(row) == 2 else row
    else:
        points = given
    points = check_keypoints(points, f"keypoint file {p}")
    if "image_size" in data:
        size = data["image_size"]
        if not isinstance(size, Sequence) or len(size) != 2 or min(size) <= 0:
            raise InputError(f"keypoint file {p}: image_size must be [width, height], got {size!r}")
        sx, sy = image_size[1] / float(size[0]), image_size[0] / float(size[1])
        if abs(sx / sy - 1.0) > 0.02:
            raise InputError(f"keypoint file {p} was marked on a {size[0]} x {size[1]} image but the input is "
                             f"{image_size[1]} x {image_size[0]}: mark the keypoints on this photo")
        points[:, 0] *= sx
        points[:, 1] *= sy
    else:
        points[:, :2] *= scale
    return points


def write_keypoints(path: str | os.PathLike, keypoints: np.ndarray, image_size: tuple[int, int]) -> Path:
    """Write keypoints ``(K, 3)`` of an image of ``image_size = (H, W)`` in the file format (by name,
    unknown ones left out)."""
    a = check_keypoints(keypoints, "write_keypoints")
    named = {name: [round(float(x), 2), round(float(y), 2), round(float(c), 3)]
             for name, (x, y, c) in zip(KEYPOINT_NAMES, a) if c > 0}
    p = Path(path)
    p.write_text(json.dumps({"image_size": [int(image_size[1]), int(image_size[0])], "keypoints": named}, indent=1)
                 + "\n")
    return p


def load_keypoint_model(spec: str) -> Callable[..., np.ndarray]:
    """Import a keypoint function named ``"module:function"``.

    Raises:
        ConfigError: a malformed name, or a module or function that cannot be imported (the learned
            keypoint model may not be installed yet); the message says how to give keypoints instead.
    """
    module, _, function = str(spec).partition(":")
    if not module or not function:
        raise ConfigError(f"body_estimator.keypoints.model={spec!r} must be 'module:function'")
    hint = ("give the keypoints as a file instead (body_estimator.keypoints.file=<file.json>, format in "
            "docs/photo.md)")
    try:
        fn = getattr(importlib.import_module(module), function)
    except ImportError as exc:
        raise ConfigError(f"the keypoint model {spec} is not available ({type(exc).__name__}: {exc}); {hint}") from None
    except AttributeError:
        raise ConfigError(f"the keypoint model {spec} is not available ({module} has no {function}); {hint}") from None
    if not callable(fn):
        raise ConfigError(f"the keypoint model {spec} is not callable")
    return fn
