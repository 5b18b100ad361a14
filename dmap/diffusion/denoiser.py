"""The network a diffusion sampler drives: one protocol, run by torch or by onnxruntime.

A :class:`Denoiser` predicts the noise ``eps_theta(x_t, t, cond, category)`` of a diffusion model
(or its ``x_0``, when its optional attribute ``prediction`` is ``"x0"``), or ``x_0 = f(cond,
category)`` for a regression network (``in_channels == 0``), on ``(B, C, H, W)`` float tensors.
:func:`dmap.diffusion.sampling.sample` and the image-model predictors
(:mod:`dmap.mapping.predict`) take any denoiser:

* :class:`TorchDenoiser` wraps a :class:`~dmap.diffusion.unet.DenoiserModel`; autograd flows through
  it, so it serves the exact manifold guidance (``guidance.mode=exact``) as well as training code;
* :class:`OnnxDenoiser` runs an exported model with onnxruntime after checking it against its
  contract (:mod:`dmap.onnx`); it is not differentiable, so it samples without guidance or with the
  Jacobian-free guidance (``guidance.mode=jacobian_free``), and exact guidance refuses it in one line.

Tensors cross the protocol as torch tensors on :attr:`Denoiser.device` (CPU for onnxruntime).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn

__all__ = ["Denoiser", "TorchDenoiser", "OnnxDenoiser", "as_denoiser"]


@runtime_checkable
class Denoiser(Protocol):
    """What a sampler and the image predictors need of a network.

    Attributes:
        in_channels: channels of ``x_t`` (0: a regression network, which sees only the conditions).
        out_channels: channels predicted (the noise, or ``x_0`` for a regression network).
        cond_channels: channels of the conditions concatenated with ``x_t`` (0: unconditional).
        sample_size: ``(H, W)`` the network takes; ``None`` entries are free (any size).
        num_categories: size of the category embedding, or ``None`` for a category-agnostic network
            (it is then called with ``category=None``).
        differentiable: autograd flows from the prediction back to ``x_t`` (torch); exact guidance
            needs it.
        device: where inputs are expected and predictions returned.
        dtype: the floating-point dtype of inputs and predictions.

    An optional attribute ``prediction`` (``"epsilon"`` when absent) says what a diffusion network
    returns: ``"epsilon"``, the noise, or ``"x0"``, the clean sample; the sampler converts ``x0``
    into the noise it implies.
    """

    in_channels: int
    out_channels: int
    cond_channels: int
    sample_size: tuple[int | None, int | None]
    num_categories: int | None
    differentiable: bool
    device: torch.device
    dtype: torch.dtype

    def __call__(self, x_t: torch.Tensor | None, t: torch.Tensor | int, cond: torch.Tensor | None,
                 category: torch.Tensor | int | None) -> torch.Tensor:
        """Predict the noise (or ``x_0``).

        Args:
            x_t: ``(B, in_channels, H, W)``, or ``None`` for a regression network.
            t: timestep(s) in ``0 .. T-1``: an int or a ``(B,)`` long tensor (ignored by regression).
            cond: ``(B, cond_channels, H, W)`` or ``None``.
            category: garment category index (``dmap.types.CATEGORIES``): an int or a ``(B,)`` long
                tensor, ``None`` for a category-agnostic network.

        Returns:
            ``(B, out_channels, H, W)`` on :attr:`device`.
        """
        ...


class TorchDenoiser:
    """:class:`Denoiser` over a torch :class:`~dmap.diffusion.unet.DenoiserModel` (differentiable).

    The module is evaluated in eval mode (a module left in training mode is switched for the call
    and back), with autograd as the caller has it: a sampler turns gradients on only for exact
    guidance.

    Args:
        model: the network (its ``config`` is a :class:`~dmap.diffusion.unet.UNetConfig`; its
            ``prediction``, ``"epsilon"`` when it has none, says what it returns).

    Attributes:
        model: the wrapped module.
        prediction: ``"epsilon"`` or ``"x0"`` (see :class:`Denoiser`).
    """

    differentiable = True

    def __init__(self, model: nn.Module) -> None:
        self.model = model
        self.prediction = str(getattr(model, "prediction", "epsilon"))
        cfg = model.config
        self.in_channels, self.out_channels = int(cfg.in_channels), int(cfg.out_channels)
        self.cond_channels, self.sample_size = int(cfg.cond_channels), tuple(cfg.sample_size)
        self.num_categories = cfg.num_class_embeds

    @property
    def device(self) -> torch.device:
        """The device of the module's parameters."""
        return next(self.model.parameters()).device

    @property
    def dtype(self) -> torch.dtype:
        """The dtype of the module's parameters."""
        return next(self.model.parameters()).dtype

    def __call__(self, x_t, t, cond, category):
        if not self.model.training:
            return self.model(x_t, t, cond, category)
        self.model.eval()
        try:
            return self.model(x_t, t, cond, category)
        finally:
            self.model.train(True)


