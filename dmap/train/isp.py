"""Training of the Implicit Sewing Pattern model (auto-decoder, Li et al. 2023).

Per step, for a batch of garments:

* SDF loss: L1 between clamped predicted and clamped exact signed distances (``dmap.isp.sdf``) of
  both panels, on UV points drawn uniformly in ``[-1, 1]^2`` and near the panel boundaries (boundary
  points plus Gaussian noise at two scales). Targets are computed once per garment into a pool.
* Label loss: cross-entropy of the nearest-boundary label of each panel, on pool points within
  ``label_band`` of that panel's boundary.
* Atlas loss: L1 between the atlas output and the normalised rest position inside the rest mask
  (the UV-map form of the rest garment, ``(2, 3, R, R)`` + ``(2, R, R)``). Points are drawn
  uniformly over the cells, not at the cell centres alone (``atlas_jitter``): a point is a cell
  centre moved by up to half a cell, and its target is the bilinear interpolation of the four
  surrounding cell centres (the cell centre itself where one of them is outside the rest mask).
  Trained on the centres alone, the atlas is only pinned down on that lattice, where the top
  Fourier features of the UV encoding take a few fixed values; between the centres (the nodes of the
  meshing grid, say) it was free, and rest meshes came out crumpled (median dihedral angle of
  80-120 degrees, against 5-11 degrees for the simulated rest garments).
* Latent regulariser: ``lambda_latent * mean ||z||^2``.

Adam with separate learning rates for networks and latent codes. Checkpoints (model as safetensors +
JSON, optimiser via ``torch.save``/``torch.load(weights_only=True)``) make runs resumable; losses go to
``losses.jsonl``. The entry point is :func:`train_isp`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from dmap.errors import ConfigError, InputError
from dmap.isp.networks import DEFAULT_CATEGORIES, ISPConfig, ISPModel, load_isp, save_isp
from dmap.train.data import truncate_log
from dmap.isp.sdf import PanelShape, cell_centres, polygon_sdf_and_label, sample_boundary

__all__ = ["ISPGarment", "ISPTrainConfig", "train_isp", "garment_positions_stats", "jittered_atlas_targets"]


@dataclass(frozen=True)
class ISPGarment:
    """One training garment for ISP.

    Attributes:
        front: front panel (side +1).
        back: back panel (side -1).
        category: garment category name.
        rest_uv_map: optional ``(2, 3, R, R) float`` rest positions in metres (panel 0 front), the
            UV-map layout of conventions.md; ``None`` trains the pattern net only for this garment.
        rest_mask: ``(2, R, R) bool`` valid cells of ``rest_uv_map``.
        rest_anchor: ``(3,)`` metres, the anchor joint of the garment's rest body
            (``dmap.isp.anchor``); required with a rest map when the model's ``rest_anchor`` is
            ``"joint"`` (the atlas then learns ``rest_uv_map - rest_anchor``).
    """

    front: PanelShape
    back: PanelShape
    category: str = "skirt"
    rest_uv_map: np.ndarray | None = None
    rest_mask: np.ndarray | None = None
    rest_anchor: np.ndarray | None = None


@dataclass
class ISPTrainConfig:
    """Training hyper-parameters.

    ``model.num_garments`` and ``model.categories`` are filled from the dataset (for
    ``"embedding"`` conditioning the given ``categories`` are kept when they cover the dataset).

    Attributes:
        model: architecture.
        steps: optimisation steps.
        garments_per_step: garments per batch.
        points_per_garment: pattern-net UV samples per garment and step.
        atlas_points_per_garment: atlas samples (UV-map cells) per garment and step.
        atlas_jitter: largest offset of an atlas sample from its cell centre, in cell sizes
            (uniform in ``[-jitter / 2, jitter / 2]`` per axis); 1 covers the cells, 0 trains on the
            cell centres alone (the behaviour before this option, e.g. of the ``disp-v1`` bundle).
        pool_size: precomputed SDF samples per garment.
        near_boundary_fraction: fraction of the pool drawn near the boundaries.
        boundary_sigmas: standard deviations of the near-boundary noise (UV units).
        sdf_clamp: clamp ``delta`` of the SDF L1 loss.
        label_band: label loss on points with ``|s| < label_band``.
        weight_sdf, weight_label, weight_atlas, lambda_latent: loss weights.
        lr_net, lr_latent: Adam learning rates.
        lr_decay_final: learning rate factor reached at the last step (cosine schedule).
        seed: RNG seed.
        init_from: an ISP model file (``save_isp`` format) whose tensors initialise a *new* run
            wherever name and shape match (networks, and the latent table when the garment list
            has the same length); the position normalisation and categories are recomputed from
            the data; the two networks must match in every tensor. Ignored when the run resumes
            from its own checkpoint. Fine-tunes a trained ISP into another configuration (e.g.
            ``rest_anchor``) without starting from noise.
        atlas_only: train the atlas net alone; the pattern net, the category embedding and the
            latent table stay as they are (from ``init_from`` or the resumed checkpoint), so the
            latent fit, the panel masks and the meshes of the model do not change, only the rest
            positions. For re-training the atlas with another target convention (``rest_anchor``)
            or target sampling (``atlas_jitter``).
        log_every, checkpoint_every: in steps.
        progress: show a tqdm bar.
    """

    model: ISPConfig = field(default_factory=ISPConfig)
    steps: int = 20_000
    garments_per_step: int = 8
    points_per_garment: int = 1024
    atlas_points_per_garment: int = 512
    atlas_jitter: float = 1.0
    pool_size: int = 16_384
    near_boundary_fraction: float = 0.6
    boundary_sigmas: tuple[float, ...] = (0.01, 0.05)
    sdf_clamp: float = 1.0
    label_band: float = 0.05
    weight_sdf: float = 1.0
    weight_label: float = 0.05
    weight_atlas: float = 1.0
    lambda_latent: float = 1e-4
    lr_net: float = 5e-4
    lr_latent: float = 2e-3
    lr_decay_final: float = 0.1
    seed: int = 0
    init_from: str | None = None
    atlas_only: bool = False
    log_every: int = 50
    checkpoint_every: int = 500
    progress: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.model, dict):
            self.model = ISPConfig(**self.model)
        self.boundary_sigmas = tuple(float(s) for s in self.boundary_sigmas)


def garment_positions_stats(dataset: Sequence[ISPGarment], categories: Sequence[str]
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Per-category normalisation of rest positions: mean and a scalar scale.

    Args:
        dataset: garments.
        categories: category names ``C``.

    Returns:
        ``(mean (C, 3), scale (C,))``; ``scale`` is the largest per-axis standard deviation (1 where a
        category has no rest positions).
    """
    mean = np.zeros((len(categories), 3))
    scale = np.ones(len(categories))
    for c, name in enumerate(categories):
        pts = [g.rest_uv_map.transpose(0, 2, 3, 1)[np.asarray(g.rest_mask, bool)]
               for g in dataset if g.category == name and g.rest_uv_map is not None]
        if pts:
            allp = np.concatenate(pts)
            mean[c] = allp.mean(0)
            scale[c] = max(float(allp.std(0).max()), 1e-6)
    return mean, scale


