"""The DISP weight bundle: its format, the verified container, the reader and the writer.

A bundle is a folder of trained model files with a manifest that records where they came from::

    manifest.json                      name, format, version, created, contains (["isp", "prior"]),
                                       data (dataset and its settings), configs, metrics, one entry
                                       per part, files: {relative path: sha256}
    isp.safetensors, isp.json          ISP (dmap.isp.networks.save_isp), covering >= 1 category;
                                       or isp/<category>.safetensors + .json, one per category
    prior/model.safetensors            the UV prior (dmap.diffusion.unet.save_denoiser)
    prior/config.json                  its UNetConfig + metadata ("schedule", "normaliser",
                                       "frame": "world" (default) or "body", "target": "position"
                                       (default) or "residual", "skinning" of a residual prior, ...)
    prior/normaliser.json              optional; read before the metadata: either the
                                       UVNormaliser dict or {"normaliser": ..., "uv_resolution": R,
                                       "schedule": ...}

The UV resolution ``R`` of the bundle is ``uv_resolution`` (or ``resolution``) of
``prior/normaliser.json``, else of the prior's metadata, else the height of the UNet's
``sample_size`` ``(R, 2R)``.

Model files are untrusted input: :func:`open_bundle` checks that every file listed in the manifest
exists and has the recorded sha256 before anything is loaded, and refuses files that are not
safetensors/JSON (never pickles). Bundles are named in configs by path or by an asset URI such as
``builtin://weights/disp-v4`` that a plugin resolves (``dmap_resolve_asset`` hook).

Reading: :func:`load_isp_weights` (the ISP alone, for the rest garment) and
:func:`load_disp_weights` (ISP and prior). Writing: :func:`isp_part`, :func:`prior_part` and
:func:`part_from_bundle` describe the parts, :func:`write_disp_bundle` writes them atomically
(``dmap-train task=bundle``, ``docs/training.md``). This module imports torch only when a model is
loaded or converted.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from enum import Enum
from pathlib import Path
from typing import Any, Mapping, Sequence

from dmap.errors import ConfigError, InputError, ModelFileError

__all__ = [
    "MANIFEST", "ALLOWED_SUFFIXES", "BUNDLE_FORMAT", "Bundle", "sha256_of", "open_bundle", "write_bundle",
    "ISPWeights", "DISPWeights", "load_isp_weights", "load_disp_weights",
    "BundlePart", "isp_part", "prior_part", "part_from_bundle", "write_disp_bundle",
]

MANIFEST = "manifest.json"
ALLOWED_SUFFIXES = (".safetensors", ".json")
BUNDLE_FORMAT = "dmap.disp-bundle"
PRIOR_FILES = ("prior/model.safetensors", "prior/config.json")


# ------------------------------------------------------------------------------- the container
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
        """Whether the manifest lists ``name``."""
        return name in self.manifest.get("files", {})


def write_bundle(out_dir: str | os.PathLike, files: Mapping[str, str | os.PathLike],
                 manifest: Mapping[str, Any]) -> Path:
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


# ------------------------------------------------------------------------------- the reader
@dataclass
class ISPWeights:
    """The ISP models of a bundle.

    Attributes:
        root: the bundle folder.
        models: category -> ``dmap.isp.networks.ISPModel`` (eval mode); one model may serve several
            categories.
    """

    root: Path
    models: dict

    @property
    def categories(self) -> tuple[str, ...]:
        """The categories an ISP covers, in ``dmap.types.CATEGORIES`` order."""
        from dmap.types import CATEGORIES

        return tuple(c for c in CATEGORIES if c in self.models)

    def model(self, category: str) -> tuple[Any, str | None]:
        """The category's ISP and the category argument its calls take (``None`` for a
        one-category ISP).

        Raises:
            InputError: no ISP of the bundle covers ``category``.
        """
        isp = self.models.get(category)
        if isp is None:
            raise InputError(f"the ISP of the DISP weights at {self.root} does not cover category {category!r}; "
                             f"it covers: {', '.join(self.categories)}")
        return isp, (category if len(isp.config.categories) > 1 else None)


@dataclass
class DISPWeights:
    """The loaded networks of a DISP bundle.

    Attributes:
        root: the bundle folder.
        isp: the ISP models (:class:`ISPWeights`).
        prior: the UV prior (``dmap.diffusion.unet.DenoiserModel``, eval mode).
        normaliser: the prior's ``UVNormaliser``.
        schedule: the prior's ``NoiseSchedule``.
        resolution: ``R`` of the UV maps the prior was trained on.
        categories: categories the bundle covers (ISP, prior and normaliser all know them).
        frame: where the prior sees garments, ``"world"`` (metadata without ``frame``) or
            ``"body"`` (``dmap.geometry.frames``).
        target: what the prior's maps hold, ``"position"`` (metadata without ``target``) or
            ``"residual"`` (positions minus the rest garment skinned to the body; body frame).
        skinning: ``{"k", "smoothing"}`` of a residual prior's skinning (as it was trained).
    """

    root: Path
    isp: ISPWeights
    prior: Any
    normaliser: Any
    schedule: Any
    resolution: int
    categories: tuple[str, ...]
    frame: str = "world"
    target: str = "position"
    skinning: dict | None = None


def _missing_weights(location: Any) -> ModelFileError:
    return ModelFileError(f"no DISP weights at {location}: train them with dmap-train (docs/training.md) "
                          "or set garment_prior.weights=<folder>")


def _open_disp_bundle(location: str | os.PathLike) -> Bundle:
    """:func:`open_bundle` with a one-line pointer to dmap-train when there is no bundle."""
    text = str(location)
    if "://" in text:
        from dmap.registry import resolve_asset

        try:
            text = resolve_asset(text)
        except ConfigError:
            raise _missing_weights(location) from None
    root = Path(text)
    if not (root / MANIFEST).is_file():
        raise _missing_weights(location if "://" in str(location) else root)
    return open_bundle(root)  # verifies every sha256 before anything is loaded


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ModelFileError(f"{path}: not readable JSON ({exc})") from None


def _load_isp_models(bundle: Bundle, device: str) -> ISPWeights:
    """The bundle's ISP: one file for all its categories, or one per category."""
    from dmap.isp.networks import load_isp

    root = bundle.root
    files = sorted(bundle.manifest.get("files", {}))
    isp_files = (["isp.safetensors"] if "isp.safetensors" in files else
                 [f for f in files if f.startswith("isp/") and f.endswith(".safetensors")])
    if not isp_files:
        raise ModelFileError(f"{root}: the bundle has no ISP model (isp.safetensors + isp.json)")
    models: dict = {}
    for name in isp_files:
        cfg_name = name[: -len(".safetensors")] + ".json"
        if not bundle.has(cfg_name):
            raise ModelFileError(f"{root}: {name} has no {cfg_name} listed in the manifest")
        try:
            model = load_isp(bundle.path(name), map_location=device)
        except ModelFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - an untrusted file: report it in one line
            raise ModelFileError(f"{root / name}: cannot load the ISP model: {exc}") from None
        for c in model.config.categories:
            models.setdefault(c, model)
    for m in {id(m): m for m in models.values()}.values():
        m.to(device).eval()
    return ISPWeights(root, models)


