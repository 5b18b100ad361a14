"""A tree of dmap's dataclasses (observations, garments, bodies) in one ``.npz`` file, without pickle.

:func:`save_tree` writes every NumPy array of the tree as an array of the archive and the rest (the
dataclass types by name, dicts, lists, tuples, numbers, strings) as JSON beside them;
:func:`load_tree` rebuilds the tree with ``allow_pickle=False`` and constructs only dataclasses
defined in ``dmap`` modules, so a file can name no other code to run. For caches of intermediate
results (``dmap.refine.measure``), not a format for exchange: a file names the classes of the
version that wrote it.
"""

from __future__ import annotations

import dataclasses
import importlib
import io
import json
import os
from enum import Enum
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from dmap.errors import InputError

__all__ = ["save_tree", "load_tree", "storable"]

FORMAT = "dmap.tree/1"
_TREE_KEY = "__tree__"


def save_tree(path: str | os.PathLike, tree: Any) -> Path:
    """Write ``tree`` to ``path`` (an ``.npz``; through a temporary file and a rename).

    Raises:
        TypeError: a value that is none of dataclass, enum, mapping, list, tuple, NumPy array or
            scalar, number, string, ``None``, or an array of Python objects.
    """
    from dmap.evaluation.store import write_atomic

    arrays: dict[str, np.ndarray] = {}
    encoded = {"format": FORMAT, "tree": _encode(tree, arrays)}
    buffer = io.BytesIO()
    np.savez(buffer, **{_TREE_KEY: np.frombuffer(json.dumps(encoded).encode(), np.uint8)}, **arrays)
    return write_atomic(path, buffer.getvalue())


def load_tree(path: str | os.PathLike) -> Any:
    """The tree :func:`save_tree` wrote to ``path``.

    Raises:
        InputError: the file is not such a tree, or names a type that is not a dmap dataclass or enum.
    """
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: archive[key] for key in archive.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{path} is not a readable .npz tree ({' '.join(str(exc).split())})") from None
    try:
        encoded = json.loads(bytes(arrays.pop(_TREE_KEY)).decode())
    except (KeyError, ValueError):
        raise InputError(f"{path} holds no dmap tree; it was not written by dmap.treefile.save_tree") from None
    if encoded.get("format") != FORMAT:
        raise InputError(f"{path} is a tree of format {encoded.get('format')!r}, this dmap reads {FORMAT!r}")
    return _decode(encoded["tree"], arrays, path)


def storable(value: Any) -> bool:
    """Whether :func:`save_tree` can store ``value`` (diagnostics may hold live objects, e.g. a
    guidance; a cache leaves those out)."""
    try:
        _encode(value, {})
    except TypeError:
        return False
    return True


def _encode(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise TypeError("cannot store an array of Python objects")
        key = f"a{len(arrays)}"
        arrays[key] = value
        return {"array": key}
    if isinstance(value, Enum):
        return {"enum": _type_name(type(value)), "value": _encode(value.value, arrays)}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {f.name: _encode(getattr(value, f.name), arrays) for f in dataclasses.fields(value) if f.init}
        return {"dataclass": _type_name(type(value)), "fields": fields}
    if isinstance(value, Mapping):
        return {"mapping": [[_encode(k, arrays), _encode(v, arrays)] for k, v in value.items()]}
    if isinstance(value, tuple):
        return {"tuple": [_encode(v, arrays) for v in value]}
    if isinstance(value, list):
        return [_encode(v, arrays) for v in value]
    raise TypeError(f"cannot store a {type(value).__module__}.{type(value).__qualname__}")


def _decode(value: Any, arrays: Mapping[str, np.ndarray], path: Any) -> Any:
    if isinstance(value, list):
        return [_decode(v, arrays, path) for v in value]
    if not isinstance(value, dict):
        return value
    if "array" in value:
        return arrays[value["array"]]
    if "tuple" in value:
        return tuple(_decode(v, arrays, path) for v in value["tuple"])
    if "mapping" in value:
        return {_decode(k, arrays, path): _decode(v, arrays, path) for k, v in value["mapping"]}
    if "enum" in value:
        return _dmap_type(value["enum"], path)(_decode(value["value"], arrays, path))
    cls = _dmap_type(value["dataclass"], path)
    return cls(**{k: _decode(v, arrays, path) for k, v in value["fields"].items()})


def _type_name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


def _dmap_type(name: str, path: Any) -> type:
    """The dataclass or enum ``module:qualname`` of a dmap module (a file names no other type)."""
    module, _, qualname = str(name).partition(":")
    if not (module == "dmap" or module.startswith("dmap.")) or not qualname:
        raise InputError(f"{path} names the type {name!r}; a tree holds only dmap's own dataclasses")
    try:
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError):
        raise InputError(f"{path} names the type {name!r}, which this dmap does not have") from None
    if not isinstance(obj, type) or not (dataclasses.is_dataclass(obj) or issubclass(obj, Enum)):
        raise InputError(f"{path} names {name!r}, which is neither a dataclass nor an enum")
    return obj
