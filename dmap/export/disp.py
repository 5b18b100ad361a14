"""The networks of a DISP bundle in ONNX: their contracts, export with a parity check, the cache.

Three networks, each with its contract (``docs/onnx.md``), exported by the one writer of
:func:`dmap.export.image.write_onnx`:

* the UV prior ``eps_theta`` (:func:`uv_prior_contract`): ``x_t`` float32 ``(B, 4, R, 2R)`` (the
  network layout of :mod:`dmap.diffusion.layout`: channels x, y, z in the prior's normalised space
  and the mask in {-1, 1}, front panel in columns ``[0, R)``, back in ``[R, 2R)``), ``t`` int64
  ``(B,)`` and, for a class-conditioned prior, ``category`` int64 ``(B,)`` -> ``out`` float32
  ``(B, 4, R, 2R)``, the predicted noise. It runs as an :class:`~dmap.diffusion.denoiser.OnnxDenoiser`
  (:func:`load_uv_prior`), so the guided sampler drives it unchanged (Jacobian-free guidance only);
* the ISP pattern net ``I_Theta`` (:func:`isp_pattern_contract`): ``uv`` float32 ``(N, 2)``, ``z``
  float32 ``(D,)`` and, for a multi-category ISP, ``category`` int64 ``(1,)`` -> ``sdf`` ``(N, 2)``
  and ``logits`` ``(N, 2, L)``;
* the ISP atlas ``A_Phi`` (:func:`isp_atlas_contract`): ``uv``, ``side`` float32 ``(N,)``, ``z``
  (and ``category``) -> ``position`` float32 ``(N, 3)`` metres.

:func:`export_disp_bundle` writes all of a bundle's, :func:`cached_uv_prior` the UV prior on first
use into the ONNX cache of the image models (``dmap.mapping.checkpoint.onnx_cache_dir``).
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from dmap.onnx import OnnxContract, TensorSpec

__all__ = ["UV_PRIOR", "ISP_PATTERN", "ISP_ATLAS", "uv_prior_contract", "isp_pattern_contract",
           "isp_atlas_contract", "export_uv_prior", "uv_prior_parity", "export_isp", "isp_parity",
           "export_disp_bundle", "cached_uv_prior", "load_uv_prior"]

UV_PRIOR = "garment_prior.uv_prior"
ISP_PATTERN = "garment_prior.isp_pattern"
ISP_ATLAS = "garment_prior.isp_atlas"
"""The contracts' stage names (they start the messages of a refused model)."""


# ------------------------------------------------------------------------------- contracts
def uv_prior_contract(resolution: int, categorical: bool) -> OnnxContract:
    """The UV prior's contract at UV resolution ``R`` (module docstring)."""
    r = int(resolution)
    shape = ("B", 4, r, 2 * r)
    inputs = [TensorSpec("x_t", "float32", shape, "noisy UV map, network layout: x, y, z normalised, mask in {-1, 1}; "
                                                  "front columns [0, R), back [R, 2R)"),
              TensorSpec("t", "int64", ("B",), "diffusion timestep of the bundle's schedule, 0..T-1")]
    if categorical:
        inputs.append(TensorSpec("category", "int64", ("B",), "garment category index (dmap.types.CATEGORIES)"))
    return OnnxContract(UV_PRIOR, tuple(inputs), (TensorSpec("out", "float32", shape, "predicted noise eps"),))


def _isp_inputs(latent_dim: int, categorical: bool, side: bool) -> tuple[TensorSpec, ...]:
    inputs = [TensorSpec("uv", "float32", ("N", 2), "pattern points (u, v) in [-1, 1]^2")]
    if side:
        inputs.append(TensorSpec("side", "float32", ("N",), "panel side: +1 front, -1 back"))
    inputs.append(TensorSpec("z", "float32", (int(latent_dim),), "the garment's ISP latent code"))
    if categorical:
        inputs.append(TensorSpec("category", "int64", (1,), "index into the ISP's categories (metadata dmap.isp)"))
    return tuple(inputs)