def load_isp_weights(location: str | os.PathLike, device: str = "cpu") -> ISPWeights:
    """Open, verify and load the ISP of a DISP bundle (the UV prior is verified, not loaded).

    Args:
        location: a folder or an asset URI.
        device: torch device for the networks.

    Raises:
        ModelFileError: no bundle there (one line pointing to dmap-train), a checksum mismatch, a
            file missing or not matching its config.
    """
    return _load_isp_models(_open_disp_bundle(location), device)


def _bundle_resolution(root: Path, extra: Mapping[str, Any], meta: Mapping[str, Any], unet: Any) -> int:
    """``R`` of the bundle (module docstring), checked against the UNet's downsampling."""
    res = None
    for src in (extra, meta):
        for key in ("uv_resolution", "resolution"):
            if res is None and isinstance(src.get(key), int):
                res = int(src[key])
    if res is None:  # sample_size is informative only: used when nothing else records R
        height, width = (int(s) for s in unet.sample_size)
        if width != 2 * height:
            raise ModelFileError(f"{root / 'prior'}: no uv_resolution recorded and the UNet sample_size "
                                 f"{(height, width)} is not (R, 2R)")
        res = height
    if res % unet.downsample_factor:
        raise ModelFileError(f"{root / 'prior'}: UV resolution {res} is not divisible by the UNet's "
                             f"downsampling factor {unet.downsample_factor}")
    return res


