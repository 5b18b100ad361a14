"""An image model exported to ONNX, as a :class:`~dmap.diffusion.denoiser.Denoiser` run by onnxruntime.

Contract (``docs/onnx.md``), for a stage with ``Cc`` condition channels and ``C`` output channels at
``H x W`` pixels (the channel layouts of :mod:`dmap.mapping.conditions`):

* regression model: inputs ``cond`` float32 ``(B, Cc, H, W)``, ``category`` int64 ``(B,)``
  (index into ``dmap.types.CATEGORIES``); output ``out`` float32 ``(B, C, H, W)``, the target;
* diffusion model: inputs ``x_t`` float32 ``(B, C, H, W)``, ``t`` int64 ``(B,)`` (0..999 of the
  1000-step linear schedule), ``cond``, ``category``; output ``out``, the predicted noise, or the
  predicted ``x_0`` when the model's ``metadata_props`` say ``dmap.prediction = x0``.

``H`` and ``W`` may be fixed in the graph (they are read from it) or free.
"""

from __future__ import annotations

from pathlib import Path

from dmap.diffusion.denoiser import OnnxDenoiser
from dmap.onnx import OnnxContract, TensorSpec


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


class OnnxImageNetwork(OnnxDenoiser):
    """An image model run by onnxruntime after checking it against its stage's contract.

    A model with an input ``x_t`` is a diffusion model (it predicts the noise, or ``x_0`` when its
    ``dmap.prediction`` metadata says ``x0``), one without a regression model (it predicts the target).

    Args:
        path: the ``.onnx`` file.
        stage: ``back_normal_model`` or ``mapping_model`` (messages).
        cond_channels, out_channels: the stage's layout.
        threads: onnxruntime intra-op threads (0 = default).

    Raises:
        ModelFileError: a missing or unreadable file, or a model that does not meet the contract.
    """

    def __init__(self, path: str | Path, stage: str, cond_channels: int, out_channels: int, threads: int = 0) -> None:
        from dmap.diffusion.unet import PREDICTIONS
        from dmap.errors import ModelFileError

        inputs, props = self._inspect(path)
        prediction = props.get("dmap.prediction", "epsilon")
        if prediction not in PREDICTIONS:
            raise ModelFileError(f"{stage}: {path} says dmap.prediction={prediction!r}; a diffusion model predicts "
                                 "'epsilon' (the noise) or 'x0' (the clean sample)")
        contract = image_model_contract(stage, cond_channels, out_channels, "x_t" in inputs)
        super().__init__(path, contract, threads, prediction=prediction)

    @staticmethod
    def _inspect(path: str | Path) -> tuple[set[str], dict[str, str]]:
        """The graph's input names and its metadata_props (empty for an unreadable file, which
        ``load_session`` then reports)."""
        try:
            import onnx

            model = onnx.load(str(path), load_external_data=False)
        except Exception:
            return set(), {}
        return {i.name for i in model.graph.input}, {p.key: p.value for p in model.metadata_props}
