"""Weight bundles: trained model files with a manifest that records where they came from.

A bundle is a folder::

    manifest.json        name, created, data (dataset and its settings), configs, metrics,
                         files: {relative path: sha256}
    <model files>        safetensors weights and JSON configs (never pickles)

Model files are untrusted input: :func:`open_bundle` checks that every file listed in the
manifest exists and has the recorded sha256 before anything is loaded, and refuses files that
are not safetensors/JSON. Bundles are named in configs by path or by an asset URI such as
``builtin://weights/disp-v1`` that a plugin resolves (``dmap_resolve_asset`` hook).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Mapping

from dmap.errors import ModelFileError

MANIFEST = "manifest.json"
ALLOWED_SUFFIXES = (".safetensors", ".json")


def sha256_of(path: str | os.PathLike) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass(frozen=True)
class Bundle:
    """An opened, verified bundle.

    Attributes:
        root: the bundle folder.
        manifest: the parsed ``manifest.json``.
    """

    root: Path
    manifest: Mapping[str, Any]

    def path(self, name: str) -> Path:
        """Path of a file listed in the manifest (raises if it is not listed)."""
        if name not in self.manifest.get("files", {}):
            listed = ", ".join(sorted(self.manifest.get("files", {}))) or "(none)"
            raise ModelFileError(f"bundle {self.root} has no file {name!r}; it lists: {listed}")
        return self.root / name

    def has(self, name: str) -> bool:
        return name in self.manifest.get("files", {})


def write_bundle(out_dir: str | os.PathLike, files: Mapping[str, str | os.PathLike], manifest: Mapping[str, Any]) -> Path:
    """Copy ``files`` (bundle-relative name -> source path) into a new bundle, atomically.

    Args:
        out_dir: the bundle folder to create (replaced if it exists).
        files: what to include; names must end in ``.safetensors`` or ``.json``.
        manifest: extra manifest entries (``name``, ``data``, ``configs``, ``metrics`` ...).

    Returns:
        The bundle folder.
    """
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        hashes = {}
        for name, src in sorted(files.items()):
            if not name.endswith(ALLOWED_SUFFIXES) or name == MANIFEST or ".." in Path(name).parts:
                raise ModelFileError(f"bundle file {name!r}: only .safetensors and .json files are allowed")
            dst = tmp / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
            hashes[name] = sha256_of(dst)
        data = dict(manifest)
        data.setdefault("created", datetime.now(timezone.utc).isoformat(timespec="seconds"))
        data["files"] = hashes
        (tmp / MANIFEST).write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
        for p in tmp.rglob("*"):
            os.chmod(p, 0o755 if p.is_dir() else 0o644)
        os.chmod(tmp, 0o755)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def open_bundle(location: str | os.PathLike) -> Bundle:
    """Resolve, read and verify a bundle.

    Args:
        location: a folder, or an asset URI resolved through the plugins.

    Raises:
        ModelFileError: missing folder or manifest, a listed file missing, a checksum mismatch, or a
            file type that is not allowed.
    """
    text = str(location)
    if "://" in text:
        from dmap.registry import resolve_asset

        text = resolve_asset(text)
    root = Path(text)
    manifest_path = root / MANIFEST
    if not manifest_path.is_file():
        raise ModelFileError(f"{root} is not a weight bundle (no {MANIFEST}); train one with dmap-train or give its folder")
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"{manifest_path} is not valid JSON ({exc.msg}); the bundle is damaged") from None
    files = manifest.get("files")
    if not isinstance(files, dict) or not files:
        raise ModelFileError(f"{manifest_path} lists no files; the bundle is damaged")
    for name, digest in files.items():
        if not str(name).endswith(ALLOWED_SUFFIXES):
            raise ModelFileError(f"{root}: refusing {name!r}: bundles hold only .safetensors and .json files")
        p = root / name
        if not p.is_file():
            raise ModelFileError(f"{root}: {name} is listed in the manifest but missing")
        if sha256_of(p) != digest:
            raise ModelFileError(f"{root}: {name} does not match its sha256 in the manifest (changed or damaged)")
    return Bundle(root, manifest)