def load_disp_weights(location: str | os.PathLike, device: str = "cpu") -> DISPWeights:
    """Open, verify and load a DISP bundle (layout in the module docstring).

    Args:
        location: a folder or an asset URI.
        device: torch device for the networks.

    Returns:
        The loaded weights.

    Raises:
        ModelFileError: no bundle there (one line pointing to dmap-train), a checksum mismatch, a
            file missing or not matching its config.
    """
    bundle = _open_disp_bundle(location)
    root = bundle.root

    import torch

    from dmap.diffusion.normaliser import UVNormaliser
    from dmap.diffusion.schedule import NoiseSchedule, ScheduleConfig
    from dmap.diffusion.unet import load_denoiser
    from dmap.geometry.frames import FRAMES, PRIOR_TARGETS
    from dmap.types import CATEGORIES

    isp = _load_isp_models(bundle, device)

    # The UV prior and its normalisation.
    for name in PRIOR_FILES:
        bundle.path(name)  # listed (hence verified) or a one-line error
    try:
        prior, meta = load_denoiser(root / "prior", map_location=device)
    except (FileNotFoundError, ValueError, TypeError) as exc:
        raise ModelFileError(f"{root / 'prior'}: cannot load the UV prior: {exc}") from None
    cfg = prior.config
    if cfg.in_channels != 4 or cfg.out_channels != 4 or cfg.cond_channels != 0:
        raise ModelFileError(f"{root / 'prior'}: the UV prior must map 4 channels to 4 with no condition, "
                             f"got in={cfg.in_channels}, out={cfg.out_channels}, cond={cfg.cond_channels}")
    extra: dict = {}
    if bundle.has("prior/normaliser.json"):
        extra = _read_json(bundle.path("prior/normaliser.json"))
        if not isinstance(extra, dict):
            raise ModelFileError(f"{root}/prior/normaliser.json: expected a JSON object")
    norm_dict = (extra if "centre" in extra else extra.get("normaliser")) or meta.get("normaliser")
    if not isinstance(norm_dict, dict):
        raise ModelFileError(f"{root / 'prior'}: no UV normaliser (prior/normaliser.json or the "
                             "'normaliser' metadata of prior/config.json)")
    try:
        normaliser = UVNormaliser.from_dict(norm_dict)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{root / 'prior'}: invalid UV normaliser: {exc}") from None
    sched = extra.get("schedule", meta.get("schedule"))
    try:
        schedule = NoiseSchedule(ScheduleConfig.from_dict(sched) if sched else None)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{root / 'prior'}: invalid noise schedule: {exc}") from None
    res = _bundle_resolution(root, extra, meta, cfg)

    n_norm = len(normaliser.scale)
    n_cls = cfg.num_class_embeds
    cats = tuple(c for c in isp.categories if CATEGORIES.index(c) < n_norm
                 and (n_cls is None or CATEGORIES.index(c) < n_cls))
    if not cats:
        raise ModelFileError(f"{root}: the ISP model ({sorted(isp.models)}) and the UV prior share no garment category")
    frame = meta.get("frame", "world")
    if frame not in FRAMES:
        raise ModelFileError(f"{root / 'prior'}: metadata frame={frame!r} is not one of {', '.join(FRAMES)}")
    target = meta.get("target", "position")
    if target not in PRIOR_TARGETS:
        raise ModelFileError(f"{root / 'prior'}: metadata target={target!r} is not one of {', '.join(PRIOR_TARGETS)}")
    skinning = None
    if target == "residual":
        skinning = meta.get("skinning")
        if (frame != "body" or not isinstance(skinning, dict)
                or not all(isinstance(skinning.get(k), int) for k in ("k", "smoothing"))):
            raise ModelFileError(f"{root / 'prior'}: a residual prior needs frame=body and integer skinning "
                                 f"k and smoothing in its metadata, got frame={frame!r}, skinning={skinning!r}")
    prior.to(torch.device(device)).eval()
    return DISPWeights(root, isp, prior, normaliser, schedule, res, cats, frame, target, skinning)


