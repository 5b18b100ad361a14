"""Channel layouts of the back-normal and mapping networks (paper Sec. 4.1, 4.2).

One function packs the conditions and one encodes the targets of each model; the trainers, the
torch plugins and the ONNX plugins all call these, so a layout has one definition.

Encodings (per pixel, ``(C, H, W)`` float32):

* normals ``N``: camera-frame unit vectors as they are (0 outside the garment);
* garment masks ``M``: 1 inside, 0 outside;
* body part segmentation ``S``: ``part_id / NUM_PARTS`` (0 = no body);
* depths ``D``: ``(D - d_ref) / DEPTH_SCALE`` with ``d_ref`` the median body depth of that view
  (so every depth is an offset from the body, small and of order 1), 0 where nothing is there.

Back-normal model (paper's eps^n):
    conditions ``[N_F(3), M_F, S_F, D_F^b, S_B, D_B^b]`` (8 ch);
    target ``[N_B(3), 2 M_B - 1]`` (4 ch): the back garment mask is predicted with the normals.
Mapping model (eps^m):
    conditions ``[N_F(3), M_F, S_F, D_F^b, N_B(3), M_B, S_B, D_B^b]`` (12 ch);
    target ``[u_F, v_F, side_F, D_F^g, u_B, v_B, side_B, D_B^g]`` (8 ch), depths encoded as above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmap.body import PART_NAMES, flip_permutation
from dmap.errors import InputError

NUM_PARTS = 15
"""Body parts of the segmentation S (ids 1..15, 0 = background)."""
DEPTH_SCALE = 0.2
"""Metres per unit of an encoded depth."""

BACK_NORMAL_COND_CHANNELS = 8
BACK_NORMAL_TARGET_CHANNELS = 4
MAPPING_COND_CHANNELS = 12
MAPPING_TARGET_CHANNELS = 8

BACK_NORMAL_COND_NAMES = ("nf_x", "nf_y", "nf_z", "mask_f", "parts_f", "body_depth_f", "parts_b", "body_depth_b")
BACK_NORMAL_TARGET_NAMES = ("nb_x", "nb_y", "nb_z", "mask_b")
MAPPING_COND_NAMES = ("nf_x", "nf_y", "nf_z", "mask_f", "parts_f", "body_depth_f",
                      "nb_x", "nb_y", "nb_z", "mask_b", "parts_b", "body_depth_b")
MAPPING_TARGET_NAMES = ("u_f", "v_f", "side_f", "depth_f", "u_b", "v_b", "side_b", "depth_b")
LAYOUTS = {"back_normals": (BACK_NORMAL_COND_NAMES, BACK_NORMAL_TARGET_NAMES),
           "mapping": (MAPPING_COND_NAMES, MAPPING_TARGET_NAMES)}
"""``(condition names, output names)`` of each image model."""


@dataclass(frozen=True)
class DepthReference:
    """Per-view reference depths ``d_ref`` (metres) of an encoding: front, back."""

    front: float
    back: float

    def to_list(self) -> list[float]:
        return [float(self.front), float(self.back)]


def reference_depths(body_depth_front: np.ndarray, body_depth_back: np.ndarray,
                     parts_front: np.ndarray, parts_back: np.ndarray) -> DepthReference:
    """Median body depth of each view over its body pixels.

    Raises:
        InputError: a view shows no body (the conditions need one).
    """
    out = []
    for name, d, s in (("front", body_depth_front, parts_front), ("back", body_depth_back, parts_back)):
        m = np.asarray(s) > 0
        if not m.any():
            raise InputError(f"the body render of the {name} view is empty; the body estimate does not "
                             "overlap the image (check the body estimator and the camera)")
        out.append(float(np.median(np.asarray(d, np.float64)[m])))
    return DepthReference(*out)


def encode_depth(depth: np.ndarray, mask: np.ndarray, d_ref: float) -> np.ndarray:
    """``(D - d_ref) / DEPTH_SCALE`` inside ``mask``, 0 outside; ``(H, W)`` float32."""
    d = (np.asarray(depth, np.float32) - np.float32(d_ref)) / np.float32(DEPTH_SCALE)
    return np.where(np.asarray(mask, bool), d, 0.0).astype(np.float32)


def decode_depth(encoded: np.ndarray, d_ref: float) -> np.ndarray:
    """Inverse of :func:`encode_depth` (metres), everywhere."""
    return (np.asarray(encoded, np.float32) * np.float32(DEPTH_SCALE) + np.float32(d_ref)).astype(np.float32)


def _parts(s: np.ndarray) -> np.ndarray:
    return (np.asarray(s, np.float32) / np.float32(NUM_PARTS)).astype(np.float32)


def _check_finite(name: str, a: np.ndarray) -> None:
    if not np.isfinite(a).all():
        raise InputError(f"the {name} contains NaN or infinite values; check the estimator that made it")


def back_normal_conditions(normals_front: np.ndarray, mask_front: np.ndarray,
                           parts_front: np.ndarray, body_depth_front: np.ndarray,
                           parts_back: np.ndarray, body_depth_back: np.ndarray,
                           ref: DepthReference | None = None) -> tuple[np.ndarray, DepthReference]:
    """Pack the back-normal model's conditions.

    Args:
        normals_front: N_F ``(3, H, W)``; mask_front: ``(H, W)`` bool.
        parts_front, parts_back: S_F, S_B ``(H, W)`` int; body_depth_front/back: D^b ``(H, W)`` m.
        ref: reference depths (default: :func:`reference_depths` of the body renders).

    Returns:
        ``((8, H, W) float32, ref)``.
    """
    for name, a in (("front normals", normals_front), ("body depth (front)", body_depth_front),
                    ("body depth (back)", body_depth_back)):
        _check_finite(name, np.asarray(a, np.float32))
    ref = ref or reference_depths(body_depth_front, body_depth_back, parts_front, parts_back)
    m = np.asarray(mask_front, bool)
    n = np.asarray(normals_front, np.float32) * m
    cond = np.concatenate([
        n, m[None].astype(np.float32),
        _parts(parts_front)[None], encode_depth(body_depth_front, np.asarray(parts_front) > 0, ref.front)[None],
        _parts(parts_back)[None], encode_depth(body_depth_back, np.asarray(parts_back) > 0, ref.back)[None],
    ])
    return cond.astype(np.float32), ref


def mapping_conditions(normals_front: np.ndarray, mask_front: np.ndarray,
                       normals_back: np.ndarray, mask_back: np.ndarray,
                       parts_front: np.ndarray, body_depth_front: np.ndarray,
                       parts_back: np.ndarray, body_depth_back: np.ndarray,
                       ref: DepthReference | None = None) -> tuple[np.ndarray, DepthReference]:
    """Pack the mapping model's conditions ``(12, H, W)`` (see the module docstring)."""
    _check_finite("back normals", np.asarray(normals_back, np.float32))
    bn, ref = back_normal_conditions(normals_front, mask_front, parts_front, body_depth_front,
                                     parts_back, body_depth_back, ref)
    mb = np.asarray(mask_back, bool)
    nb = np.asarray(normals_back, np.float32) * mb
    cond = np.concatenate([bn[:6], nb, mb[None].astype(np.float32), bn[6:8]])
    return cond.astype(np.float32), ref


