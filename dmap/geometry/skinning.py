"""Linear-blend skinning (LBS) of a rest garment with the body (the paper's ISP baseline, Sec. 5).

The ISP baseline recovers the garment in its rest state and deforms it "solely with the body
model's skinning function". Three pieces, all NumPy/SciPy:

* :func:`garment_skinning_weights` transfers the body's per-vertex bone weights to the garment: each
  garment vertex takes the inverse-distance-weighted mean of the weights of its ``k`` nearest body
  vertices (both meshes in the same rest pose), optionally restricted to a subset of the body
  (``body_mask``, e.g. no hands, no arms under a skirt). The weights are then optionally
  **diffused along the garment mesh** (``smoothing`` Jacobi iterations of
  ``w <- (1 - step) w + step * mean over mesh neighbours``; weights spread over roughly
  ``edge_length * sqrt(smoothing)``): without it a skirt's hem between the legs takes the weights of
  whichever thigh is nearest, and splits (tears) when the legs move apart; diffused, the front and
  back of the skirt blend the two legs and the hip bones and follow their average. Rows sum to 1.
* :func:`skin` is LBS: ``v' = (sum_j w_j T_j) v``. With ``source_transforms`` it first *unposes*
  ``v`` with the blended source transforms (``v' = M_target M_source^-1 v``), which is exact for the
  body's own vertices when the garment's rest pose is not the skinning rig's bind pose.
* :func:`body_skinning` reads, for one body shape and pose of :class:`dmap.body.BodyModel`,
  the A-pose rest body, its skinning weights and the bone transforms of the A-pose and of the pose,
  expressed in the dmap world frame. anny's bind pose (its ``rest_vertices``, arms out) is not the
  A-pose its identity pose parameters give (the pose the garments are settled on), so the garment is
  skinned from the A-pose transforms (source) to the posed ones (target).

World frame: anny vertices map to the world by ``x_w = A2W x_a + (0, floor_offset, 0)``, i.e. the
homogeneous ``H``; an anny bone transform ``T_a = bone_poses @ inv(rest_bone_poses)`` (bind pose to
pose) becomes ``T_w = H T_a H^-1``. :func:`skin_garment` chains the three for a garment settled on
the A-pose body.

torch and anny are only needed by :func:`body_skinning` (imported there).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dmap._checks import to_numpy
from dmap.errors import InputError

__all__ = [
    "BodySkinning",
    "body_skinning",
    "dense_weights",
    "garment_skinning_weights",
    "skin",
    "skin_garment",
    "skin_rest_garment",
    "skin_rest_garment_local",
    "world_transform",
]


def dense_weights(body_weights: Any, num_bones: int | None = None) -> np.ndarray:
    """Skinning weights as a dense ``(V, J)`` float64 array.

    Args:
        body_weights: a dense ``(V, J)`` array, or a pair ``(indices, weights)`` of ``(V, K)``
            arrays (bone index and weight of the K influences of each vertex, anny's
            ``vertex_bone_indices`` / ``vertex_bone_weights``).
        num_bones: J for the sparse form (default ``indices.max() + 1``).
    """
    if isinstance(body_weights, (tuple, list)):
        if len(body_weights) != 2:
            raise InputError("skinning weights must be a (V, J) array or a pair (indices, weights)")
        idx = np.asarray(to_numpy(body_weights[0])).astype(np.int64)
        w = np.asarray(to_numpy(body_weights[1]), np.float64)
        if idx.shape != w.shape or idx.ndim != 2:
            raise InputError(f"skinning indices {idx.shape} and weights {w.shape} must both be (V, K)")
        J = int(num_bones) if num_bones is not None else int(idx.max()) + 1
        if idx.min() < 0 or idx.max() >= J:
            raise InputError(f"skinning indices must lie in [0, {J}), got [{idx.min()}, {idx.max()}]")
        out = np.zeros((idx.shape[0], J))
        np.add.at(out, (np.repeat(np.arange(idx.shape[0]), idx.shape[1]), idx.reshape(-1)), w.reshape(-1))
        return out
    out = np.asarray(to_numpy(body_weights), np.float64)
    if out.ndim != 2:
        raise InputError(f"dense skinning weights must be (V, J), got {out.shape}")
    return out


def _normalise_rows(w: np.ndarray) -> np.ndarray:
    w = np.clip(w, 0.0, None)
    s = w.sum(axis=1, keepdims=True)
    if np.any(s <= 0):
        raise InputError("some vertices have no skinning weight (all zero rows)")
    return w / s


def _vertex_adjacency(faces: np.ndarray, num_vertices: int) -> Any:
    """Row-normalised ``(V, V)`` sparse adjacency of a triangle mesh (uniform neighbour mean)."""
    from scipy.sparse import coo_matrix

    f = np.asarray(faces, np.int64)
    i = np.concatenate([f[:, 0], f[:, 1], f[:, 2], f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 1], f[:, 2], f[:, 0], f[:, 0], f[:, 1], f[:, 2]])
    a = coo_matrix((np.ones(i.shape[0]), (i, j)), shape=(num_vertices, num_vertices)).tocsr()
    a.data[:] = 1.0  # an edge shared by two faces counts once
    deg = np.asarray(a.sum(axis=1)).reshape(-1)
    deg[deg == 0] = 1.0  # isolated vertices keep their weights
    from scipy.sparse import diags

    return diags(1.0 / deg) @ a


def garment_skinning_weights(
    garment_vertices: Any,
    body_rest_vertices: Any,
    body_weights: Any,
    k: int = 8,
    smoothing: int = 0,
    faces: Any = None,
    body_mask: Any = None,
    step: float = 0.5,
    num_bones: int | None = None,
) -> np.ndarray:
    """Bone weights of each garment vertex, transferred from the nearest body vertices.

    Args:
        garment_vertices: ``(V, 3)`` garment in its rest pose (metres).
        body_rest_vertices: ``(Vb, 3)`` body in the same rest pose.
        body_weights: ``(Vb, J)`` dense weights or ``(indices, weights)`` (see :func:`dense_weights`).
        k: number of nearest body vertices averaged, weighted by ``1 / max(d, 1 mm)``.
        smoothing: Jacobi iterations of diffusion along the garment mesh (0: none); needs ``faces``.
        faces: ``(F, 3)`` garment triangles over the ``V`` vertices (welded mesh faces).
        body_mask: ``(Vb,)`` bool, body vertices allowed to lend their weights (default all).
        step: diffusion step in (0, 1].
        num_bones: J when ``body_weights`` is sparse.

    Returns:
        ``(V, J)`` float64 weights, non-negative, rows summing to 1.
    """
    from scipy.spatial import cKDTree

    g = np.asarray(to_numpy(garment_vertices), np.float64)
    b = np.asarray(to_numpy(body_rest_vertices), np.float64)
    if g.ndim != 2 or g.shape[1] != 3 or b.ndim != 2 or b.shape[1] != 3:
        raise InputError(f"garment {g.shape} and body {b.shape} vertices must be (N, 3)")
    W = dense_weights(body_weights, num_bones)
    if W.shape[0] != b.shape[0]:
        raise InputError(f"{W.shape[0]} rows of body weights for {b.shape[0]} body vertices")
    candidates = np.arange(b.shape[0])
    if body_mask is not None:
        mask = np.asarray(to_numpy(body_mask)).astype(bool)
        if mask.shape != (b.shape[0],) or not mask.any():
            raise InputError(f"body_mask must be a non-empty ({b.shape[0]},) bool array")
        candidates = candidates[mask]
    k = max(1, min(int(k), candidates.shape[0]))
    d, nn = cKDTree(b[candidates]).query(g, k=k)
    d, nn = d.reshape(g.shape[0], k), nn.reshape(g.shape[0], k)
    inv = 1.0 / np.maximum(d, 1e-3)
    inv /= inv.sum(axis=1, keepdims=True)
    w = np.einsum("vk,vkj->vj", inv, W[candidates[nn]])
    if smoothing > 0:
        if faces is None:
            raise InputError("garment_skinning_weights: smoothing along the garment needs its faces")
        if not 0.0 < step <= 1.0:
            raise InputError(f"diffusion step must lie in (0, 1], got {step}")
        adj = _vertex_adjacency(np.asarray(to_numpy(faces)), g.shape[0])
        for _ in range(int(smoothing)):
            w = (1.0 - step) * w + step * (adj @ w)
    return _normalise_rows(w)


def skin(vertices_rest: Any, weights: Any, bone_transforms: Any, source_transforms: Any = None) -> np.ndarray:
    """Linear-blend skinning.

    Args:
        vertices_rest: ``(V, 3)`` vertices.
        weights: ``(V, J)`` dense weights (or ``(indices, weights)``), rows summing to 1.
        bone_transforms: ``(J, 4, 4)`` rigid transforms of the bones (to the target pose).
        source_transforms: ``(J, 4, 4)`` transforms of the pose ``vertices_rest`` is in, relative to
            the same bind pose as ``bone_transforms``; ``None`` means the vertices are in the bind pose.

    Returns:
        ``(V, 3)`` float64: ``(sum_j w_j T_j) v`` or ``(sum_j w_j T_j) (sum_j w_j S_j)^-1 v``.
    """
    v = np.asarray(to_numpy(vertices_rest), np.float64)
    T = np.asarray(to_numpy(bone_transforms), np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"skin: vertices must be (V, 3), got {v.shape}")
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"skin: bone transforms must be (J, 4, 4), got {T.shape}")
    W = dense_weights(weights, T.shape[0])
    if W.shape != (v.shape[0], T.shape[0]):
        raise InputError(f"skin: weights {W.shape} do not match {v.shape[0]} vertices and {T.shape[0]} bones")
    M = np.einsum("vj,jab->vab", W, T)
    if source_transforms is not None:
        S = np.asarray(to_numpy(source_transforms), np.float64)
        if S.shape != T.shape:
            raise InputError(f"skin: source transforms {S.shape} must match bone transforms {T.shape}")
        M = M @ np.linalg.inv(np.einsum("vj,jab->vab", W, S))
    return np.einsum("vab,vb->va", M[:, :3, :3], v) + M[:, :3, 3]


def world_transform(floor_offset: float) -> np.ndarray:
    """``(4, 4)`` homogeneous map anny -> world: rotation ``A2W`` then the floor shift."""
    from dmap.body import A2W

    H = np.eye(4)
    H[:3, :3] = A2W
    H[1, 3] = float(floor_offset)
    return H


@dataclass(frozen=True)
class BodySkinning:
    """What skinning a garment needs from one body (all in the world frame, before any view rotation).

    Attributes:
        rest_vertices: ``(Vb, 3)`` the body of this shape in the A-pose (the garments' rest pose).
        posed_vertices: ``(Vb, 3)`` the body in the pose.
        weights: ``(Vb, J)`` dense skinning weights.
        rest_transforms: ``(J, 4, 4)`` bone transforms bind pose -> A-pose.
        posed_transforms: ``(J, 4, 4)`` bone transforms bind pose -> pose.
        part_ids: ``(Vb,)`` body part per vertex (``dmap.body.PART_NAMES``, 1-based).
        bone_labels: the J anny bone labels.
    """

    rest_vertices: np.ndarray
    posed_vertices: np.ndarray
    weights: np.ndarray
    rest_transforms: np.ndarray
    posed_transforms: np.ndarray
    part_ids: np.ndarray
    bone_labels: tuple[str, ...]


def _anny_world(model: Any, shape: Any, pose: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World vertices ``(Vb, 3)`` and world bone transforms ``(J, 4, 4)`` of one anny forward pass."""
    out = model._anny_forward(shape, pose)  # the same call (and pose conversion) BodyModel.forward uses
    T = out["bone_poses"][0].numpy() @ np.linalg.inv(out["rest_bone_poses"][0].numpy())
    vertices = out["vertices"][0].numpy() @ H[:3, :3].T + H[:3, 3]
    return vertices, H @ T @ np.linalg.inv(H)


def body_skinning(model: Any, shape: Any, pose: Any = None) -> BodySkinning:
    """Rest body, skinning weights and world bone transforms of ``model`` for ``(shape, pose)``.

    Args:
        model: a :class:`dmap.body.BodyModel`.
        shape: a :class:`dmap.body.BodyShape` or its ``(6,)`` array.
        pose: ``(len(POSE_BONES), 3)`` rotation vectors (world axes); ``None`` is the A-pose.
    """
    from dmap.body import POSE_BONES, BodyShape, rest_pose

    if not isinstance(shape, BodyShape):
        shape = BodyShape.from_array(shape)
    pose = rest_pose() if pose is None else np.asarray(to_numpy(pose), np.float32)
    if pose.shape != (len(POSE_BONES), 3):
        raise InputError(f"pose must have shape ({len(POSE_BONES)}, 3), got {pose.shape}")
    H = world_transform(model.floor_offset(shape))
    rest_v, rest_T = _anny_world(model, shape, rest_pose(), H)
    posed_v, posed_T = _anny_world(model, shape, pose, H)
    anny = model.anny
    weights = dense_weights((anny.vertex_bone_indices.detach().cpu().numpy(),
                             anny.vertex_bone_weights.detach().cpu().numpy()), len(model.bone_labels))
    return BodySkinning(rest_v, posed_v, weights, rest_T, posed_T, np.asarray(model.part_ids), model.bone_labels)


def skin_garment(
    garment_rest: Any,
    faces: Any,
    skinning: BodySkinning,
    k: int = 8,
    smoothing: int = 0,
    body_mask: Any = None,
) -> np.ndarray:
    """Skin a garment settled on the A-pose body to the pose of ``skinning``.

    Args:
        garment_rest: ``(V, 3)`` rest garment (world frame, on the A-pose body of the same shape).
        faces: ``(F, 3)`` its welded mesh faces (for the diffusion of the weights).
        skinning: from :func:`body_skinning`.
        k, smoothing, body_mask: see :func:`garment_skinning_weights`.

    Returns:
        ``(V, 3)`` float64 posed garment (world frame, before any view rotation).
    """
    w = garment_skinning_weights(garment_rest, skinning.rest_vertices, skinning.weights, k=k,
                                 smoothing=smoothing, faces=faces, body_mask=body_mask)
    return skin(garment_rest, w, skinning.posed_transforms, source_transforms=skinning.rest_transforms)


# body parts that never lend skinning weights, and those that do not for lower-body garments
SKINNING_NEVER = ("head", "hand_left", "hand_right")
SKINNING_ARMS = ("upper_arm_left", "upper_arm_right", "lower_arm_left", "lower_arm_right")
LOWER_BODY_CATEGORIES = ("skirt", "trousers")


def skin_rest_garment_local(rest_mesh: Any, params: dict, k: int = 8, smoothing: int = 50) -> np.ndarray:
    """Pose a rest garment ``G_rest`` with the skinning of an anny body, in the body's own frame.

    The ISP baseline's deformation (paper Sec. 5), shared by the ``isp_skinning`` prior, the
    ``skinned_rest`` start of the ``disp`` prior and the residual UV prior (``prior.target``).
    Hands and head never lend weights, nor the arms to a skirt or trousers; the weights are
    diffused over the welded garment mesh by ``smoothing`` iterations
    (:func:`garment_skinning_weights`). The body is built from anny ``params`` (``shape``,
    ``pose``; model resolution ``params["resolution"]``, ``"full"`` when absent).

    Args:
        rest_mesh: ``dmap.types.GarmentMeshData`` settled on the A-pose body of the same shape.
        params: the body's anny parameters (``dmap.body.Body.params``).
        k, smoothing: see :func:`garment_skinning_weights`.

    Returns:
        ``(V, 3)`` float64 posed vertices of ``rest_mesh`` in the body frame (the world frame
        before any view rotation; ``dmap.geometry.frames``).

    Raises:
        InputError: no anny ``shape`` and ``pose`` in ``params``.
    """
    from dmap.body import BodyModel, part_mask

    params = params or {}
    if "shape" not in params or "pose" not in params:
        raise InputError(f"skinning a rest garment needs a body estimate with anny 'shape' and 'pose' "
                         f"parameters, got {sorted(params)}")
    resolution = str(np.asarray(params.get("resolution", "full")))
    skinning = body_skinning(BodyModel(resolution), np.asarray(params["shape"], np.float64),
                             np.asarray(params["pose"], np.float32))
    excluded = SKINNING_NEVER + (SKINNING_ARMS if rest_mesh.category in LOWER_BODY_CATEGORIES else ())
    body_mask = ~part_mask(skinning.part_ids, excluded)
    welded_faces = np.asarray(rest_mesh.vertex_of_panel)[np.asarray(rest_mesh.faces)]
    return skin_garment(np.asarray(rest_mesh.vertices, np.float32), welded_faces, skinning, k=k,
                        smoothing=smoothing, body_mask=body_mask)


def skin_rest_garment(rest_mesh: Any, body: Any, k: int = 8, smoothing: int = 50) -> np.ndarray:
    """:func:`skin_rest_garment_local` for a body estimate, placed in the world by its frame.

    Args:
        rest_mesh: ``dmap.types.GarmentMeshData`` settled on the A-pose body of the same shape.
        body: ``dmap.types.BodyEstimate`` with anny parameters; the result is placed by
            :func:`dmap.geometry.frames.body_frame` (for a synthetic sample, its view rotation).
        k, smoothing: see :func:`garment_skinning_weights`.

    Returns:
        ``(V, 3)`` float64 posed vertices of ``rest_mesh`` (world frame).

    Raises:
        InputError: the estimate has no anny ``shape`` and ``pose``.
    """
    from dmap.geometry.frames import body_frame

    local = skin_rest_garment_local(rest_mesh, getattr(body, "params", None), k=k, smoothing=smoothing)
    return body_frame(body).to_world(local)
