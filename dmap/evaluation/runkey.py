"""The run key: which reconstruction produced a folder of results.

The key is the sha256 of the composed reconstruction config (every stage's settings, the pipeline's,
the seed) in which every weight location is replaced by the sha256 of what it points to. Left out:
what chooses the samples and the output (:data:`UNKEYED`) and settings that change the speed but
not the result (:data:`SPEED_ONLY`). Two runs with equal keys compute the same reconstructions, so
their per-sample results may be merged; a changed setting or a retrained bundle changes the key.
A weight location is hashed by content: a bundle folder with a manifest by the manifest (it holds
every file's sha256 and ``dmap.disp.bundle.open_bundle`` checks them on load), another folder by
its files, a file by itself; a bundle moved elsewhere keeps its key.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

UNKEYED = ("data", "split", "categories", "per_category", "title", "output_dir", "shard", "num_shards",
           "report_only", "overwrite", "input", "paths", "hydra")
"""Top-level keys of the ``evaluate`` config that choose the samples, the output or the run mode."""

SPEED_ONLY = ("threads", "progress")
"""Setting names (at any depth) that change the speed or the console output, not the result (the
thread count moves the refiners' results in the last digits: their torch reductions sum in another
order; ``docs/evaluation.md``)."""

_LOCATION_NAME = re.compile(r"(weights|model|path|onnx|bundle|checkpoint)", re.IGNORECASE)


@dataclass(frozen=True)
class RunKey:
    """The key of a run and what it was computed from.

    Attributes:
        digest: hex sha256 of the keyed settings.
        settings: the keyed config, weight locations replaced by ``sha256:<hex>``.
        weights: ``{dotted setting: {"location": given value, "path": resolved path, "sha256": hex
            or None}}`` for every weight location of the config.
    """

    digest: str
    settings: dict
    weights: dict = field(default_factory=dict)

    @property
    def short(self) -> str:
        """The first 12 hex digits (how messages and tables name the key)."""
        return self.digest[:12]

    def to_json(self) -> dict:
        """The key as ``run.json`` stores it."""
        return {"run_key": self.digest, "settings": self.settings, "weights": self.weights}


def keyed_settings(cfg: Any) -> dict:
    """The reconstruction part of a composed ``evaluate`` (or ``reconstruct``) config, resolved.

    Args:
        cfg: an OmegaConf config or a plain mapping.
    """
    from omegaconf import OmegaConf

    out = {}
    for key in cfg:
        if key in UNKEYED:
            continue
        node = cfg[key]
        out[key] = OmegaConf.to_container(node, resolve=True, enum_to_str=True) if OmegaConf.is_config(node) else node
    return _drop_speed_only(out)


def _drop_speed_only(node: Any) -> Any:
    if isinstance(node, Mapping):
        return {str(k): _drop_speed_only(v) for k, v in node.items() if k not in SPEED_ONLY}
    if isinstance(node, (list, tuple)):
        return [_drop_speed_only(v) for v in node]
    return node


def weight_locations(settings: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """``{dotted key: value}`` of every non-empty string setting that names weights: a value with a
    URI scheme (``builtin://...``) or a setting whose name says weights, model, path, onnx, bundle
    or checkpoint and whose value is an existing path."""
    out = {}
    for key, value in settings.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(weight_locations(value, dotted + "."))
        elif isinstance(value, str) and value:
            if "://" in value or (_LOCATION_NAME.search(str(key)) and Path(value).exists()):
                out[dotted] = value
    return out


def weight_digest(location: str) -> tuple[str | None, str | None]:
    """``(resolved path, sha256)`` of a weight location; ``(None, None)`` where it cannot be resolved
    or read (the stage that loads it reports that)."""
    from dmap.evaluation.samples import content_digest

    text = location
    if "://" in text:
        from dmap.registry import resolve_asset

        try:
            text = resolve_asset(text)
        except Exception:  # an unknown scheme or asset: the stage's own message is the better one
            return None, None
    path = Path(text)
    manifest = path / "manifest.json"
    digest = content_digest(manifest if manifest.is_file() else path)
    return (str(path.resolve()) if digest else None), digest


def run_key(cfg: Any) -> RunKey:
    """The run key of a composed ``evaluate`` config (see the module's docstring)."""
    settings = keyed_settings(cfg)
    weights = {}
    for dotted, location in weight_locations(settings).items():
        path, digest = weight_digest(location)
        weights[dotted] = {"location": location, "path": path, "sha256": digest}
        if digest is not None:
            _set(settings, dotted, f"sha256:{digest}")
    text = json.dumps(settings, sort_keys=True, separators=(",", ":"), default=str)
    return RunKey(hashlib.sha256(text.encode()).hexdigest(), settings, weights)


def _set(tree: dict, dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    for p in parents:
        tree = tree[p]
    tree[leaf] = value


def differences(a: Mapping[str, Any], b: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two keyed settings (added and removed ones too)."""
    out = []
    for key in sorted(set(a) | set(b), key=str):
        dotted = f"{prefix}{key}"
        va, vb = a.get(key), b.get(key)
        if isinstance(va, Mapping) and isinstance(vb, Mapping):
            out += differences(va, vb, dotted + ".")
        elif va != vb:
            out.append(dotted)
    return out
