"""Running an exported network with onnxruntime, after checking it against its stage's contract.

A stage that runs an ONNX model declares an :class:`OnnxContract` (the input and output names,
element types and shapes it feeds and reads; ``docs/onnx.md`` lists every stage's). :func:`load_session`
opens the file, compares the model's declared inputs and outputs with the contract and refuses a
model that does not fit with one line naming the first mismatch, before the model is ever run. A
user's own exported network (their segmenter, normal estimator, or a better mapping model) plugs
in by meeting the contract.

onnxruntime is imported only when a session is opened.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from dmap.errors import InputError, ModelFileError

Dim = int | str | None
"""A dimension of a contract: an int must match exactly; a string or ``None`` is free (batch, size)."""


@dataclass(frozen=True)
class TensorSpec:
    """One input or output of a contract.

    Attributes:
        name: the tensor's name in the ONNX graph.
        dtype: ``"float32"``, ``"float16"`` or ``"int64"``.
        shape: dims (ints must match; strings and ``None`` are free).
        doc: meaning, frame, value range (for messages and docs).
    """

    name: str
    dtype: str
    shape: tuple[Dim, ...]
    doc: str = ""


@dataclass(frozen=True)
class OnnxContract:
    """The inputs and outputs a stage exchanges with its ONNX model."""

    stage: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]

    def input(self, name: str) -> TensorSpec:
        return next(s for s in self.inputs if s.name == name)


_ORT_TYPES = {"tensor(float)": "float32", "tensor(float16)": "float16", "tensor(int64)": "int64",
              "tensor(int32)": "int32", "tensor(double)": "float64", "tensor(bool)": "bool",
              "tensor(uint8)": "uint8"}


def _dims_fit(declared: Sequence[Any], spec: tuple[Dim, ...]) -> bool:
    if len(declared) != len(spec):
        return False
    for d, s in zip(declared, spec):
        if isinstance(s, int) and isinstance(d, int) and d != s:
            return False
    return True


def check_contract(session: Any, contract: OnnxContract, path: str | Path) -> None:
    """Compare a session's declared inputs/outputs with ``contract``.

    Raises:
        ModelFileError: one line naming the model file, the tensor and the mismatch.
    """
    where = f"{contract.stage} ONNX model {path}"
    got_in = {i.name: i for i in session.get_inputs()}
    got_out = {o.name: o for o in session.get_outputs()}
    for kind, specs, got in (("input", contract.inputs, got_in), ("output", contract.outputs, got_out)):
        want = {s.name for s in specs}
        extra = sorted(set(got) - want) if kind == "input" else []
        if extra:
            raise ModelFileError(f"{where}: unexpected {kind} {extra[0]!r}; the contract's {kind}s are "
                                 f"{', '.join(sorted(want))} (docs/onnx.md)")
        for s in specs:
            if s.name not in got:
                raise ModelFileError(f"{where}: no {kind} named {s.name!r} (it has {', '.join(sorted(got)) or 'none'}); "
                                     f"the contract needs {s.name} {s.dtype} {list(s.shape)} (docs/onnx.md)")
            g = got[s.name]
            dtype = _ORT_TYPES.get(g.type, g.type)
            if dtype != s.dtype:
                raise ModelFileError(f"{where}: {kind} {s.name!r} is {dtype}, the contract needs {s.dtype} (docs/onnx.md)")
            if not _dims_fit(list(g.shape), s.shape):
                raise ModelFileError(f"{where}: {kind} {s.name!r} has shape {list(g.shape)}, the contract needs "
                                     f"{list(s.shape)} (docs/onnx.md)")


def load_session(path: str | Path, contract: OnnxContract, threads: int = 0) -> Any:
    """Open an ONNX model with onnxruntime (CPU) and check it against ``contract``.

    Args:
        path: the ``.onnx`` file.
        contract: what the stage feeds and reads.
        threads: intra-op threads (0 = onnxruntime's default).

    Raises:
        ModelFileError: the file is missing, not an ONNX model, or does not meet the contract.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{contract.stage} ONNX model {path} does not exist; export one with dmap-export "
                             "or give model_path=<file.onnx>")
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = int(threads)
    opts.log_severity_level = 3
    try:
        session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        msg = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f"{contract.stage} ONNX model {path} cannot be loaded: {msg}") from None
    check_contract(session, contract, path)
    return session


def model_metadata(session: Any) -> dict[str, str]:
    """The model's ``metadata_props`` (string key -> string value)."""
    meta = session.get_modelmeta()
    return dict(meta.custom_metadata_map or {})


def run_session(session: Any, contract: OnnxContract, feeds: Mapping[str, np.ndarray]) -> list[np.ndarray]:
    """Run with inputs cast to the contract's dtypes; outputs in the contract's order.

    Raises:
        InputError: an input holds NaN or inf.
    """
    cast = {}
    for s in contract.inputs:
        if s.name not in feeds:
            continue
        a = np.ascontiguousarray(feeds[s.name], dtype=s.dtype)
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise InputError(f"{contract.stage}: input {s.name} holds NaN or inf; check the stage that made it")
        cast[s.name] = a
    return session.run([s.name for s in contract.outputs], cast)