def isp_pattern_contract(latent_dim: int, num_labels: int, categorical: bool) -> OnnxContract:
    """The ISP pattern net's contract (module docstring)."""
    outputs = (TensorSpec("sdf", "float32", ("N", 2), "signed distance, front and back panel, negative inside"),
               TensorSpec("logits", "float32", ("N", 2, int(num_labels)), "boundary-label logits per panel"))
    return OnnxContract(ISP_PATTERN, _isp_inputs(latent_dim, categorical, False), outputs)


def isp_atlas_contract(latent_dim: int, categorical: bool) -> OnnxContract:
    """The ISP atlas's contract (module docstring)."""
    outputs = (TensorSpec("position", "float32", ("N", 3), "rest position in metres (relative to the anchor joint "
                                                            "for rest_anchor=joint)"),)
    return OnnxContract(ISP_ATLAS, _isp_inputs(latent_dim, categorical, True), outputs)


# ------------------------------------------------------------------------------- wrappers
class _UVPrior(nn.Module):
    def __init__(self, model: Any) -> None:
        super().__init__()
        self.unet = model.unet

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, category: torch.Tensor | None = None) -> torch.Tensor:
        return self.unet(x_t, t, class_labels=category).sample


class _ISPPattern(nn.Module):
    def __init__(self, isp: Any) -> None:
        super().__init__()
        self.isp = isp

    def forward(self, uv: torch.Tensor, z: torch.Tensor, category: torch.Tensor | None = None):
        return self.isp.pattern(uv, z, None if category is None else category.expand(uv.shape[0]))


class _ISPAtlas(nn.Module):
    def __init__(self, isp: Any) -> None:
        super().__init__()
        self.isp = isp

    def forward(self, uv: torch.Tensor, side: torch.Tensor, z: torch.Tensor, category: torch.Tensor | None = None):
        return self.isp.atlas(uv, side, z, None if category is None else category.expand(uv.shape[0]))


def _cpu_float(model: nn.Module) -> nn.Module:
    """An eval-mode float32 CPU copy (the loaded model may sit on CUDA, and stays untouched)."""
    return copy.deepcopy(model).cpu().float().eval()


