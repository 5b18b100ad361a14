"""The tasks of ``dmap-train``, callable without Hydra: ``run_task(settings)``.

:data:`TASKS` maps each :class:`~dmap.train.settings.Task` to its function
``(settings, run folder, composed config as YAML) -> result``. A new task is a member of ``Task``,
its settings group in ``TrainSettings``, its function (in its own module) and an entry here.

* ``isp``: trains ISP on the samples' sewing patterns and rest UV maps (paper Sec. 3.1);
* ``prior``: trains the UV diffusion prior on their posed UV maps (Sec. 3.2);
* ``bundle``: copies the latest checkpoints of runs (or parts of other bundles) into a weight
  bundle (``dmap.disp.bundle``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from dmap.errors import ConfigError, InputError
from dmap.train import distributed as ddp
from dmap.train import runs
from dmap.train.settings import Target, Task, TrainSettings, unet_config, validate

__all__ = ["TASKS", "DDP_TASKS", "RESIDUAL_MARGIN", "run_task", "run_isp", "run_prior", "run_bundle",
           "check_device", "task_device", "isp_iou", "isp_rest_roughness"]

RESIDUAL_MARGIN = 1.5
"""Scale margin of a residual prior's normaliser: the samplers clip ``x0_hat`` to the normaliser's
range, and the residuals against ISP's fitted G_rest are larger than those against the simulated
rest garment the prior is trained on."""


def check_device(name: str, key: str = "prior.device") -> None:
    """One-line :class:`ConfigError` for a device torch does not know or does not have."""
    import torch

    if name == "auto":
        return
    try:
        dev = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"{key}={name!r} is not a torch device ({exc}); use auto, cpu or cuda") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"{key}={name} but CUDA is not available here; use {key}=auto or {key}=cpu")


DDP_TASKS = (Task.prior, Task.back_normals, Task.mapping)
"""The tasks that train data-parallel under ``torchrun`` (the ``train_diffusion`` loop)."""


def task_device(s: TrainSettings) -> Any:
    """The ``torch.device`` a task of :data:`DDP_TASKS` trains on (``auto``: CUDA when there is one).

    Raises:
        ConfigError: a task without a DDP loop, or a device torch does not know or have.
    """
    import torch

    if s.task not in DDP_TASKS:
        raise ConfigError(f"task={s.task.value} runs in one process; start it without torchrun "
                          f"(data-parallel tasks: {', '.join(t.value for t in DDP_TASKS)})")
    key = f"{s.task.value}.device"
    name = getattr(s, s.task.value).device
    check_device(name, key)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


# ------------------------------------------------------------------------------------- ISP
def isp_iou(model: Any, garments: Sequence[Any], resolution: int, per_category: int) -> dict[str, float]:
    """Mean panel-mask IoU of ISP's SDF (``s <= 0``) against the true panels, per category.

    Args:
        model: the trained ``ISPModel`` (latent ``i`` belongs to ``garments[i]``).
        garments: the training garments.
        resolution: ``R`` of the evaluation grid.
        per_category: at most this many garments per category (the first ones).

    Returns:
        ``{category: IoU in [0, 1]}`` over front and back cells together.
    """
    import numpy as np
    import torch

    from dmap.isp.sdf import rasterise_panel

    seen: dict[str, list[float]] = {}
    with torch.no_grad():
        for gi, g in enumerate(garments):
            scores = seen.setdefault(g.category, [])
            if len(scores) >= per_category:
                continue
            sdf, _ = model.pattern_grid(model.latents.weight[gi], resolution, category=g.category)
            pred = (sdf <= 0).numpy()
            gt = np.stack([rasterise_panel(g.front, resolution), rasterise_panel(g.back, resolution)])
            union = np.logical_or(pred, gt).sum()
            scores.append(float(np.logical_and(pred, gt).sum() / union) if union else 1.0)
    return {c: round(float(np.mean(v)), 4) for c, v in seen.items() if v}


def isp_rest_roughness(model: Any, garments: Sequence[Any], per_category: int,
                       grid_resolution: int = 64) -> dict[str, float]:
    """Median dihedral angle (degrees) of the rest meshes ISP makes from its training latents.

    The simulated rest garments have 5-11 degrees at 2 cm edges; far larger values mean a crumpled
    atlas (see ``atlas_jitter`` in ``dmap.train.isp``).

    Args:
        model: the trained ``ISPModel`` (latent ``i`` belongs to ``garments[i]``).
        garments: its training garments; only those with a rest map are used.
        per_category: at most this many garments per category (the first ones).
        grid_resolution: meshing grid of ``rest_garment_from_latent``.

    Returns:
        ``{category: median over its garments}``.
    """
    import numpy as np

    from dmap.isp.meshing import rest_garment_from_latent
    from dmap.metrics import median_dihedral_deg

    seen: dict[str, list[float]] = {}
    for gi, g in enumerate(garments):
        scores = seen.setdefault(g.category, [])
        if g.rest_uv_map is None or len(scores) >= per_category:
            continue
        try:
            mesh = rest_garment_from_latent(model, model.latents.weight[gi].detach(), g.category,
                                            grid_resolution)
        except ValueError:
            continue
        scores.append(median_dihedral_deg((mesh.vertices, mesh.mesh_faces)))
    return {c: round(float(np.median(v)), 2) for c, v in seen.items() if v}


def run_isp(s: TrainSettings, out: Path, cfg_yaml: str) -> dict:
    """``task=isp``: trains ISP on the samples' patterns and rest UV maps (+ pattern-only garments).

    Returns:
        The metrics written to ``metrics.json`` (step, last log line, IoU and rest-mesh roughness
        per category, seconds).
    """
    from dmap.train.data import isp_garments
    from dmap.train.isp import train_isp

    config = s.isp
    samples = runs.start_run(s, out)
    r = s.data.uv_resolution
    try:
        garments = isp_garments(samples.dataset(), r, config.extra_patterns_per_category, config.seed,
                                categories=samples.categories, label_names=config.model.label_names,
                                progress=config.progress, rest_anchor=config.model.rest_anchor)
    except ValueError as exc:
        if "label_names" not in str(exc):
            raise
        raise InputError(f"{exc}; add the label to dmap.train.data.LABEL_VOCABULARY") from None
    runs.write_run(s, out, samples, {"isp": dataclasses.asdict(config)}, cfg_yaml)
    start = runs.isp_step(out)
    runs.log(f"dmap-train: ISP on {len(samples)} samples + {len(garments) - len(samples)} pattern-only "
             f"garments, steps {start} -> {config.steps}, run folder {out}")
    t0 = time.perf_counter()
    model = train_isp(garments, config, out, resume=True)
    seconds = time.perf_counter() - t0
    step = runs.isp_step(out)
    logs = runs.read_jsonl(out / "losses.jsonl", step)
    metrics = {"step": step, "final": logs[-1] if logs else None,
               "iou": isp_iou(model, garments, r, config.iou_garments_per_category),
               "rest_dihedral_deg": isp_rest_roughness(model, garments, 4),
               "seconds": round(seconds, 2),
               "seconds_per_step": runs.seconds_per_step(logs, start, "elapsed_s")}
    runs.write_metrics(out, metrics)
    runs.log(f"dmap-train: ISP step {step}, IoU {metrics['iou']}, {metrics['seconds_per_step']} s/step")
    return metrics


# ----------------------------------------------------------------------------------- prior
def _skinned_rest_cache(s: TrainSettings, out: Path, samples: Any, masks: Any) -> Any:
    """The skinned rest maps of a residual prior's samples, computed once per run folder.

    Stored in ``<out_dir>/skinned_rest.npz`` with the sample list's sha256, ``R`` and the skinning
    settings; recomputed when any of them differs (about 2 minutes for 877 samples).
    """
    import numpy as np

    from dmap.train.data import skinned_rest_maps

    p = s.prior
    key = json.dumps({"samples": samples.sha256(), "uv_resolution": s.data.uv_resolution,
                      "k": p.skin_k, "smoothing": p.skin_smoothing}, sort_keys=True)
    path = out / "skinned_rest.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as f:
            if str(f["key"]) == key and f["maps"].shape[0] == len(masks):
                return f["maps"].astype(np.float32)
    runs.log(f"dmap-train: skinning the rest garments of {len(masks)} samples (cached in {path})")
    maps = skinned_rest_maps(samples.dataset(), s.data.uv_resolution, masks, k=p.skin_k,
                             smoothing=p.skin_smoothing, progress=p.progress)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "skinned_rest.partial.npz"
    np.savez_compressed(tmp, maps=maps, key=np.array(key))
    os.replace(tmp, path)
    return maps


def _check_resumed_prior(s: TrainSettings, out: Path, meta: dict) -> None:
    """A prior run resumes only in its frame, with its target and (residual) its skinning weights."""
    p = s.prior
    trained_in = meta.get("frame", "world")
    if trained_in != p.frame:
        raise ConfigError(f"the prior run {out} was trained in the {trained_in} frame; resume it with "
                          f"prior.frame={trained_in} or train into a new out_dir")
    trained_target = meta.get("target", "position")
    if trained_target != p.target:
        raise ConfigError(f"the prior run {out} models the {trained_target}; resume it with "
                          f"prior.target={trained_target} or train into a new out_dir")
    trained_skin = meta.get("skinning") or {}
    if trained_target == "residual" and trained_skin != {"k": p.skin_k, "smoothing": p.skin_smoothing}:
        raise ConfigError(f"the prior run {out} was trained with other skinning weights; resume it with "
                          f"prior.skin_k={trained_skin.get('k')} prior.skin_smoothing={trained_skin.get('smoothing')} "
                          "or train into a new out_dir")


def run_prior(s: TrainSettings, out: Path, cfg_yaml: str) -> dict:
    """``task=prior``: trains the UV diffusion prior on the samples' posed UV maps.

    Returns:
        The metrics written to ``metrics.json`` (step, last log line, mean loss, seconds, device).
    """
    from dmap.diffusion.normaliser import UVNormaliser
    from dmap.train.data import PriorDataset, fit_normaliser, residual_maps, uv_maps
    from dmap.train.diffusion import train_diffusion
    from dmap.types import CATEGORIES

    p = s.prior
    samples = runs.start_run(s, out)
    r = s.data.uv_resolution
    unet = unet_config(s)
    train = p  # a TrainConfig (its to_dict() leaves the task's own fields out)
    ckpt_cfg = out / "checkpoint" / "config.json"
    normaliser = None
    if s.resume and ckpt_cfg.is_file():
        meta = json.loads(ckpt_cfg.read_text()).get("metadata", {})
        _check_resumed_prior(s, out, meta)
        if "normaliser" in meta:
            normaliser = UVNormaliser.from_dict(meta["normaliser"])
    maps = uv_maps(samples.dataset(), r, progress=p.progress, frame=p.frame.value)
    extra: dict[str, Any] = {}
    if p.target == Target.residual:
        base = _skinned_rest_cache(s, out, samples, maps[1])
        maps = (residual_maps(maps[0], maps[1], base), maps[1], maps[2])
        extra = {"skinning": {"k": p.skin_k, "smoothing": p.skin_smoothing}}
    if normaliser is None:  # residuals against ISP's G_rest at run time exceed the simulated ones
        normaliser = fit_normaliser(None, r, maps=maps, margin=RESIDUAL_MARGIN if p.target == Target.residual else 1.05)
    dataset = PriorDataset(None, r, normaliser, maps=maps)
    metadata = {"normaliser": normaliser.to_dict(), "uv_resolution": r, "categories": list(CATEGORIES),
                "frame": p.frame.value, "target": p.target.value, **extra,
                "layout": "x0 (4, R, 2R) = [U normalised (3); M in {-1, 1}], front columns [0, R), back [R, 2R)"}
    runs.write_run(s, out, samples, {"unet": unet.to_dict(), "train": train.to_dict(), "metadata": metadata},
                   cfg_yaml)
    start = runs.prior_step(out)
    runs.log(f"dmap-train: prior on {len(dataset)} UV maps ({r}x{2 * r}), steps {start} -> {train.steps}, "
             f"run folder {out}")
    t0 = time.perf_counter()
    try:
        result = train_diffusion(dataset, unet, train, out, resume=True, metadata=metadata)
    except ValueError as exc:
        if "differs from the requested" in str(exc):
            raise ConfigError(f"{exc}") from None
        raise
    seconds = time.perf_counter() - t0
    logs = runs.read_jsonl(out / "loss.jsonl", result.step)
    tail = [rec["loss"] for rec in logs[-10:]]
    metrics = {"step": result.step, "final": logs[-1] if logs else None,
               "loss_last_10_logs": round(sum(tail) / len(tail), 6) if tail else None,
               "seconds": round(seconds, 2),
               "seconds_per_step": runs.seconds_per_step(logs, start, "time_s"),
               "device": str(next(result.model.parameters()).device)}
    if ddp.world().main:
        runs.write_metrics(out, metrics)
        runs.log(f"dmap-train: prior step {result.step}, loss {metrics['loss_last_10_logs']}, "
                 f"{metrics['seconds_per_step']} s/step on {metrics['device']}")
    return metrics


# ---------------------------------------------------------------------------------- bundle
def run_bundle(s: TrainSettings, out: Path, cfg_yaml: str = "") -> Path:
    """``task=bundle``: copies the latest ISP and/or prior checkpoints into a weight bundle.

    Returns:
        The bundle folder.
    """
    from dmap.disp.bundle import isp_part, part_from_bundle, prior_part, write_disp_bundle
    from dmap.train.diffusion import EMA_FILE
    from dmap.train.settings import PriorWeights

    b = s.bundle
    parts = []
    if b.isp_run is not None:
        run = Path(b.isp_run)
        info = runs.bundle_run(run, Task.isp)
        step = runs.isp_step(run)
        weights, cfg = run / "checkpoint.safetensors", run / "checkpoint.json"
        if step == 0 or not weights.is_file() or not cfg.is_file():
            raise InputError(f"{run} has no ISP checkpoint; train one with dmap-train task=isp out_dir={run}")
        parts.append(isp_part(weights, cfg, step=step, run=run, run_config=info.get("config", {}).get("isp"),
                              metrics=runs.run_metrics(run, step, "losses.jsonl"), data=info.get("data")))
    elif b.isp_bundle is not None:
        parts.append(part_from_bundle(b.isp_bundle, "isp"))
    if b.prior_run is not None:
        run = Path(b.prior_run)
        info = runs.bundle_run(run, Task.prior)
        ckpt = run / "checkpoint"
        step = runs.prior_step(run)
        if step == 0 or not (ckpt / "config.json").is_file():
            raise InputError(f"{run} has no prior checkpoint; train one with dmap-train task=prior out_dir={run}")
        ema = b.prior_weights == PriorWeights.ema and (ckpt / EMA_FILE).is_file()
        parts.append(prior_part(ckpt, EMA_FILE if ema else "model.safetensors", ema=ema, dtype=b.prior_dtype.value,
                                step=step, run=run, run_config=info.get("config"),
                                metrics=runs.run_metrics(run, step, "loss.jsonl"), data=info.get("data")))
    elif b.prior_bundle is not None:
        parts.append(part_from_bundle(b.prior_bundle, "prior"))
    bundle = write_disp_bundle(out, b.name, parts)
    runs.log(f"dmap-train: wrote bundle {out} ({', '.join(p.name for p in parts)}; "
             f"{len(bundle.manifest['files'])} files)")
    return out


def run_image_model(s: TrainSettings, out: Path, cfg_yaml: str) -> Any:
    """``task=back_normals`` / ``task=mapping``: ``dmap.train.image.train_image_model``."""
    from dmap.train.image import train_image_model

    m = getattr(s, s.task.value)
    result = train_image_model(s.data.root, out, m, resume=s.resume)
    if cfg_yaml and ddp.world().main:
        (out / runs.CONFIG_FILE).write_text(cfg_yaml)
    return {"step": result.step, "checkpoint": str(result.checkpoint_dir)}


def run_image_bundle(s: TrainSettings, out: Path, cfg_yaml: str) -> Path:
    """``task=image_bundle``: the EMA weights of image-model runs into a bundle with a manifest."""
    from dmap.train.image import bundle_image_models

    b = s.image_bundle
    chosen = {"back_normals": b.back_normals_run, "mapping": b.mapping_run}
    return bundle_image_models({k: v for k, v in chosen.items() if v}, out, dtype=b.dtype.value)


def run_photo(s: TrainSettings, out: Path, cfg_yaml: str) -> Any:
    """``task=photo``: the photo network (``dmap.train.photo``)."""
    from dmap.train.photo import run_photo as train

    return train(s, out, cfg_yaml)


def run_photo_bundle(s: TrainSettings, out: Path, cfg_yaml: str) -> Path:
    """``task=photo_bundle``: a photo run's weights into a bundle with a manifest."""
    from dmap.train.photo import run_photo_bundle as bundle

    return bundle(s, out, cfg_yaml)