class OnnxDenoiser:
    """:class:`Denoiser` over an onnxruntime session, opened after checking its contract.

    The contract's inputs are any of ``x_t`` float32 ``(B, C, H, W)``, ``t`` int64 ``(B,)``,
    ``cond`` float32 ``(B, Cc, H, W)`` and ``category`` int64 ``(B,)`` (a model without ``x_t`` is a
    regression network); its one output is the prediction ``(B, C_out, H, W)`` float32. Inputs the
    model does not declare are not fed.

    Args:
        path: the ``.onnx`` file.
        contract: what the stage feeds and reads (:class:`dmap.onnx.OnnxContract`).
        threads: onnxruntime intra-op threads (0 = its default).
        prediction: what a diffusion model's output is, ``"epsilon"`` or ``"x0"`` (:class:`Denoiser`).

    Raises:
        ModelFileError: a missing or unreadable file, or a model that does not meet ``contract``.
    """

    differentiable = False
    device = torch.device("cpu")
    dtype = torch.float32

    def __init__(self, path: str | Path, contract: Any, threads: int = 0, prediction: str = "epsilon") -> None:
        from dmap.onnx import load_session
        from dmap.types import CATEGORIES

        self.contract = contract
        self.prediction = prediction
        self.session = load_session(path, contract, threads)
        self.path = Path(path)
        names = {s.name for s in contract.inputs}
        self._feeds = tuple(n for n in ("x_t", "t", "cond", "category") if n in names)
        self.in_channels = int(contract.input("x_t").shape[1]) if "x_t" in names else 0
        self.cond_channels = int(contract.input("cond").shape[1]) if "cond" in names else 0
        self.out_channels = int(contract.outputs[0].shape[1])
        self.num_categories = len(CATEGORIES) if "category" in names else None
        image = "cond" if "cond" in names else "x_t"
        shape = next((i.shape for i in self.session.get_inputs() if i.name == image), None)
        h, w = (shape[2], shape[3]) if shape is not None and len(shape) == 4 else (None, None)
        self.sample_size = (h, w) if isinstance(h, int) and isinstance(w, int) else (None, None)

    def __call__(self, x_t, t, cond, category):
        from dmap.onnx import run_session

        given = {"x_t": x_t, "cond": cond}
        batch = next(int(v.shape[0]) for v in given.values() if v is not None)
        feeds = {}
        for name in self._feeds:
            if name in given:
                feeds[name] = _numpy(given[name]).astype(np.float32, copy=False)
            else:  # t, category: an int or a (B,) tensor, broadcast to the batch
                value = t if name == "t" else category
                feeds[name] = np.ascontiguousarray(np.broadcast_to(_numpy(value).astype(np.int64).reshape(-1), (batch,)))
        (out,) = run_session(self.session, self.contract, feeds)
        return torch.from_numpy(np.asarray(out, np.float32))


def as_denoiser(model: Any) -> Any:
    """``model`` as a :class:`Denoiser`: a denoiser as it is, a torch ``DenoiserModel`` wrapped in
    :class:`TorchDenoiser`.

    Raises:
        TypeError: anything else.
    """
    if isinstance(model, nn.Module):
        return TorchDenoiser(model)
    if isinstance(model, Denoiser):
        return model
    raise TypeError(f"expected a Denoiser (dmap.diffusion.denoiser) or a DenoiserModel, got {type(model).__name__}")


def _numpy(value: Any) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    return np.asarray(value)
