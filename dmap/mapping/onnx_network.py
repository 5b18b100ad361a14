"""An image model exported to ONNX, as an :class:`~dmap.mapping.predict.ImageNetwork`.

Contract (``docs/onnx.md``), for a stage with ``Cc`` condition channels and ``C`` output channels at
``H x W`` pixels (the channel layouts of :mod:`dmap.mapping.conditions`):

* regression model: inputs ``cond`` float32 ``(B, Cc, H, W)``, ``category`` int64 ``(B,)``
  (index into ``dmap.types.CATEGORIES``); output ``out`` float32 ``(B, C, H, W)``, the target;
* diffusion model: inputs ``x_t`` float32 ``(B, C, H, W)``, ``t`` int64 ``(B,)`` (0..999 of the
  1000-step linear schedule), ``cond``, ``category``; output ``out``, the predicted noise.

``H`` and ``W`` may be fixed in the graph (they are read from it) or free.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dmap.onnx import OnnxContract, TensorSpec, load_session, run_session


def image_model_contract(stage: str, cond_channels: int, out_channels: int, diffusion: bool) -> OnnxContract:
    """The contract of an image model (see the module docstring)."""
    inputs = []
    if diffusion:
        inputs += [TensorSpec("x_t", "float32", ("B", out_channels, "H", "W"), "noisy target x_t"),
                   TensorSpec("t", "int64", ("B",), "diffusion timestep, 0..999")]
    inputs += [TensorSpec("cond", "float32", ("B", cond_channels, "H", "W"), "conditions (dmap.mapping.conditions)"),
               TensorSpec("category", "int64", ("B",), "garment category index (dmap.types.CATEGORIES)")]
    outputs = (TensorSpec("out", "float32", ("B", out_channels, "H", "W"),
                          "noise (diffusion) or target (regression)"),)
    return OnnxContract(stage, tuple(inputs), outputs)


class OnnxImageNetwork:
    """Runs an ONNX image model with onnxruntime after checking its contract.

    Args:
        path: the ``.onnx`` file.
        stage: ``back_normal_model`` or ``mapping_model`` (messages).
        cond_channels, out_channels: the stage's layout.
        threads: onnxruntime intra-op threads (0 = default).
    """

    def __init__(self, path: str | Path, stage: str, cond_channels: int, out_channels: int, threads: int = 0) -> None:
        diffusion = self._has_input(path, "x_t")
        self.contract = image_model_contract(stage, cond_channels, out_channels, diffusion)
        self.session = load_session(path, self.contract, threads)
        self.in_channels = out_channels if diffusion else 0
        self.out_channels, self.cond_channels = out_channels, cond_channels
        shape = next(i.shape for i in self.session.get_inputs() if i.name == "cond")
        h, w = shape[2], shape[3]
        self.sample_size = (h, w) if isinstance(h, int) and isinstance(w, int) else (None, None)
        self.path = Path(path)

    @staticmethod
    def _has_input(path: str | Path, name: str) -> bool:
        try:
            import onnx

            model = onnx.load(str(path), load_external_data=False)
        except Exception:
            return False  # load_session reports an unreadable file
        return any(i.name == name for i in model.graph.input)

    def __call__(self, x_t, t, cond, category):
        feeds = {"cond": _np(cond), "category": _np(category).astype(np.int64).reshape(-1)}
        if self.in_channels:
            feeds["x_t"] = _np(x_t)
            feeds["t"] = np.broadcast_to(_np(t).astype(np.int64).reshape(-1), (feeds["cond"].shape[0],))
        (out,) = run_session(self.session, self.contract, feeds)
        return torch.from_numpy(np.asarray(out, np.float32))


def _np(a) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        return a.detach().cpu().numpy()
    return np.asarray(a)