def back_normal_target(normals_back: np.ndarray, mask_back: np.ndarray) -> np.ndarray:
    """The back-normal model's target ``(4, H, W)``: ``[N_B, 2 M_B - 1]``."""
    m = np.asarray(mask_back, bool)
    return np.concatenate([np.asarray(normals_back, np.float32) * m,
                           (2.0 * m - 1.0)[None].astype(np.float32)]).astype(np.float32)


def back_normal_loss_mask(mask_back: np.ndarray) -> np.ndarray:
    """Per-channel loss weights of the back-normal target: normals inside M_B, the mask everywhere."""
    m = np.asarray(mask_back, np.float32)
    return np.concatenate([np.repeat(m[None], 3, 0), np.ones_like(m)[None]]).astype(np.float32)


def mapping_target(coords_front: np.ndarray, depth_front: np.ndarray, mask_front: np.ndarray,
                   coords_back: np.ndarray, depth_back: np.ndarray, mask_back: np.ndarray,
                   ref: DepthReference) -> np.ndarray:
    """The mapping model's target ``(8, H, W)`` (C and encoded D^g, front then back)."""
    out = []
    for c, d, m, r in ((coords_front, depth_front, mask_front, ref.front),
                       (coords_back, depth_back, mask_back, ref.back)):
        m = np.asarray(m, bool)
        out += [np.asarray(c, np.float32) * m, encode_depth(d, m, r)[None]]
    return np.concatenate(out).astype(np.float32)


