"""dmap.treefile: dataclass trees in an .npz without pickle (the caches of dmap.refine.measure)."""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path

import numpy as np
import pytest

from dmap.errors import InputError
from dmap.treefile import load_tree, save_tree

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
    if dataclasses.is_dataclass(a):
        return type(a) is type(b) and all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return a == b


def test_observations_and_a_garment_come_back_as_they_were(tmp_path):
    from dmap.io import load_context
    from dmap.testing import oracle_pipeline

    result = oracle_pipeline().run(load_context(FIXTURE / "shirt" / "000000.npz"))
    record = {"sample": "shirt/000000", "observations": result.observations, "prior": result.prior,
              "prior_seconds": 1.5, "pair": (1, "a"), 3: None}
    path = save_tree(tmp_path / "record.npz", record)
    back = load_tree(path)
    assert _same(back, record)
    assert back["observations"].body.camera == result.observations.body.camera
    assert not list(tmp_path.glob("*.partial*"))


def _tree_file(path: Path, tree: dict) -> Path:
    buffer = io.BytesIO()
    np.savez(buffer, __tree__=np.frombuffer(json.dumps({"format": "dmap.tree/1", "tree": tree}).encode(), np.uint8))
    path.write_bytes(buffer.getvalue())
    return path


def test_a_file_that_names_other_code_or_holds_pickles_is_refused(tmp_path):
    outside = _tree_file(tmp_path / "outside.npz", {"dataclass": "subprocess:Popen", "fields": {"args": "true"}})
    with pytest.raises(InputError, match="only dmap's own dataclasses"):
        load_tree(outside)
    function = _tree_file(tmp_path / "function.npz", {"dataclass": "dmap.treefile:save_tree", "fields": {}})
    with pytest.raises(InputError, match="neither a dataclass nor an enum"):
        load_tree(function)
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, __tree__=np.array([{"a": 1}], dtype=object))  # an object array is a pickle inside
    with pytest.raises(InputError, match="not a readable .npz tree"):
        load_tree(pickled)
    plain = tmp_path / "plain.npz"
    np.savez(plain, x=np.zeros(3))
    with pytest.raises(InputError, match="holds no dmap tree"):
        load_tree(plain)
    with pytest.raises(TypeError, match="cannot store a builtins.set"):
        save_tree(tmp_path / "set.npz", {"s": {1, 2}})