TASKS: dict[Task, Callable[[TrainSettings, Path, str], Any]] = {
    Task.isp: run_isp,
    Task.prior: run_prior,
    Task.bundle: run_bundle,
    Task.back_normals: run_image_model,
    Task.mapping: run_image_model,
    Task.image_bundle: run_image_bundle,
    Task.photo: run_photo,
    Task.photo_bundle: run_photo_bundle,
}
"""The function of each task: ``(settings, run folder, composed config as YAML) -> result``."""


def run_task(s: TrainSettings, cfg_yaml: str = "") -> Any:
    """Validates the settings and runs their task (no Hydra needed).

    Under ``torchrun`` (several processes) a task of :data:`DDP_TASKS` trains data-parallel
    (``dmap.train.distributed``): the process group lives for the task, rank 0 prepares the run
    folder while the other ranks wait, then every rank trains its slice of each batch.

    Args:
        s: the settings (``TrainSettings``, e.g. built in Python).
        cfg_yaml: the composed config, recorded in the run folder (``train_config.yaml``).

    Returns:
        What the task returns (metrics, or the bundle folder).

    Raises:
        ConfigError: an invalid setting (one line), before anything is written.
    """
    from dmap._torch import set_threads

    validate(s)
    if s.task == Task.prior:
        check_device(s.prior.device)
    set_threads(s.threads)
    if not ddp.launched():
        return TASKS[s.task](s, runs.default_out_dir(s), cfg_yaml)
    device = ddp.rank_device(task_device(s))
    ddp.resolve_backend(s.ddp_backend, device)
    with ddp.session(s.ddp_backend, device) as world:
        if world.main:
            runs.log(f"dmap-train: data-parallel over {world.size} processes ({ddp.backend_name()}, "
                     f"{device.type}); batch_size is the global batch")
        ddp.others_wait_for_main()
        result = TASKS[s.task](s, runs.default_out_dir(s), cfg_yaml)
        ddp.release_others()
        return result