def _model_config(dataset: Sequence[ISPGarment], cfg: ISPConfig) -> ISPConfig:
    cats = sorted({g.category for g in dataset}, key=lambda c: (
        DEFAULT_CATEGORIES.index(c) if c in DEFAULT_CATEGORIES else len(DEFAULT_CATEGORIES), c))
    if cfg.conditioning == "per_category":
        if len(cats) != 1:
            raise ConfigError(f"train_isp: per-category ISP needs one category, dataset has {cats}")
        categories = tuple(cats)
    else:
        categories = cfg.categories if set(cats) <= set(cfg.categories) else tuple(cats)
    return dataclasses.replace(cfg, num_garments=len(dataset), categories=categories)


def _build_pool(dataset: Sequence[ISPGarment], cfg: ISPTrainConfig, num_labels: int
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """SDF sample pool: uv ``(G, N, 2)``, sdf ``(G, N, 2)``, labels ``(G, N, 2)``."""
    rng = np.random.default_rng(cfg.seed)
    n = cfg.pool_size
    n_near = int(round(n * cfg.near_boundary_fraction))
    uvs, sdfs, labs = [], [], []
    for gi, g in enumerate(dataset):
        parts = [rng.uniform(-1.0, 1.0, size=(n - n_near, 2))]
        per = np.array_split(np.arange(n_near), 2 * len(cfg.boundary_sigmas))
        k = 0
        for panel in (g.front, g.back):
            for sigma in cfg.boundary_sigmas:
                m = len(per[k])
                k += 1
                parts.append(sample_boundary(panel, m, rng) + rng.normal(0.0, sigma, (m, 2)))
        uv = np.clip(np.concatenate(parts), -1.0, 1.0)
        s_f, l_f = polygon_sdf_and_label(uv, g.front)
        s_b, l_b = polygon_sdf_and_label(uv, g.back)
        lab = np.stack([l_f, l_b], 1)
        if lab.min() < 0 or lab.max() >= num_labels:
            raise InputError(f"train_isp: garment {gi} has labels outside [0, {num_labels})")
        uvs.append(uv)
        sdfs.append(np.stack([s_f, s_b], 1))
        labs.append(lab)
    return (torch.as_tensor(np.stack(uvs), dtype=torch.float32),
            torch.as_tensor(np.stack(sdfs), dtype=torch.float32),
            torch.as_tensor(np.stack(labs), dtype=torch.int64))


def _build_atlas_maps(dataset: Sequence[ISPGarment], mean: np.ndarray, scale: np.ndarray,
                      categories: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Normalised rest maps of the garments that have one (all of one resolution ``R``).

    Returns:
        ``(maps (A, 2, 3, R, R) float32, valid (A, 2, R, R) bool, row (G,) int64)``: ``row[g]`` is
        garment ``g``'s index in ``maps`` (-1 for pattern-only garments).
    """
    maps, valid, row = [], [], []
    for gi, g in enumerate(dataset):
        if g.rest_uv_map is None:
            row.append(-1)
            continue
        uvmap = np.asarray(g.rest_uv_map, dtype=np.float64)
        mask = np.asarray(g.rest_mask, dtype=bool)
        r = uvmap.shape[-1] if not maps else maps[0].shape[-1]
        if uvmap.shape != (2, 3, r, r) or mask.shape != (2, r, r):
            raise InputError(f"train_isp: garment {gi}: rest_uv_map must be (2, 3, R, R) and "
                             f"rest_mask (2, R, R) with one R for all garments, got {uvmap.shape} "
                             f"and {mask.shape}")
        c = categories.index(g.category)
        maps.append((uvmap - mean[c][None, :, None, None]) / scale[c])
        valid.append(mask)
        row.append(len(maps) - 1)
    if not maps:
        return torch.zeros((0, 2, 3, 1, 1)), torch.zeros((0, 2, 1, 1), dtype=torch.bool), \
            torch.as_tensor(row, dtype=torch.int64)
    return (torch.as_tensor(np.stack(maps), dtype=torch.float32),
            torch.as_tensor(np.stack(valid)), torch.as_tensor(row, dtype=torch.int64))


def _build_atlas_targets(maps: torch.Tensor, valid: torch.Tensor, row: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """The valid cell centres of :func:`_build_atlas_maps`' maps, padded per garment.

    Returns:
        ``(rows (G, M, 6), counts (G,))``: rows ``(u, v, side, x, y, z normalised)``, front panel
        cells first, row-major; pattern-only garments have none.
    """
    r = maps.shape[-1]
    centres = torch.as_tensor(cell_centres(r), dtype=torch.float32)
    per_garment = []
    for a in row.tolist():
        if a < 0:
            per_garment.append(torch.zeros((0, 6)))
            continue
        sides = []
        for p, side in ((0, 1.0), (1, -1.0)):
            m = valid[a, p]
            xyz = maps[a, p].permute(1, 2, 0)[m]
            sides.append(torch.cat([centres[m], torch.full((len(xyz), 1), side), xyz], 1))
        per_garment.append(torch.cat(sides))
    counts = torch.as_tensor([len(x) for x in per_garment])
    out = torch.zeros((len(per_garment), max(1, int(counts.max()) if len(counts) else 1), 6))
    for gi, x in enumerate(per_garment):
        out[gi, :len(x)] = x
    return out, counts


def jittered_atlas_targets(rows: torch.Tensor, map_index: torch.Tensor, maps: torch.Tensor,
                           valid: torch.Tensor, jitter: float,
                           generator: torch.Generator | None = None
                           ) -> tuple[torch.Tensor, torch.Tensor]:
    """Moves atlas samples off their cell centres and interpolates their targets.

    Each sample moves by ``jitter * (2 / R) * U(-1/2, 1/2)`` per axis; its target becomes the
    bilinear interpolation of the four cell centres around the new point. Samples for which one of
    those four cells is outside ``valid`` (or outside the map) stay at their cell centre with their
    own target, so no target is extrapolated across the panel boundary.

    Args:
        rows: ``(N, 6)`` samples at cell centres: ``(u, v, side, x, y, z)`` (normalised positions).
        map_index: ``(N,)`` index of each sample's garment in ``maps``.
        maps: ``(A, 2, 3, R, R)`` normalised rest maps (panel 0 front, row 0 at ``v = 1``).
        valid: ``(A, 2, R, R)`` cells with a rest position.
        jitter: largest offset in cell sizes, in ``[0, 1]``.
        generator: RNG.

    Returns:
        ``(uv (N, 2), target (N, 3))``.
    """
    uv, xyz = rows[:, :2], rows[:, 3:]
    if jitter <= 0 or len(rows) == 0:
        return uv, xyz
    r = maps.shape[-1]
    h = 2.0 / r
    q = uv + (torch.rand(uv.shape, generator=generator, dtype=uv.dtype) - 0.5) * (jitter * h)
    px = (q[:, 0] + 1.0) / h - 0.5                  # continuous column index (cell centres at j)
    py = (1.0 - q[:, 1]) / h - 0.5                  # continuous row index
    j0, i0 = px.floor().long(), py.floor().long()
    fx, fy = px - j0, py - i0
    ok = (i0 >= 0) & (j0 >= 0) & (i0 < r - 1) & (j0 < r - 1)
    i0, j0 = i0.clamp(0, r - 2), j0.clamp(0, r - 2)
    p = (rows[:, 2] < 0).long()
    target = torch.zeros_like(xyz)
    for di, dj in ((0, 0), (0, 1), (1, 0), (1, 1)):
        w = (fy if di else 1.0 - fy) * (fx if dj else 1.0 - fx)
        ok &= valid[map_index, p, i0 + di, j0 + dj]
        target += w[:, None] * maps[map_index, p, :, i0 + di, j0 + dj]
    keep = ok[:, None]
    return torch.where(keep, q, uv), torch.where(keep, target, xyz)


def _anchored(dataset: Sequence[ISPGarment], rest_anchor: str) -> list[ISPGarment]:
    """The garments with rest maps relative to their anchor joint (``rest_anchor="joint"``)."""
    if rest_anchor == "none":
        return list(dataset)
    out = []
    for gi, g in enumerate(dataset):
        if g.rest_uv_map is not None:
            if g.rest_anchor is None:
                raise InputError(f"train_isp: garment {gi} has a rest map but no rest_anchor, which "
                                 "rest_anchor='joint' needs (dmap.train.data.isp_garments computes it)")
            a = np.asarray(g.rest_anchor, np.float64).reshape(1, 3, 1, 1)
            g = dataclasses.replace(g, rest_uv_map=np.asarray(g.rest_uv_map, np.float64) - a)
        out.append(g)
    return out


_RECOMPUTED = ("position_mean", "position_scale", "garment_category")


def _init_from(model: ISPModel, path: str) -> None:
    """Copies the tensors of a stored ISP into ``model`` where name and shape match."""
    source = load_isp(path).state_dict()
    target = model.state_dict()
    for k, v in target.items():
        if k.startswith(("pattern_net.", "atlas_net.")) and (
                k not in source or tuple(source[k].shape) != tuple(v.shape)):
            got = tuple(source[k].shape) if k in source else "none"
            raise ConfigError(f"train_isp: init_from {path} does not fit this model: network tensor {k} "
                              f"is {got}, the model needs {tuple(v.shape)} (same width, depth, frequencies "
                              "and latent size required)")
    copied = {k: v for k, v in source.items()
              if k in target and k not in _RECOMPUTED and tuple(v.shape) == tuple(target[k].shape)}
    target.update(copied)
    model.load_state_dict(target)


def _checkpoint_paths(out_dir: Path) -> dict[str, Path]:
    return {"model": out_dir / "checkpoint.safetensors",
            "optimizer": out_dir / "checkpoint_optimizer.pt",
            "state": out_dir / "checkpoint_state.json"}


def _save_checkpoint(out_dir: Path, model: ISPModel, opt: torch.optim.Optimizer, step: int) -> None:
    paths = _checkpoint_paths(out_dir)
    save_isp(model, paths["model"])
    torch.save(opt.state_dict(), paths["optimizer"])
    paths["state"].write_text(json.dumps({"step": step}))


def train_isp(dataset: Sequence[ISPGarment], config: ISPTrainConfig, out_dir: str | Path,
              resume: bool = True) -> ISPModel:
    """Trains ISP on a list of garments.

    Args:
        dataset: training garments (their order is the latent table's order).
        config: hyper-parameters.
        out_dir: output folder; receives ``isp.safetensors``/``isp.json`` (final model),
            ``checkpoint*`` files and ``losses.jsonl``.
        resume: continue from the checkpoint in ``out_dir`` if there is one.

    Returns:
        The trained model (eval mode, CPU).
    """
    if not dataset:
        raise InputError("train_isp: empty dataset")
    if not 0.0 <= config.atlas_jitter <= 1.0:
        raise ConfigError(f"train_isp: atlas_jitter must be in [0, 1] (cell sizes), got {config.atlas_jitter}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    mcfg = _model_config(dataset, config.model)
    dataset = _anchored(dataset, mcfg.rest_anchor)
    model = ISPModel(mcfg)
    mean, scale = garment_positions_stats(dataset, mcfg.categories)
    with torch.no_grad():
        model.position_mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        model.position_scale.copy_(torch.as_tensor(scale, dtype=torch.float32))
        model.garment_category.copy_(torch.as_tensor(
            [mcfg.categories.index(g.category) for g in dataset]))

    if config.atlas_only:
        for n, p in model.named_parameters():
            p.requires_grad_(n.startswith("atlas_net."))
    net_params = [p for n, p in model.named_parameters() if not n.startswith("latents.")]
    opt = torch.optim.Adam([{"params": net_params, "lr": config.lr_net},
                            {"params": model.latents.parameters(), "lr": config.lr_latent}])
    base_lrs = [config.lr_net, config.lr_latent]

    start = 0
    ckpt = _checkpoint_paths(out)
    if resume and ckpt["state"].is_file():
        loaded = load_isp(ckpt["model"])
        if loaded.config != mcfg:
            raise ConfigError(f"train_isp: checkpoint {ckpt['model']} was made with a different "
                             f"model config ({loaded.config} vs {mcfg})")
        model.load_state_dict(loaded.state_dict())
        opt.load_state_dict(torch.load(ckpt["optimizer"], weights_only=True))
        start = int(json.loads(ckpt["state"].read_text())["step"])
        truncate_log(out / "losses.jsonl", start)
    elif config.init_from:
        _init_from(model, config.init_from)

    pool_uv, pool_sdf, pool_lab = _build_pool(dataset, config, mcfg.num_labels)
    atlas_maps, atlas_valid, atlas_map_row = _build_atlas_maps(dataset, mean, scale, mcfg.categories)
    atlas_rows, atlas_counts = _build_atlas_targets(atlas_maps, atlas_valid, atlas_map_row)
    has_atlas = bool((atlas_counts > 0).any())
    atlas_ids = torch.nonzero(atlas_counts > 0).flatten()
    n_garments = len(dataset)
    b = min(config.garments_per_step, n_garments)
    delta = config.sdf_clamp
    log_file = (out / "losses.jsonl").open("a")
    model.train()
    gen = torch.Generator().manual_seed(config.seed * 1_000_003 + start)
    bar = tqdm(range(start, config.steps), initial=start, total=config.steps,
               disable=not config.progress, desc="ISP", leave=False)
    t0 = time.time()
    try:
        for step in bar:
            frac = step / max(1, config.steps - 1)
            factor = config.lr_decay_final + (1 - config.lr_decay_final) * 0.5 * (
                1 + math.cos(math.pi * frac))
            for group, lr in zip(opt.param_groups, base_lrs):
                group["lr"] = float(lr * factor)
            gids = torch.randperm(n_garments, generator=gen)[:b]
            pidx = torch.randint(0, config.pool_size, (b, config.points_per_garment), generator=gen)
            uv = pool_uv[gids[:, None], pidx].reshape(-1, 2)
            gt_sdf = pool_sdf[gids[:, None], pidx].reshape(-1, 2)
            gt_lab = pool_lab[gids[:, None], pidx].reshape(-1, 2)
            zg = model.latents(gids)                                    # (b, D)
            z = zg.repeat_interleave(config.points_per_garment, dim=0)
            cat = model.garment_category[gids].repeat_interleave(config.points_per_garment)
            if config.atlas_only:  # the pattern net is fixed: no SDF or label loss to compute
                loss_sdf = loss_label = zg.new_zeros(())
            else:
                sdf, logits = model.pattern(uv, z, cat)
                loss_sdf = (sdf.clamp(-delta, delta) - gt_sdf.clamp(-delta, delta)).abs().mean()
                near = gt_sdf.abs() < config.label_band                 # (n, 2)
                if bool(near.any()):
                    loss_label = F.cross_entropy(logits[near], gt_lab[near])
                else:
                    loss_label = zg.new_zeros(())
            loss_atlas = zg.new_zeros(())
            if has_atlas and config.weight_atlas > 0:
                # the atlas batch is drawn from the garments that have rest positions, apart from
                # the pattern batch: pattern-only garments would otherwise crowd it out
                g_ok = atlas_ids[torch.randint(0, len(atlas_ids), (b,), generator=gen)]
                if len(g_ok):
                    m = config.atlas_points_per_garment
                    r = torch.rand((len(g_ok), m), generator=gen)
                    aidx = (r * atlas_counts[g_ok, None]).long()
                    rows = atlas_rows[g_ok[:, None], aidx].reshape(-1, 6)
                    a_uv, a_xyz = jittered_atlas_targets(
                        rows, atlas_map_row[g_ok].repeat_interleave(m), atlas_maps, atlas_valid,
                        config.atlas_jitter, gen)
                    za = model.latents(g_ok).repeat_interleave(m, dim=0)
                    cat_a = model.garment_category[g_ok].repeat_interleave(m)
                    pred = model.atlas(a_uv, rows[:, 2], za, cat_a, normalised=True)
                    loss_atlas = (pred - a_xyz).abs().mean()
            loss_latent = (zg ** 2).sum(1).mean()
            loss = (config.weight_sdf * loss_sdf + config.weight_label * loss_label
                    + config.weight_atlas * loss_atlas + config.lambda_latent * loss_latent)
            opt.zero_grad(set_to_none=True)
            if loss.requires_grad:
                loss.backward()
                opt.step()
            done = step + 1
            if done % config.log_every == 0 or done == config.steps:
                rec = {"step": done, "loss": loss.item(), "sdf": loss_sdf.item(),
                       "label": loss_label.item(), "atlas": loss_atlas.item(),
                       "latent": loss_latent.item(), "lr_net": opt.param_groups[0]["lr"],
                       "elapsed_s": round(time.time() - t0, 3)}
                log_file.write(json.dumps(rec) + "\n")
                log_file.flush()
                bar.set_postfix(sdf=f"{rec['sdf']:.4f}", atlas=f"{rec['atlas']:.4f}")
            if done % config.checkpoint_every == 0 and done < config.steps:
                _save_checkpoint(out, model, opt, done)
    finally:
        log_file.close()
        bar.close()
    model.eval()
    _save_checkpoint(out, model, opt, max(start, config.steps))
    save_isp(model, out / "isp.safetensors")
    return model