MIRROR_NEGATED = frozenset({"nf_x", "nb_x", "u_f", "u_b"})
"""Channels whose sign flips when the scene is mirrored left to right (the plane ``X = cx``): the
normals' x components, and ``u``, which grows with world +x on panels symmetric about ``u = 0``
(docs/conventions.md; the synthetic world's patterns are)."""


PART_MIRROR = np.concatenate([[0], flip_permutation(PART_NAMES) + 1])
"""``PART_MIRROR[id]``: the part id of the mirrored body (left and right swapped, 0 kept)."""


def mirror_channels(a: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """Conditions or an output of an image model as they are for the scene mirrored left to right.

    The image is flipped along its width (the back view, mirrored to overlay the front, flips with
    it), the channels of :data:`MIRROR_NEGATED` change sign and the part segmentation swaps its
    left and right parts; masks, depths and ``side`` stay. The operation is its own inverse.

    Args:
        a: ``(C, H, W)`` in the layout ``names`` (one of the ``*_NAMES`` tuples of this module).
    """
    a = np.asarray(a, np.float32)
    if a.shape[0] != len(names):
        raise ValueError(f"mirror_channels: {a.shape[0]} channels for a layout of {len(names)}")
    out = a[..., ::-1].copy()
    for k, name in enumerate(names):
        if name in MIRROR_NEGATED:
            out[k] = -out[k]
        elif name.startswith("parts_"):
            ids = np.clip(np.rint(out[k] * NUM_PARTS).astype(np.int64), 0, NUM_PARTS)
            out[k] = PART_MIRROR[ids].astype(np.float32) / np.float32(NUM_PARTS)
    return out


MAPPING_CHANNEL_WEIGHTS = (4.0, 4.0, 1.0, 1.0)
"""Loss weights of ``(u, v, side, depth)``: a UV cell of a 64^2 map is 0.03 pattern units wide, so
``(u, v)`` errors count more than those of the encoded depth (1 cm = 0.05 units)."""


def mapping_loss_mask(mask_front: np.ndarray, mask_back: np.ndarray) -> np.ndarray:
    """Per-channel loss weights of the mapping target: front channels in M_F, back ones in M_B,
    scaled by :data:`MAPPING_CHANNEL_WEIGHTS`."""
    w = np.asarray(MAPPING_CHANNEL_WEIGHTS, np.float32)[:, None, None]
    f = np.asarray(mask_front, np.float32)[None]
    b = np.asarray(mask_back, np.float32)[None]
    return np.concatenate([w * f, w * b]).astype(np.float32)


def decode_back_normals(pred: np.ndarray, mask_front: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Back normals and back mask from the model's ``(4, H, W)`` output.

    Returns:
        ``(N_B (3, H, W) unit vectors, 0 outside M_B; M_B (H, W) bool)``.
    """
    pred = np.asarray(pred, np.float32)
    mask = pred[3] > 0.0
    n = pred[:3]
    n = n / np.maximum(np.linalg.norm(n, axis=0, keepdims=True), 1e-6)
    return (n * mask).astype(np.float32), mask


def decode_mapping(pred: np.ndarray, mask_front: np.ndarray, mask_back: np.ndarray,
                   ref: DepthReference) -> dict[str, np.ndarray]:
    """Pattern coordinates and garment depths from the model's ``(8, H, W)`` output.

    ``side`` becomes a front/back panel decision per pixel (+1 / -1), ``(u, v)`` are clipped to
    the pattern square ``[-1, 1]^2``; everything is 0 outside its view's mask.

    Returns:
        ``{"coords_front", "coords_back": (3, H, W); "depth_front", "depth_back": (H, W) m}``.
    """
    pred = np.asarray(pred, np.float32)
    out: dict[str, np.ndarray] = {}
    for k, (view, m, r) in enumerate((("front", mask_front, ref.front), ("back", mask_back, ref.back))):
        m = np.asarray(m, bool)
        p = pred[4 * k: 4 * k + 4]
        uv = np.clip(p[:2], -1.0, 1.0)
        side = np.where(p[2] >= 0.0, 1.0, -1.0).astype(np.float32)
        out[f"coords_{view}"] = (np.concatenate([uv, side[None]]) * m).astype(np.float32)
        out[f"depth_{view}"] = (decode_depth(p[3], r) * m).astype(np.float32)
    return out
