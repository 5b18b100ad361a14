"""A human-mesh-recovery network as an ONNX file: its contract, and the body estimate it gives.

dmap's body is anny (``dmap.body``); a network that regresses anny's parameters from the framed
image plugs in as ``body_estimator=onnx body_estimator.model_path=<file.onnx>``. The contract
(``docs/photo.md``, "ONNX body estimator"):

| tensor | dtype | shape | meaning |
| --- | --- | --- | --- |
| in ``image`` | float32 | (B, 3, H, W) | the framed crop (``framer=person_box``), RGB in [0, 1]; resized to the graph's H, W when it fixes them, else fed at the frame size (128) |
| out ``shape`` | float32 | (B, 6) | anny's phenotype (``dmap.body.SHAPE_NAMES``: gender, age, muscle, weight, height, proportions), each in [0, 1] |
| out ``pose`` | float32 | (B, 17, 3) | rotation vectors (radians, world axes: x the person's left, y up, z towards the camera) of ``dmap.body.POSE_BONES``, the root's including the heading; zeros are anny's A-pose |
| out ``camera`` | float32 | (B, 3) | ``[extent, centre_x, centre_y]``: the framed image spans ``extent`` metres across its width, centred on world ``(centre_x, centre_y)``, looking along -z (``dmap.geometry.camera.OrthographicCamera``), with the body as ``dmap.body.BodyModel`` builds it from ``shape`` and ``pose`` (feet of its rest pose on y = 0) |

SMPL-family networks (outputs such as ``betas``, ``body_pose``, ``global_orient``) do not meet it:
SMPL's shape space and skeleton are not anny's, and converting them needs SMPL's licensed model files
and a fitted correspondence that dmap does not ship; such a model is refused in one line that says so.
Fit anny to its mesh or joints yourself and export that, or give its 2D joints to the keypoint fit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from dmap.errors import InputError, ModelFileError
from dmap.onnx import OnnxContract, TensorSpec

__all__ = ["HMR_CONTRACT", "SMPL_OUTPUTS", "HmrNetwork"]

HMR_CONTRACT = OnnxContract(
    stage="body_estimator",
    inputs=(TensorSpec("image", "float32", ("B", 3, "H", "W"), "the framed crop, RGB in [0, 1]"),),
    outputs=(
        TensorSpec("shape", "float32", ("B", 6), "anny phenotype values in [0, 1]"),
        TensorSpec("pose", "float32", ("B", 17, 3), "rotation vectors of dmap.body.POSE_BONES, world axes"),
        TensorSpec("camera", "float32", ("B", 3), "[extent m, centre x, centre y] of the framed image"),
    ),
)
"""What dmap feeds an ONNX body estimator and reads from it (module docstring)."""

SMPL_OUTPUTS = ("betas", "body_pose", "global_orient", "pred_betas", "pred_pose", "smpl_pose", "pred_smpl_params",
                "pred_cam", "theta")
"""Output names that mark an SMPL-family network."""


class HmrNetwork:
    """An ONNX human-mesh-recovery network checked against :data:`HMR_CONTRACT` when it loads.

    Args:
        path: the ``.onnx`` file.
        threads: onnxruntime intra-op threads (0: its default).

    Raises:
        ModelFileError: missing, not ONNX, an SMPL-family network, or another contract mismatch.
    """

    def __init__(self, path: str | Path, threads: int = 0) -> None:
        from dmap.onnx import load_session

        self.path = Path(path)
        try:
            self.session = load_session(self.path, HMR_CONTRACT, threads)
        except ModelFileError:
            smpl = self._smpl_outputs()
            if smpl:
                raise ModelFileError(
                    f"body_estimator ONNX model {self.path} outputs SMPL parameters ({', '.join(smpl)}); dmap's "
                    "body estimator contract is anny's (shape (B, 6), pose (B, 17, 3), camera (B, 3), docs/photo.md) "
                    "and SMPL cannot be converted without its licensed model files: export an anny regressor, or "
                    "give the network's 2D joints to body_estimator=keypoint_fit") from None
            raise
        shape = self.session.get_inputs()[0].shape
        self.size = (shape[2], shape[3]) if all(isinstance(d, int) for d in shape[2:]) else None

    def _smpl_outputs(self) -> list[str]:
        try:
            import onnx

            model = onnx.load(str(self.path), load_external_data=False)
        except Exception:
            return []
        names = [o.name for o in model.graph.output]
        return [n for n in names if n.lower() in SMPL_OUTPUTS]

    def __call__(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run on one framed image ``(3, h, w)``: ``shape (6,)``, ``pose (17, 3)``, ``camera (3,)``.

        Raises:
            InputError: the outputs are not finite, the shape leaves [0, 1] by more than 0.05, or
                the extent is not positive (the message names the file).
        """
        import cv2

        from dmap.onnx import run_session

        x = np.asarray(image, np.float32)
        if self.size is not None and tuple(x.shape[1:]) != tuple(self.size):
            x = np.moveaxis(cv2.resize(np.moveaxis(x, 0, -1), (self.size[1], self.size[0]),
                                       interpolation=cv2.INTER_AREA if x.shape[1] > self.size[0] else cv2.INTER_LINEAR),
                            -1, 0)
        shape, pose, camera = run_session(self.session, HMR_CONTRACT, {"image": x[None]})
        shape, pose, camera = (np.asarray(a, np.float64)[0] for a in (shape, pose, camera))
        where = f"body_estimator ONNX model {self.path}"
        if not (np.isfinite(shape).all() and np.isfinite(pose).all() and np.isfinite(camera).all()):
            raise InputError(f"{where} returned NaN or infinite values")
        if shape.min() < -0.05 or shape.max() > 1.05:
            raise InputError(f"{where} returned anny shape values in [{shape.min():.3g}, {shape.max():.3g}]; the "
                             "contract's are in [0, 1] (docs/photo.md)")
        if camera[0] <= 0:
            raise InputError(f"{where} returned a camera extent of {camera[0]:.3g} m; it must be positive")
        return np.clip(shape, 0.0, 1.0), pose, camera

    def estimate(self, image: np.ndarray, resolution: str = "full", z_pad: float = 1.0) -> Any:
        """The ``BodyEstimate`` of one framed image (S and D^b rendered by the network's camera)."""
        from dmap.body import BodyModel, BodyShape
        from dmap.geometry.camera import OrthographicCamera
        from dmap.refine.body import render_body
        from dmap.types import BodyEstimate

        shape, pose, cam = self(image)
        body = BodyModel(resolution).forward(BodyShape.from_array(shape), pose.astype(np.float32))
        h, w = np.asarray(image).shape[1:]
        z = body.vertices[:, 2]
        camera = OrthographicCamera(height=h, width=w, extent=float(cam[0]), center=(float(cam[1]), float(cam[2])),
                                    z_front=float(z.max() + z_pad), z_back=float(z.min() - z_pad))
        rendered = render_body(camera, body.vertices, body.faces, body.part_ids)
        return BodyEstimate(model="anny", params={"resolution": np.asarray(resolution), "shape": shape, "pose": pose},
                            vertices=body.vertices, faces=body.faces, part_ids=body.part_ids,
                            part_seg_front=rendered["parts_front"], part_seg_back=rendered["parts_back"],
                            depth_front=rendered["depth_front"], depth_back=rendered["depth_back"], camera=camera)
