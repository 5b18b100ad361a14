"""Shape and dtype checks shared by the data types and the stages.

The checks work on NumPy arrays and torch tensors alike without importing torch, so that
``import dmap`` stays cheap. A shape spec is a tuple whose entries are ints (exact size),
strings (named sizes that must agree across the fields of one object) or ``None`` (any size).
"""

from __future__ import annotations

from typing import Any, Mapping, MutableMapping, Sequence

import numpy as np

from dmap.errors import InputError

ShapeSpec = Sequence[int | str | None]

_KINDS = {
    "float": ("float16", "float32", "float64", "bfloat16"),
    "int": ("int8", "int16", "int32", "int64", "uint8"),
    "bool": ("bool",),
}


def dtype_name(array: Any) -> str:
    """Return a framework-neutral dtype name (``'float32'``, ``'int64'``, ``'bool'`` ...)."""
    name = str(getattr(array, "dtype", type(array).__name__))
    return name.replace("torch.", "")


def is_torch(value: Any) -> bool:
    """Whether ``value`` is a torch tensor, without importing torch if it is not loaded."""
    return type(value).__module__.startswith("torch")


def is_array(value: Any) -> bool:
    """True for NumPy arrays and torch tensors."""
    return hasattr(value, "shape") and hasattr(value, "dtype")


def check_array(
    owner: str,
    field: str,
    value: Any,
    shape: ShapeSpec,
    kind: str,
    sizes: MutableMapping[str, int] | None = None,
    finite: bool = True,
    numpy: bool = False,
) -> None:
    """Validate one array field.

    Args:
        owner: name of the object being built (for the message).
        field: field name (for the message).
        value: NumPy array or torch tensor.
        shape: expected shape spec (see module docstring).
        kind: ``'float'``, ``'int'`` or ``'bool'``.
        sizes: named sizes seen so far on this object; updated in place.
        finite: for float arrays, reject NaN and infinity.
        numpy: accept NumPy arrays only (the data passed between stages), not torch tensors.

    Raises:
        InputError: with a one-line message naming the field and what was expected.
    """
    if numpy and not isinstance(value, np.ndarray):
        hint = "; convert it with .detach().cpu().numpy()" if is_torch(value) else ""
        raise InputError(f"{owner}.{field} must be a NumPy array (stages exchange NumPy), got "
                         f"{type(value).__module__}.{type(value).__name__}{hint}")
    if not is_array(value):
        raise InputError(f"{owner}.{field} must be an array or tensor, got {type(value).__name__}")
    got = tuple(int(s) for s in value.shape)
    if len(got) != len(shape):
        raise InputError(
            f"{owner}.{field} must have shape {_fmt(shape)}, got {got}"
        )
    sizes = {} if sizes is None else sizes
    for axis, (want, have) in enumerate(zip(shape, got)):
        if want is None:
            continue
        if isinstance(want, str):
            if want in sizes and sizes[want] != have:
                raise InputError(
                    f"{owner}.{field} axis {axis} ({want}) is {have} but another field has {want}={sizes[want]}"
                )
            sizes[want] = have
        elif want != have:
            raise InputError(f"{owner}.{field} must have shape {_fmt(shape)}, got {got}")
    name = dtype_name(value)
    if name not in _KINDS[kind]:
        raise InputError(f"{owner}.{field} must have a {kind} dtype, got {name}")
    if finite and kind == "float" and not bool(np.isfinite(_numpy(value)).all()):
        raise InputError(f"{owner}.{field} contains NaN or infinite values")


def check_optional(
    owner: str,
    field: str,
    value: Any,
    shape: ShapeSpec,
    kind: str,
    sizes: MutableMapping[str, int] | None = None,
    numpy: bool = False,
) -> None:
    """Like :func:`check_array` but accepts ``None``."""
    if value is not None:
        check_array(owner, field, value, shape, kind, sizes, numpy=numpy)


def check_choice(owner: str, field: str, value: Any, choices: Sequence[Any]) -> None:
    """Validate that ``value`` is one of ``choices``."""
    if value not in choices:
        raise InputError(f"{owner}.{field} is {value!r}; expected one of {', '.join(map(repr, choices))}")


def _numpy(value: Any) -> np.ndarray:
    if isinstance(value, np.ndarray):
        return value
    detach = getattr(value, "detach", None)
    if detach is not None:  # torch tensor
        return detach().float().cpu().numpy() if dtype_name(value) == "bfloat16" else detach().cpu().numpy()
    return np.asarray(value)


def to_numpy(value: Any) -> np.ndarray:
    """NumPy view or copy of an array or tensor."""
    return _numpy(value)


def _fmt(shape: ShapeSpec) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"


def describe(fields: Mapping[str, Any]) -> str:
    """Short ``name=shape`` summary of the array fields of an object."""
    parts = []
    for key, value in fields.items():
        if is_array(value):
            parts.append(f"{key}={tuple(value.shape)}")
    return ", ".join(parts)