# ------------------------------------------------------------------------------- the writer
@dataclass
class BundlePart:
    """One part of a new bundle (``isp`` or ``prior``): its files and what the manifest says of it.

    Attributes:
        name: ``"isp"`` or ``"prior"``.
        files: bundle-relative name -> source file.
        entry: the part's own manifest entry (``manifest[name]``).
        records: ``configs`` and ``metrics`` of the part, each present only when known.
        data: the data record of the samples it was trained on (``None``: unknown).
        float16: store its ``.safetensors`` files in float16 (cast back to float32 on loading).
    """

    name: str
    files: dict
    entry: dict
    records: dict = field(default_factory=dict)
    data: Any = None
    float16: bool = False


def portable_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies inside it (no user paths in a
    shipped manifest), else absolute."""
    full = Path(path).resolve()
    try:
        return str(full.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(full)


def isp_part(weights: Path, config: Path, *, step: int, run: Path, run_config: Mapping[str, Any] | None,
             metrics: Any, data: Any) -> BundlePart:
    """The ISP of a training run as a bundle part.

    Args:
        weights, config: the ISP checkpoint (``save_isp`` format).
        step: its training step.
        run: the run folder (recorded, relative to the working directory when inside it).
        run_config: the run's recorded ISP settings (the ``isp`` entry of its config), if any.
        metrics: its metrics at ``step``.
        data: its data record.
    """
    from dmap.isp.networks import load_isp

    model = load_isp(weights)
    isp_cfg = dict(run_config or {})
    isp_cfg["model"] = model.config.to_dict()  # with num_garments filled in
    entry = {"weights": "isp.safetensors", "config": "isp.json", "step": step, "run": portable_path(run),
             "categories": list(model.config.categories), "conditioning": model.config.conditioning,
             "num_garments": model.config.num_garments, "data_sha256": (data or {}).get("sha256")}
    return BundlePart("isp", {"isp.safetensors": weights, "isp.json": config}, entry,
                      {"configs": isp_cfg, "metrics": metrics}, data)


def prior_part(checkpoint: Path, weights_file: str, *, ema: bool, dtype: str, step: int, run: Path,
               run_config: Any, metrics: Any, data: Any) -> BundlePart:
    """The UV prior of a training run as a bundle part.

    Args:
        checkpoint: the checkpoint folder (``save_denoiser`` format).
        weights_file: the weights in it to bundle (the EMA or the raw weights).
        ema: whether ``weights_file`` holds the EMA weights.
        dtype: ``"float32"`` or ``"float16"``, the stored precision.
        step, run, run_config, metrics, data: as :func:`isp_part` (``run_config``: the run's whole
            recorded config).

    Raises:
        ModelFileError: the checkpoint does not load.
    """
    from dmap.diffusion.unet import load_denoiser

    try:
        _, meta = load_denoiser(checkpoint, weights_file=weights_file)
    except (ValueError, FileNotFoundError) as exc:
        raise ModelFileError(f"{checkpoint}: {exc}") from None
    entry = {"weights": PRIOR_FILES[0], "config": PRIOR_FILES[1],
             "weights_source": "ema" if ema else "raw", "step": step, "dtype": dtype,
             "run": portable_path(run),
             "normaliser": "prior/config.json: metadata.normaliser (UVNormaliser.to_dict)",
             "uv_resolution": meta.get("uv_resolution"),
             "schedule": meta.get("schedule"), "objective": meta.get("objective"),
             "categories": meta.get("categories"), "layout": meta.get("layout"),
             "data_sha256": (data or {}).get("sha256")}
    files = {PRIOR_FILES[0]: checkpoint / weights_file, PRIOR_FILES[1]: checkpoint / "config.json"}
    return BundlePart("prior", files, entry, {"configs": run_config, "metrics": metrics}, data,
                      float16=dtype == "float16")


def part_from_bundle(location: str | os.PathLike, part: str) -> BundlePart:
    """The ``isp`` or ``prior`` of a verified existing bundle as a part of a new one: its files,
    configs, metrics and data record, and a ``from_bundle`` entry naming where it came from.

    Raises:
        InputError: the bundle holds no such part.
    """
    src = open_bundle(location)
    m = src.manifest
    if part not in m.get("contains", []):
        raise InputError(f"bundle {src.root} holds no {part} (it contains {', '.join(m.get('contains', [])) or 'nothing'}); "
                         f"give a bundle with one or bundle.{part}_run=<run folder>")
    names = [n for n in m["files"] if (n.startswith("prior/") if part == "prior" else n.startswith("isp."))]
    records = {key: m[key][part] for key in ("configs", "metrics") if part in m.get(key, {})}
    entry = dict(m.get(part) or {}, from_bundle={"name": m.get("name"), "path": portable_path(src.root),
                                                 "files": {n: m["files"][n] for n in names}})
    record = dict(m.get("data") or {})
    own = record.pop("prior", None)  # a bundle keeps the prior's data record here when it differs
    return BundlePart(part, {n: src.path(n) for n in names}, entry, records,
                      own if part == "prior" and own else record)


def _half_copy(path: Path, out: Path) -> Path:
    """A float16 copy of a safetensors file, written beside the bundle folder (removed after)."""
    from safetensors.torch import load_file, save_file

    tensors = {k: (v.half() if v.is_floating_point() else v) for k, v in load_file(str(path)).items()}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.half-{path.stem}.safetensors"
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))
    return tmp


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=lambda o: o.value if isinstance(o, Enum) else str(o)))


def write_disp_bundle(out: str | os.PathLike, name: str, parts: Sequence[BundlePart]) -> Bundle:
    """Write a DISP bundle of ``parts`` atomically and return it, verified.

    The manifest's ``data`` is the first part's record; when two parts were trained on different
    sample lists, ``data["prior"]`` holds the prior's.
    """
    out = Path(out)
    files: dict[str, Path] = {}
    manifest: dict[str, Any] = {"name": name, "format": BUNDLE_FORMAT, "version": 1, "contains": [],
                                "configs": {}, "metrics": {}}
    try:
        for part in parts:
            for rel, src in part.files.items():
                files[rel] = _half_copy(Path(src), out) if part.float16 and rel.endswith(".safetensors") else src
            manifest["contains"].append(part.name)
            for key, value in part.records.items():
                manifest[key][part.name] = value
            manifest[part.name] = part.entry
        records = [p.data for p in parts if p.data]
        manifest["data"] = dict(records[0]) if records else {}
        if len(records) == 2 and records[0]["sha256"] != records[1]["sha256"]:
            manifest["data"]["prior"] = records[1]  # the prior's own, different sample list
        write_bundle(out, files, _jsonable(manifest))
    finally:
        for tmp in out.parent.glob(f".{out.name}.half-*.safetensors"):
            tmp.unlink()
    return open_bundle(out)