# ------------------------------------------------------------------------------- the UV prior
def _uv_feeds(cfg: Any, resolution: int, batch: int, seed: int) -> dict[str, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    feeds = {"x_t": torch.randn(batch, 4, resolution, 2 * resolution, generator=gen),
             "t": torch.randint(0, 1000, (batch,), generator=gen)}
    if cfg.num_class_embeds is not None:
        feeds["category"] = torch.randint(0, cfg.num_class_embeds, (batch,), generator=gen)
    return feeds


def export_uv_prior(model: Any, path: str | Path, resolution: int, metadata: dict | None = None) -> Path:
    """Write the UV prior (a :class:`~dmap.diffusion.unet.DenoiserModel`, 4 channels, no
    conditions) as an ONNX file meeting :func:`uv_prior_contract` at ``resolution``.

    Args:
        model: the prior (not changed: a CPU float32 copy is exported).
        path: target ``.onnx`` file (written atomically).
        resolution: the bundle's ``R``.
        metadata: extra ``metadata_props`` (stringified as JSON).
    """
    from dmap.export.image import write_onnx

    cfg = model.config
    props = {"dmap.stage": UV_PRIOR, "dmap.variant": "diffusion", "dmap.unet": json.dumps(cfg.to_dict()),
             "dmap.uv_resolution": str(int(resolution)), **{k: json.dumps(v) for k, v in (metadata or {}).items()}}
    return write_onnx(_UVPrior(_cpu_float(model)), _uv_feeds(cfg, resolution, 1, 0), path, ("out",), props)


def load_uv_prior(path: str | Path, resolution: int, categorical: bool, threads: int = 0) -> Any:
    """An ONNX UV prior as a :class:`~dmap.diffusion.denoiser.OnnxDenoiser`, checked against its contract.

    Raises:
        ModelFileError: a missing or unreadable file, or one that does not meet the contract.
    """
    from dmap.diffusion.denoiser import OnnxDenoiser

    return OnnxDenoiser(path, uv_prior_contract(resolution, categorical), threads)


def uv_prior_parity(model: Any, path: str | Path, resolution: int, batch: int = 2, seed: int = 1) -> float:
    """Max absolute difference of the predicted noise, torch vs onnxruntime, on the same random inputs."""
    cfg = model.config
    net = load_uv_prior(path, resolution, cfg.num_class_embeds is not None)
    feeds = _uv_feeds(cfg, resolution, batch, seed)
    category = feeds.get("category")
    with torch.no_grad():
        ref = _cpu_float(model)(feeds["x_t"], feeds["t"], None, category)
    got = net(feeds["x_t"], feeds["t"], None, category)
    return float(np.abs(got.numpy() - ref.numpy()).max())


# ------------------------------------------------------------------------------- the ISP
def _isp_feeds(isp: Any, n: int, seed: int, side: bool) -> dict[str, torch.Tensor]:
    """``n`` random pattern points, a training latent plus noise and a random category."""
    gen = torch.Generator().manual_seed(seed)
    cfg = isp.config
    feeds = {"uv": torch.rand(n, 2, generator=gen) * 2 - 1}
    if side:
        feeds["side"] = torch.where(torch.rand(n, generator=gen) < 0.5, -1.0, 1.0)
    row = int(torch.randint(0, cfg.num_garments, (1,), generator=gen))
    feeds["z"] = isp.latents.weight[row].detach().float().cpu() + 0.1 * torch.randn(cfg.latent_dim, generator=gen)
    if cfg.conditioning == "embedding":
        feeds["category"] = torch.randint(0, len(cfg.categories), (1,), generator=gen)
    return feeds


def _isp_parts(isp: Any) -> dict[str, tuple[nn.Module, OnnxContract, bool]]:
    cfg = isp.config
    categorical = cfg.conditioning == "embedding"
    model = _cpu_float(isp)
    return {"pattern": (_ISPPattern(model), isp_pattern_contract(cfg.latent_dim, cfg.num_labels, categorical), False),
            "atlas": (_ISPAtlas(model), isp_atlas_contract(cfg.latent_dim, categorical), True)}


def export_isp(isp: Any, out_dir: str | Path, prefix: str = "isp", metadata: dict | None = None) -> dict[str, Path]:
    """Write an ISP's pattern net and atlas (``<prefix>_pattern.onnx``, ``<prefix>_atlas.onnx``).

    Args:
        isp: a :class:`~dmap.isp.networks.ISPModel` (not changed).
        out_dir: the folder.
        prefix: file-name prefix.
        metadata: extra ``metadata_props`` (stringified as JSON).

    Returns:
        ``{"pattern": file, "atlas": file}``.
    """
    from dmap.export.image import write_onnx

    out = {}
    for part, (wrapper, contract, side) in _isp_parts(isp).items():
        feeds = _isp_feeds(isp, 16, 0, side)
        dynamic = {n: {0: "N"} for n in ("uv", "side", "sdf", "logits", "position")
                   if n in feeds or n in {s.name for s in contract.outputs}}
        props = {"dmap.stage": contract.stage, "dmap.isp": json.dumps(isp.config.to_dict()),
                 **{k: json.dumps(v) for k, v in (metadata or {}).items()}}
        out[part] = write_onnx(wrapper, feeds, Path(out_dir) / f"{prefix}_{part}.onnx",
                               tuple(s.name for s in contract.outputs), props, dynamic)
    return out


def isp_parity(isp: Any, part: str, path: str | Path, n: int = 4096, seed: int = 1) -> float:
    """Max absolute difference of every output of the ISP's ``part`` (``pattern`` or ``atlas``),
    torch vs onnxruntime, on ``n`` random points (a point count other than the export's)."""
    from dmap.onnx import load_session, run_session

    wrapper, contract, side = _isp_parts(isp)[part]
    session = load_session(path, contract)
    feeds = _isp_feeds(isp, n, seed, side)
    with torch.no_grad():
        ref = wrapper(*feeds.values())
    ref = ref if isinstance(ref, tuple) else (ref,)
    got = run_session(session, contract, {k: v.numpy() for k, v in feeds.items()})
    return max(float(np.abs(g - r.numpy()).max()) for g, r in zip(got, ref))


# ------------------------------------------------------------------------------- a bundle
def export_disp_bundle(bundle: str, out_dir: str | Path | None = None, tolerance: float = 1e-4,
                       log: Callable[[str], None] = print) -> dict:
    """Export every network of a DISP bundle, each checked for parity with torch.

    Writes ``uv_prior.onnx`` and, per ISP file of the bundle, ``isp_pattern.onnx`` and
    ``isp_atlas.onnx`` (``isp_<category>_...`` for a bundle with one ISP per category).

    Args:
        bundle: a bundle folder or asset URI (verified before loading).
        out_dir: where the files go (default: the bundle folder).
        tolerance: largest accepted parity error.
        log: receives one line per file.

    Returns:
        ``{file name: {"stage", "parity", "sha256"}}`` (also written to ``export.json``,
        :func:`dmap.export.bundle.write_record`).

    Raises:
        ModelFileError: no bundle there, or a damaged one.
        NumericalError: a parity above ``tolerance`` (that file is removed).
    """
    from dmap.disp.bundle import load_disp_weights, sha256_of
    from dmap.export.bundle import write_record
    from dmap.export.image import keep_within

    weights = load_disp_weights(bundle, "cpu")
    out = Path(out_dir) if out_dir else weights.root
    record = {}

    def keep(path: Path, stage: str, err: float) -> None:
        keep_within(path, err, stage, tolerance)
        record[path.name] = {"stage": stage, "parity": err, "sha256": sha256_of(path)}
        log(f"{path}: parity {err:.2e}")

    source = {"dmap.source": str(weights.root)}
    path = export_uv_prior(weights.prior, out / "uv_prior.onnx", weights.resolution, source)
    keep(path, UV_PRIOR, uv_prior_parity(weights.prior, path, weights.resolution))
    isps = {id(m): m for m in weights.isp.models.values()}.values()
    for isp in isps:
        prefix = "isp" if len(isps) == 1 else f"isp_{'_'.join(isp.config.categories)}"
        for part, path in export_isp(isp, out, prefix, source).items():
            keep(path, ISP_PATTERN if part == "pattern" else ISP_ATLAS, isp_parity(isp, part, path))
    write_record(out, record)
    return record


def cached_uv_prior(weights: Any, tolerance: float = 1e-4) -> Path:
    """The ONNX form of a loaded bundle's UV prior, exported into the ONNX cache on first use.

    The file is named by the sha256 of the prior's weights (a changed bundle is exported again) and
    kept only if its parity with torch is within ``tolerance``.

    Args:
        weights: a :class:`~dmap.disp.bundle.DISPWeights` with its torch prior.

    Raises:
        NumericalError: the export differs from torch by more than ``tolerance``.
    """
    from dmap.disp.bundle import sha256_of
    from dmap.export.image import keep_within
    from dmap.mapping.checkpoint import onnx_cache_dir

    digest = sha256_of(weights.root / "prior" / "model.safetensors")[:16]
    path = onnx_cache_dir() / f"uv_prior-{digest}-r{int(weights.resolution)}.onnx"
    if not path.is_file():  # checked under a name of this process's, then moved into place
        tmp = export_uv_prior(weights.prior, path.with_name(f".{path.stem}.{os.getpid()}.onnx"), weights.resolution,
                              {"dmap.source": str(weights.root)})
        keep_within(tmp, uv_prior_parity(weights.prior, tmp, weights.resolution), UV_PRIOR, tolerance)
        tmp.replace(path)
    return path
