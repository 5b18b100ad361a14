"""An SMPL body from the user's own licensed model file, turned into anny (optional plugin).

dmap's body is anny; SMPL is only for users who already have an SMPL-based human-mesh-recovery
result and SMPL's licensed model file. dmap never ships, downloads or requires that file, and never
unpickles it: the official ``.pkl`` must be converted once, in the user's own environment, to a
plain ``.npz`` of arrays (``docs/photo.md``, "SMPL"). From that file and the network's SMPL
parameters and camera, :class:`SmplModel` poses the SMPL mesh (linear blend skinning with shape
and pose blend shapes, written here from the model's published definition), and
:func:`smpl_observations` turns it into what the anny keypoint fit takes: the 2D keypoints of
SMPL's joints and face vertices, and the silhouette of the SMPL body, both in the photo's pixels.
The anny body is then fitted to them (``dmap.frontend.body_fit.fit_body``), since SMPL's shape
space and skeleton are not anny's.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from dmap.errors import InputError, ModelFileError

SMPL_JOINTS = 24
"""Joints of SMPL (the root and 23 body joints); SMPL-H and SMPL-X files have more and are refused."""

SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
"""Parent of each SMPL joint (used when the file has no ``kintree_table``)."""

JOINT_KEYPOINTS = {"left_hip": 1, "right_hip": 2, "left_knee": 4, "right_knee": 5, "left_ankle": 7,
                   "right_ankle": 8, "left_shoulder": 16, "right_shoulder": 17, "left_elbow": 18,
                   "right_elbow": 19, "left_wrist": 20, "right_wrist": 21}
"""anny keypoint name -> SMPL joint index (SMPL's joint order; its left is the person's left)."""

FACE_VERTICES = {"nose": 332, "left_eye": 2800, "right_eye": 6260, "left_ear": 583, "right_ear": 4071}
"""anny keypoint name -> vertex of SMPL's 6,890-vertex mesh (the face points of COCO; used only for
a mesh of that size)."""

HIP_CONFIDENCE = 0.5
"""Weight of the hip keypoints: SMPL's hip joints sit inside the pelvis, higher and nearer the middle
than COCO's (and anny's) hip points."""

REQUIRED = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "f")


class SmplModel:
    """SMPL's arrays from a ``.npz`` file, and its forward pass.

    Args:
        path: the ``.npz`` file (keys :data:`REQUIRED`, and optionally ``kintree_table``).

    Raises:
        ModelFileError: a ``.pkl`` (never unpickled), an unreadable file, a missing key or an array of
            the wrong shape, each named in one line.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        p = Path(path)
        if p.suffix.lower() in (".pkl", ".pickle"):
            raise ModelFileError(f"{p} is a pickle, which dmap never loads: convert it once in your own environment to "
                                 "a .npz of its arrays (docs/photo.md, 'SMPL')")
        if not p.is_file():
            raise ModelFileError(f"SMPL model file {p} does not exist; give body_estimator.model_file=<SMPL .npz> "
                                 "(your own licensed copy, docs/photo.md)")
        try:
            with np.load(p, allow_pickle=False) as data:
                arrays = {k: np.asarray(data[k]) for k in data.files}
        except (OSError, ValueError) as exc:
            raise ModelFileError(f"SMPL model file {p} is not a readable .npz of plain arrays ({exc})") from None
        missing = [k for k in REQUIRED if k not in arrays]
        if missing:
            raise ModelFileError(f"SMPL model file {p} lacks {', '.join(missing)} (needs {', '.join(REQUIRED)})")
        v = arrays["v_template"]
        n = len(v)
        shapes = {"v_template": (n, 3), "weights": (n, SMPL_JOINTS), "J_regressor": (SMPL_JOINTS, n)}
        for key, want in shapes.items():
            if arrays[key].shape != want:
                raise ModelFileError(f"SMPL model file {p}: {key} is {arrays[key].shape}, expected {want} "
                                     f"(SMPL has {SMPL_JOINTS} joints; SMPL-H and SMPL-X files are not supported)")
        if arrays["shapedirs"].ndim != 3 or arrays["shapedirs"].shape[:2] != (n, 3):
            raise ModelFileError(f"SMPL model file {p}: shapedirs is {arrays['shapedirs'].shape}, expected ({n}, 3, B)")
        posedirs = arrays["posedirs"]
        if posedirs.shape != (n, 3, 9 * (SMPL_JOINTS - 1)):
            raise ModelFileError(f"SMPL model file {p}: posedirs is {posedirs.shape}, expected ({n}, 3, 207)")
        f = arrays["f"]
        if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= n:
            raise ModelFileError(f"SMPL model file {p}: f must be (F, 3) vertex indices below {n}")
        parents = SMPL_PARENTS
        if "kintree_table" in arrays:
            table = arrays["kintree_table"]
            if table.shape != (2, SMPL_JOINTS):
                raise ModelFileError(f"SMPL model file {p}: kintree_table is {table.shape}, expected (2, 24)")
            parents = tuple(-1 if i == 0 else int(table[0, i]) for i in range(SMPL_JOINTS))
        if any(not (0 <= parents[i] < i) for i in range(1, SMPL_JOINTS)):
            raise ModelFileError(f"SMPL model file {p}: its kinematic tree does not list parents before children")
        self.path = p
        self.v_template = v.astype(np.float64)
        self.shapedirs = arrays["shapedirs"].astype(np.float64)
        self.posedirs = posedirs.astype(np.float64)
        self.j_regressor = arrays["J_regressor"].astype(np.float64)
        self.weights = arrays["weights"].astype(np.float64)
        self.faces = f.astype(np.int64)
        self.parents = parents

    def forward(self, betas: Any, body_pose: Any, global_orient: Any, transl: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """The posed mesh and joints.

        Args:
            betas: ``(B,)`` shape coefficients (the first ``min(B, file's)`` are used).
            body_pose: ``(69,)`` or ``(23, 3)`` rotation vectors of joints 1-23, relative to their parents.
            global_orient: ``(3,)`` the root's rotation vector.
            transl: ``(3,)`` translation (metres), or ``None``.

        Returns:
            ``(vertices (V, 3), joints (24, 3))``, metres, SMPL's frame (y up, the person facing +z).
        """
        from scipy.spatial.transform import Rotation

        b = np.asarray(betas, np.float64).reshape(-1)
        k = min(len(b), self.shapedirs.shape[2])
        shaped = self.v_template + self.shapedirs[:, :, :k] @ b[:k]
        rest_joints = self.j_regressor @ shaped
        pose = np.concatenate([np.asarray(global_orient, np.float64).reshape(1, 3),
                               np.asarray(body_pose, np.float64).reshape(SMPL_JOINTS - 1, 3)])
        rot = Rotation.from_rotvec(pose).as_matrix()
        posed = shaped + self.posedirs @ (rot[1:] - np.eye(3)).reshape(-1)
        world = np.zeros((SMPL_JOINTS, 4, 4))
        for i in range(SMPL_JOINTS):
            local = np.eye(4)
            local[:3, :3] = rot[i]
            parent = self.parents[i]
            local[:3, 3] = rest_joints[i] - (rest_joints[parent] if parent >= 0 else 0.0)
            world[i] = local if parent < 0 else world[parent] @ local
        skin = world.copy()
        skin[:, :3, 3] -= np.einsum("jab,jb->ja", world[:, :3, :3], rest_joints)  # from the rest joint
        per_vertex = np.einsum("vj,jab->vab", self.weights, skin)
        vertices = np.einsum("vab,vb->va", per_vertex[:, :3, :3], posed) + per_vertex[:, :3, 3]
        joints = world[:, :3, 3].copy()
        if transl is not None:
            t = np.asarray(transl, np.float64).reshape(3)
            vertices, joints = vertices + t, joints + t
        return vertices, joints


def read_smpl_params(path: str | os.PathLike) -> dict[str, Any]:
    """An SMPL parameter file (``docs/photo.md``, "SMPL"): ``betas``, ``body_pose`` (69),
    ``global_orient`` (3), optional ``transl`` (3), ``camera`` ``[extent, centre_x, centre_y]`` and
    optional ``image_size`` ``[H, W]`` of the image the camera spans.

    Raises:
        InputError: not JSON, a missing or misshapen entry, a non-finite number, a non-positive extent.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"SMPL parameter file {p} is not readable JSON ({type(exc).__name__}); "
                         "format in docs/photo.md") from None
    sizes = {"betas": None, "body_pose": 3 * (SMPL_JOINTS - 1), "global_orient": 3, "transl": 3, "camera": 3}
    out: dict[str, Any] = {}
    for key, size in sizes.items():
        if key not in data:
            if key == "transl":
                continue
            raise InputError(f"SMPL parameter file {p} has no '{key}'; format in docs/photo.md")
        try:
            value = np.asarray(data[key], np.float64).reshape(-1)
        except (TypeError, ValueError):
            raise InputError(f"SMPL parameter file {p}: '{key}' is not a list of numbers") from None
        if (size is not None and value.size != size) or not np.all(np.isfinite(value)):
            raise InputError(f"SMPL parameter file {p}: '{key}' needs {size or 'some'} finite numbers, got {value.size}")
        out[key] = value
    if out["camera"][0] <= 0:
        raise InputError(f"SMPL parameter file {p}: the camera's extent must be positive")
    if "image_size" in data:
        size = np.asarray(data["image_size"]).reshape(-1)
        if size.size != 2 or np.any(size <= 0):
            raise InputError(f"SMPL parameter file {p}: image_size must be [H, W]")
        out["image_size"] = (int(size[0]), int(size[1]))
    return out


def smpl_observations(model: SmplModel, params: Mapping[str, Any], photo_size: tuple[int, int]) -> dict[str, Any]:
    """What the anny fit takes from an SMPL body: keypoints and the body's silhouette in the photo.

    Args:
        model: the SMPL model.
        params: :func:`read_smpl_params`'s dict.
        photo_size: ``(H, W)`` of the photo as dmap loaded it.

    Returns:
        ``{"keypoints": (23, 3) [x, y, c] in the photo's pixels, "silhouette": (H, W) bool,
        "vertices", "camera"}`` (the camera spans the photo with the file's extent).

    Raises:
        InputError: an ``image_size`` of another aspect ratio than the photo's.
    """
    import cv2

    from dmap.frontend.keypoints import KEYPOINT_NAMES
    from dmap.geometry.camera import OrthographicCamera

    h, w = photo_size
    if "image_size" in params:
        ph, pw = params["image_size"]
        if abs(ph / pw - h / w) > 0.01:
            raise InputError(f"the SMPL camera's image_size {ph}x{pw} is not the photo's aspect ({h}x{w})")
    extent, cx, cy = (float(x) for x in params["camera"])
    vertices, joints = model.forward(params["betas"], params["body_pose"], params["global_orient"],
                                     params.get("transl"))
    z = vertices[:, 2]
    camera = OrthographicCamera(height=h, width=w, extent=extent, center=(cx, cy),
                                z_front=float(z.max() + 1.0), z_back=float(z.min() - 1.0))
    points = {name: joints[j] for name, j in JOINT_KEYPOINTS.items()}
    if len(vertices) == 6890:
        points.update({name: vertices[v] for name, v in FACE_VERTICES.items()})
    rows = [KEYPOINT_NAMES.index(name) for name in points]
    keypoints = np.zeros((len(KEYPOINT_NAMES), 3))
    keypoints[rows, :2], _ = camera.project(np.stack(list(points.values())), "front")
    keypoints[rows, 2] = [HIP_CONFIDENCE if name.endswith("_hip") else 1.0 for name in points]
    pix, _ = camera.project(vertices, "front")
    silhouette = np.zeros((h, w), np.uint8)
    triangles = np.round((pix[model.faces] - 0.5) * 16).astype(np.int32)  # pixel centres, 4 bits of subpixel
    for tri in triangles:  # one by one: a single fillPoly of overlapping triangles leaves even-odd holes
        cv2.fillConvexPoly(silhouette, tri, 1, lineType=cv2.LINE_8, shift=4)
    return {"keypoints": keypoints, "silhouette": silhouette.astype(bool), "vertices": vertices, "camera": camera}
