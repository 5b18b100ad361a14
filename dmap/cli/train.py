"""``dmap-train``: train the DISP networks (ISP and the UV diffusion prior) and bundle them.

Usage::

    dmap-train task=isp data.root=data/synth out_dir=runs/isp steps=2000     # ISP (paper Sec. 3.1)
    dmap-train task=prior data.root=data/synth out_dir=runs/prior            # UV prior (Sec. 3.2)
    dmap-train task=bundle bundle.isp_run=runs/isp bundle.prior_run=runs/prior bundle.name=disp-v3

Rerunning the same command continues from the run folder's checkpoint (with the samples recorded
in its ``run.json``); ``resume=false`` starts afresh. ``device=auto`` trains the prior on CUDA when
there is one. Configuration errors are reported on one line with exit code 2 before anything is
written; run-time errors (no data, damaged checkpoint) on one line with exit code 1.
See ``docs/training.md``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, List, Optional, Sequence

from omegaconf import MISSING

from dmap.cli.common import run_guarded
from dmap.errors import ConfigError, InputError, ModelFileError
from dmap.geometry.frames import PRIOR_TARGETS
from dmap.types import CATEGORIES

CONFIG_NAME = "train"
RUN_FILE = "run.json"
METRICS_FILE = "metrics.json"
CONFIG_FILE = "train_config.yaml"
RESIDUAL_MARGIN = 1.5
"""Scale margin of a residual prior's normaliser: the samplers clip ``x0_hat`` to the normaliser's
range, and the residuals against ISP's fitted G_rest are larger than those against the simulated
rest garment the prior is trained on."""


class Task(Enum):
    """What ``dmap-train`` does."""

    isp = "isp"
    prior = "prior"
    bundle = "bundle"


@dataclass
class DataSettings:
    """Training data.

    Attributes:
        root: dataset folder made by ``dmap-synth`` (required for ``isp`` and ``prior``).
        categories: categories to train on.
        split: ``train`` (default), ``val``, ``test`` or ``all``.
        uv_resolution: ``R`` of the UV maps (ISP atlas targets; the prior's ``(4, R, 2R)`` input).
        sample_list: a ``run.json`` of an earlier run: train on exactly its frozen sample list
            (from ``root``) instead of selecting by ``categories`` and ``split``, e.g. to fine-tune a
            run's model into a new run folder on the same garments.
    """

    root: str = MISSING
    categories: List[str] = field(default_factory=lambda: list(CATEGORIES))
    split: str = "train"
    uv_resolution: int = 64
    sample_list: Optional[str] = None


@dataclass
class ISPSettings:
    """ISP model and training (``dmap.isp.networks.ISPConfig``, ``dmap.train.isp.ISPTrainConfig``).

    One model for all categories (``conditioning="embedding"``); the label vocabulary is
    ``dmap.train.data.LABEL_VOCABULARY``.
    """

    steps: int = 20_000
    extra_patterns_per_category: int = 64
    latent_dim: int = 32
    width: int = 256
    depth: int = 5
    num_frequencies: int = 6
    category_embedding_dim: int = 8
    garments_per_step: int = 8
    points_per_garment: int = 1024
    atlas_points_per_garment: int = 512
    atlas_jitter: float = 1.0
    pool_size: int = 16_384
    weight_sdf: float = 1.0
    weight_label: float = 0.05
    weight_atlas: float = 1.0
    lambda_latent: float = 1e-4
    lr_net: float = 5e-4
    lr_latent: float = 2e-3
    lr_decay_final: float = 0.1
    log_every: int = 50
    checkpoint_every: int = 500
    iou_garments_per_category: int = 32
    rest_anchor: str = "joint"
    init_from: Optional[str] = None
    atlas_only: bool = False


@dataclass
class PriorSettings:
    """UV diffusion prior (``dmap.diffusion.unet.UNetConfig``, ``dmap.train.diffusion.TrainConfig``).

    One category-conditioned model (class embedding over ``dmap.types.CATEGORIES``).

    ``frame`` is where the prior sees the garments (``dmap.geometry.frames``): ``body`` (default:
    before the view rotation, so every training garment faces the same way) or ``world`` (as the
    images see them; the priors of ``disp-v1`` and ``disp-v3``). It is stored in the checkpoint's metadata;
    a resumed run keeps the frame it was started with.

    ``target`` is what the prior models: ``position`` (the paper: the posed UV map ``U`` itself)
    or ``residual`` (*deviation*: ``U`` minus the sample's rest garment skinned to its body,
    ``dmap.train.data.skinned_rest_maps``, in the body frame; at reconstruction time the ``disp``
    prior adds back ISP's ``G_rest`` skinned to the body estimate). The residuals are a few cm
    where positions span a metre, so a small prior trained on a CPU reaches a given error in metres
    far sooner (docs/training.md). ``skin_k`` and ``skin_smoothing`` are the skinning weights'
    ``k`` and ``smoothing`` (as ``isp_skinning``); all three are stored in the checkpoint.
    """

    steps: int = 10_000
    frame: str = "body"
    target: str = "position"
    skin_k: int = 8
    skin_smoothing: int = 50
    block_out_channels: List[int] = field(default_factory=lambda: [32, 64, 128, 128])
    layers_per_block: int = 1
    attention_levels: int = 1
    norm_num_groups: int = 32
    attention_head_dim: int = 8
    dropout: float = 0.0
    batch_size: int = 16
    lr: float = 2e-4
    weight_decay: float = 1e-2
    warmup_steps: int = 100
    grad_clip: Optional[float] = 1.0
    ema_decay: Optional[float] = 0.999
    num_train_timesteps: int = 1000
    beta_schedule: str = "linear"
    log_every: int = 10
    checkpoint_every: int = 250
    num_workers: int = 0


@dataclass
class BundleSettings:
    """``task=bundle``: which run folders go into the bundle.

    Attributes:
        name: bundle name; the default folder is ``dmap_plugins/assets/weights/<name>``
            (``builtin://weights/<name>``); ``out_dir`` overrides it.
        isp_run: ISP run folder (``None``: no ISP in the bundle).
        prior_run: prior run folder (``None``: no prior in the bundle).
        isp_bundle: an existing bundle whose ISP goes into the new one (instead of ``isp_run``):
            its files, configs, metrics and data record are copied after its checksums are verified.
        prior_bundle: likewise for the prior (instead of ``prior_run``), e.g. to pair a retrained
            ISP with a shipped prior.
        prior_weights: ``ema`` (default, what to sample with) or ``raw``.
        prior_dtype: ``float32`` or ``float16`` (default): the precision the prior's weights are
            stored in; they are cast back to float32 on loading. Halves the shipped file.
    """

    name: str = "disp-local"
    isp_run: Optional[str] = None
    prior_run: Optional[str] = None
    isp_bundle: Optional[str] = None
    prior_bundle: Optional[str] = None
    prior_weights: str = "ema"
    prior_dtype: str = "float16"


@dataclass
class TrainSettings:
    """Top level of ``conf/train.yaml``.

    Attributes:
        task: ``isp``, ``prior`` or ``bundle`` (required).
        out_dir: run folder (default ``runs/<task>``) or, for ``bundle``, the bundle folder.
        steps: total steps of the task (default: ``isp.steps`` / ``prior.steps``).
        seed: seed of initialisation, data order and extra patterns.
        device: ``auto`` (CUDA when present), ``cpu``, ``cuda``, ``cuda:1`` ... (the prior; ISP's
            MLPs train on the CPU).
        threads: ``torch.set_num_threads`` (0 = torch's default).
        resume: continue from the checkpoint in ``out_dir``; ``false`` deletes it and starts afresh.
        progress: tqdm progress bars.
    """

    task: Task = MISSING
    out_dir: Optional[str] = None
    steps: Optional[int] = None
    seed: int = 0
    device: str = "auto"
    threads: int = 0
    resume: bool = True
    progress: bool = True
    data: DataSettings = field(default_factory=DataSettings)
    isp: ISPSettings = field(default_factory=ISPSettings)
    prior: PriorSettings = field(default_factory=PriorSettings)
    bundle: BundleSettings = field(default_factory=BundleSettings)


# ------------------------------------------------------------------------------- configuration
def _store_schema() -> None:
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="train_schema", node=TrainSettings, provider="dmap")


def settings_from_cfg(cfg: Any) -> TrainSettings:
    """The composed config as a :class:`TrainSettings` (raises :class:`ConfigError` on one line)."""
    from omegaconf import OmegaConf

    from dmap.cli.config import one_line_config_error

    try:
        if OmegaConf.is_missing(cfg, "task"):
            raise ConfigError("missing required value task: set it on the command line, e.g. "
                              "task=isp (one of isp, prior, bundle)")
        if cfg.task != Task.bundle and OmegaConf.is_missing(cfg.data, "root"):
            raise ConfigError("missing required value data.root: set it on the command line, e.g. "
                              "data.root=data/synth")
        if cfg.task == Task.bundle and OmegaConf.is_missing(cfg.data, "root"):
            cfg = cfg.copy()
            cfg.data.root = ""  # not used by task=bundle
        obj = OmegaConf.to_object(cfg)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(one_line_config_error(exc)) from None
    return obj


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def validate(s: TrainSettings) -> None:
    """Checks values that types cannot (raises :class:`ConfigError` with one line)."""
    _check(s.steps is None or s.steps >= 0, f"steps must be >= 0, got {s.steps}")
    _check(s.threads >= 0, f"threads must be >= 0, got {s.threads}")
    if s.task == Task.bundle:
        b = s.bundle
        _check(any(x is not None for x in (b.isp_run, b.prior_run, b.isp_bundle, b.prior_bundle)),
               "task=bundle needs bundle.isp_run=<ISP run folder> and/or bundle.prior_run=<prior run folder> "
               "(or bundle.isp_bundle / bundle.prior_bundle=<bundle folder>)")
        _check(b.isp_run is None or b.isp_bundle is None,
               "give bundle.isp_run or bundle.isp_bundle, not both")
        _check(b.prior_run is None or b.prior_bundle is None,
               "give bundle.prior_run or bundle.prior_bundle, not both")
        _check(bool(b.name) and "/" not in b.name and "\\" not in b.name and not b.name.startswith("."),
               f"bundle.name {b.name!r} must be a plain folder name, e.g. disp-v3")
        _check(b.prior_weights in ("ema", "raw"), f"bundle.prior_weights must be ema or raw, got {b.prior_weights!r}")
        _check(b.prior_dtype in ("float32", "float16"),
               f"bundle.prior_dtype must be float32 or float16, got {b.prior_dtype!r}")
        return
    _check(s.data.split in ("train", "val", "test", "all"),
           f"data.split must be train, val, test or all, got {s.data.split!r}")
    bad = [c for c in s.data.categories if c not in CATEGORIES]
    _check(not bad and bool(s.data.categories),
           f"data.categories: unknown {bad or '(empty)'}; choose from {', '.join(CATEGORIES)}")
    _check(s.data.uv_resolution >= 8, f"data.uv_resolution must be >= 8, got {s.data.uv_resolution}")
    if s.task == Task.isp:
        _check(s.isp.extra_patterns_per_category >= 0, "isp.extra_patterns_per_category must be >= 0")
        _check(s.isp.log_every >= 1 and s.isp.checkpoint_every >= 1,
               "isp.log_every and isp.checkpoint_every must be >= 1")
        _check(s.isp.init_from is None or Path(s.isp.init_from).is_file(),
               f"isp.init_from={s.isp.init_from} is not a file; name an ISP model (isp.safetensors of a run)")
        isp_train_config(s)
    else:
        unet = unet_config(s)
        _check(s.data.uv_resolution % unet.downsample_factor == 0,
               f"data.uv_resolution={s.data.uv_resolution} must be divisible by "
               f"{unet.downsample_factor} (2 ** (len(prior.block_out_channels) - 1))")
        _check(s.prior.log_every >= 1 and s.prior.checkpoint_every >= 1,
               "prior.log_every and prior.checkpoint_every must be >= 1")
        _check(s.prior.frame in ("world", "body"), f"prior.frame must be world or body, got {s.prior.frame!r}")
        _check(s.prior.target in PRIOR_TARGETS,
               f"prior.target must be one of {', '.join(PRIOR_TARGETS)}, got {s.prior.target!r}")
        _check(s.prior.target != "residual" or s.prior.frame == "body",
               "prior.target=residual needs prior.frame=body (the skinned rest garment is built in the body frame)")
        _check(s.prior.skin_k >= 1 and s.prior.skin_smoothing >= 0,
               f"prior.skin_k must be >= 1 and prior.skin_smoothing >= 0, got {s.prior.skin_k}, {s.prior.skin_smoothing}")
        diffusion_train_config(s)


def _task_steps(s: TrainSettings) -> int:
    if s.steps is not None:
        return int(s.steps)
    return int(s.isp.steps if s.task == Task.isp else s.prior.steps)


def _field_names(cls: type) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)}


def isp_train_config(s: TrainSettings, label_names: Sequence[str] | None = None) -> Any:
    """``ISPTrainConfig`` of the settings (one embedding-conditioned model over all categories)."""
    from dmap.isp.networks import ISPConfig
    from dmap.train.data import LABEL_VOCABULARY
    from dmap.train.isp import ISPTrainConfig

    i = s.isp
    # every isp.* setting named like a field of ISPConfig / ISPTrainConfig is passed on by name
    mine = {f.name: getattr(i, f.name) for f in dataclasses.fields(i)}
    try:
        model = ISPConfig(**{k: v for k, v in mine.items() if k in _field_names(ISPConfig)},
                          label_names=tuple(label_names or LABEL_VOCABULARY),
                          categories=tuple(CATEGORIES), conditioning="embedding")
        for name in ("garments_per_step", "points_per_garment", "atlas_points_per_garment", "pool_size"):
            _check(getattr(i, name) >= 1, f"isp.{name} must be >= 1, got {getattr(i, name)}")
        _check(0.0 <= i.atlas_jitter <= 1.0,
               f"isp.atlas_jitter must be in [0, 1] (cell sizes), got {i.atlas_jitter}")
        fixed = {"model", "steps", "seed", "progress"}
        return ISPTrainConfig(model=model, steps=_task_steps(s), seed=s.seed, progress=s.progress,
                              **{k: v for k, v in mine.items() if k in _field_names(ISPTrainConfig) - fixed})
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"invalid isp settings: {exc}") from None


def unet_config(s: TrainSettings) -> Any:
    """``UNetConfig`` of the prior: ``(4, R, 2R)`` in and out, class embedding over the categories."""
    from dmap.diffusion.unet import UNetConfig

    p, r = s.prior, s.data.uv_resolution
    try:
        return UNetConfig(in_channels=4, out_channels=4, cond_channels=0, sample_size=(r, 2 * r),
                          block_out_channels=tuple(p.block_out_channels),
                          layers_per_block=p.layers_per_block, attention_levels=p.attention_levels,
                          num_class_embeds=len(CATEGORIES), norm_num_groups=p.norm_num_groups,
                          attention_head_dim=p.attention_head_dim, dropout=p.dropout)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"invalid prior settings: {exc}") from None


def diffusion_train_config(s: TrainSettings) -> Any:
    """``TrainConfig`` of the prior (epsilon objective, DDPM schedule)."""
    from dmap.diffusion.schedule import ScheduleConfig
    from dmap.train.diffusion import TrainConfig

    p = s.prior
    try:
        return TrainConfig(
            steps=_task_steps(s), batch_size=p.batch_size, lr=p.lr, weight_decay=p.weight_decay,
            warmup_steps=p.warmup_steps, grad_clip=p.grad_clip, ema_decay=p.ema_decay,
            objective="epsilon",
            schedule=ScheduleConfig(num_train_timesteps=p.num_train_timesteps, beta_schedule=p.beta_schedule),
            checkpoint_every=p.checkpoint_every, log_every=p.log_every, seed=s.seed,
            num_workers=p.num_workers, device=s.device, progress=s.progress)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"invalid prior settings: {exc}") from None


def _check_device(name: str) -> None:
    import torch

    if name == "auto":
        return
    try:
        dev = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"device={name!r} is not a torch device ({exc}); use auto, cpu or cuda") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={name} but CUDA is not available here; use device=auto or device=cpu")


# ------------------------------------------------------------------------------- run folders
def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _default_out_dir(s: TrainSettings) -> Path:
    if s.out_dir:
        return Path(s.out_dir)
    if s.task == Task.bundle:
        return default_weights_dir() / s.bundle.name
    return Path("runs") / s.task.value


def default_weights_dir() -> Path:
    """``dmap_plugins/assets/weights`` (where ``builtin://weights/<name>`` resolves)."""
    import importlib.util

    spec = importlib.util.find_spec("dmap_plugins")
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError("dmap_plugins is not installed; give the bundle folder with out_dir=...")
    return Path(list(spec.submodule_search_locations)[0]) / "assets" / "weights"


_RUN_FILES = {
    Task.isp: ("checkpoint.safetensors", "checkpoint.json", "checkpoint_optimizer.pt",
               "checkpoint_state.json", "isp.safetensors", "isp.json", "losses.jsonl"),
    Task.prior: ("checkpoint", "checkpoint.tmp", "checkpoint.old", "loss.jsonl"),
}


def _read_run(out: Path) -> dict | None:
    path = out / RUN_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        raise InputError(f"{path} is damaged (not JSON); restore it or train into a new out_dir") from None


def _prepare_run(s: TrainSettings, out: Path) -> Any:
    """Checks the run folder and returns the sample list to train on (frozen in ``run.json``)."""
    from dmap.train.data import SampleList, select_samples

    run = _read_run(out) if out.is_dir() else None
    if out.is_dir() and run is None and any(out.iterdir()):
        raise ConfigError(f"out_dir {out} is not empty and is no dmap-train run folder (no {RUN_FILE}); "
                          "choose a new or empty folder")
    if run is not None and run.get("task") != s.task.value:
        raise ConfigError(f"out_dir {out} is a task={run.get('task')} run; choose another out_dir for "
                          f"task={s.task.value}")
    if run is not None and s.resume:
        samples = SampleList.from_dict(run["samples"])
        try:
            asked = select_samples(s.data.root, s.data.categories, s.data.split)
        except InputError:
            asked = None
        if asked is not None and asked.sha256() != samples.sha256():
            _log(f"dmap-train: resuming with the {len(samples)} samples recorded in {out / RUN_FILE} "
                 f"(the data folder now has {len(asked)}; train into a new out_dir to use them)")
        return samples
    if s.data.sample_list is not None:
        return _frozen_samples(s)
    return select_samples(s.data.root, s.data.categories, s.data.split)


def _frozen_samples(s: TrainSettings) -> Any:
    """The sample list frozen in ``data.sample_list`` (a run.json), read from ``data.root``."""
    from dmap.train.data import SampleList

    path = Path(s.data.sample_list)
    try:
        frozen = SampleList.from_dict(json.loads(path.read_text())["samples"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"data.sample_list={path}: not a readable dmap-train run.json ({exc})") from None
    samples = SampleList.from_dict(dict(frozen.to_dict(), root=str(s.data.root)))
    missing = [p for p in samples.paths() if not p.is_file()]
    if missing:
        raise InputError(f"data.sample_list={path}: {len(missing)} of its samples are not in data.root="
                         f"{s.data.root}, e.g. {missing[0]}")
    return samples


def _clear_run(s: TrainSettings, out: Path) -> None:
    for name in (*_RUN_FILES[s.task], RUN_FILE, METRICS_FILE, CONFIG_FILE):
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def _write_run(s: TrainSettings, out: Path, samples: Any, config: dict, cfg_yaml: str) -> None:
    from dmap.train.data import data_record

    out.mkdir(parents=True, exist_ok=True)
    record = {"task": s.task.value, "samples": samples.to_dict(), "data": data_record(samples),
              "config": config, "settings": _settings_dict(s)}
    tmp = out / (RUN_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(out / RUN_FILE)
    (out / CONFIG_FILE).write_text(cfg_yaml)


def _settings_dict(s: TrainSettings) -> dict:
    d = dataclasses.asdict(s)
    d["task"] = s.task.value
    return d


def _jsonable(obj: Any) -> Any:
    return json.loads(json.dumps(obj, default=lambda o: o.value if isinstance(o, Enum) else str(o)))


def _read_jsonl(path: Path, max_step: int | None = None) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if max_step is None or rec.get("step", 0) <= max_step:
            out.append(rec)
    return out


def _seconds_per_step(logs: Sequence[dict], start: int, time_key: str) -> float | None:
    """Seconds per step of this invocation from its log lines (first logged step excluded: it holds
    the start-up cost)."""
    recs = [r for r in logs if r.get("step", 0) > start and time_key in r]
    if len(recs) < 2 or recs[-1]["step"] == recs[0]["step"]:
        return None
    return round((recs[-1][time_key] - recs[0][time_key]) / (recs[-1]["step"] - recs[0]["step"]), 4)


def _write_metrics(out: Path, metrics: dict) -> None:
    (out / METRICS_FILE).write_text(json.dumps(_jsonable(metrics), indent=1))


# ------------------------------------------------------------------------------- tasks
def _set_threads(s: TrainSettings) -> None:
    import torch

    if s.threads > 0:
        torch.set_num_threads(s.threads)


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
    """``task=isp``: trains ISP on the samples' patterns and rest UV maps (+ pattern-only garments)."""
    from dmap.train.data import LABEL_VOCABULARY, isp_garments, warn_missing
    from dmap.train.isp import train_isp

    samples = _prepare_run(s, out)
    if not s.resume:
        _clear_run(s, out)
    warn_missing(samples, _log)
    r = s.data.uv_resolution
    try:
        garments = isp_garments(samples.dataset(), r, s.isp.extra_patterns_per_category, s.seed,
                                categories=samples.categories, label_names=LABEL_VOCABULARY,
                                progress=s.progress, rest_anchor=s.isp.rest_anchor)
    except ValueError as exc:
        if "label_names" not in str(exc):
            raise
        raise InputError(f"{exc}; add the label to dmap.train.data.LABEL_VOCABULARY") from None
    config = isp_train_config(s, label_names=LABEL_VOCABULARY)
    _write_run(s, out, samples, {"isp": _jsonable(dataclasses.asdict(config))}, cfg_yaml)
    start = _isp_step(out)
    _log(f"dmap-train: ISP on {len(samples)} samples + {len(garments) - len(samples)} pattern-only "
         f"garments, steps {start} -> {config.steps}, run folder {out}")
    t0 = time.perf_counter()
    model = train_isp(garments, config, out, resume=True)
    seconds = time.perf_counter() - t0
    step = _isp_step(out)
    logs = _read_jsonl(out / "losses.jsonl", step)
    metrics = {"step": step, "final": logs[-1] if logs else None,
               "iou": isp_iou(model, garments, r, s.isp.iou_garments_per_category),
               "rest_dihedral_deg": isp_rest_roughness(model, garments, 4),
               "seconds": round(seconds, 2),
               "seconds_per_step": _seconds_per_step(logs, start, "elapsed_s")}
    _write_metrics(out, metrics)
    _log(f"dmap-train: ISP step {step}, IoU {metrics['iou']}, {metrics['seconds_per_step']} s/step")
    return metrics


def _isp_step(out: Path) -> int:
    p = out / "checkpoint_state.json"
    return int(json.loads(p.read_text())["step"]) if p.is_file() else 0


def _prior_step(out: Path) -> int:
    p = out / "checkpoint" / "state.json"
    return int(json.loads(p.read_text())["step"]) if p.is_file() else 0


def _skinned_rest_cache(s: TrainSettings, out: Path, samples: Any, masks: Any) -> Any:
    """The skinned rest maps of a residual prior's samples, computed once per run folder.

    Stored in ``<out_dir>/skinned_rest.npz`` with the sample list's sha256, ``R`` and the skinning
    settings; recomputed when any of them differs (about 2 minutes for 877 samples).
    """
    import numpy as np

    from dmap.train.data import skinned_rest_maps

    key = json.dumps({"samples": samples.sha256(), "uv_resolution": s.data.uv_resolution,
                      "k": s.prior.skin_k, "smoothing": s.prior.skin_smoothing}, sort_keys=True)
    path = out / "skinned_rest.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as f:
            if str(f["key"]) == key and f["maps"].shape[0] == len(masks):
                return f["maps"].astype(np.float32)
    _log(f"dmap-train: skinning the rest garments of {len(masks)} samples (cached in {path})")
    maps = skinned_rest_maps(samples.dataset(), s.data.uv_resolution, masks, k=s.prior.skin_k,
                             smoothing=s.prior.skin_smoothing, progress=s.progress)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "skinned_rest.partial.npz"
    np.savez_compressed(tmp, maps=maps, key=np.array(key))
    os.replace(tmp, path)
    return maps


def run_prior(s: TrainSettings, out: Path, cfg_yaml: str) -> dict:
    """``task=prior``: trains the UV diffusion prior on the samples' posed UV maps."""
    from dmap.diffusion.guidance import UVNormaliser
    from dmap.train.data import PriorDataset, fit_normaliser, residual_maps, uv_maps, warn_missing
    from dmap.train.diffusion import train_diffusion

    samples = _prepare_run(s, out)
    if not s.resume:
        _clear_run(s, out)
    warn_missing(samples, _log)
    r = s.data.uv_resolution
    unet = unet_config(s)
    train = diffusion_train_config(s)
    ckpt_cfg = out / "checkpoint" / "config.json"
    normaliser = None
    if s.resume and ckpt_cfg.is_file():
        meta = json.loads(ckpt_cfg.read_text()).get("metadata", {})
        trained_in = meta.get("frame", "world")
        if trained_in != s.prior.frame:
            raise ConfigError(f"the prior run {out} was trained in the {trained_in} frame; resume it with "
                              f"prior.frame={trained_in} or train into a new out_dir")
        trained_target = meta.get("target", "position")
        if trained_target != s.prior.target:
            raise ConfigError(f"the prior run {out} models the {trained_target}; resume it with "
                              f"prior.target={trained_target} or train into a new out_dir")
        trained_skin = meta.get("skinning") or {}
        if trained_target == "residual" and trained_skin != {"k": s.prior.skin_k, "smoothing": s.prior.skin_smoothing}:
            raise ConfigError(f"the prior run {out} was trained with other skinning weights; resume it with "
                              f"prior.skin_k={trained_skin.get('k')} prior.skin_smoothing={trained_skin.get('smoothing')} "
                              "or train into a new out_dir")
        if "normaliser" in meta:
            normaliser = UVNormaliser.from_dict(meta["normaliser"])
    maps = uv_maps(samples.dataset(), r, progress=s.progress, frame=s.prior.frame)
    extra: dict[str, Any] = {}
    if s.prior.target == "residual":
        base = _skinned_rest_cache(s, out, samples, maps[1])
        maps = (residual_maps(maps[0], maps[1], base), maps[1], maps[2])
        extra = {"skinning": {"k": s.prior.skin_k, "smoothing": s.prior.skin_smoothing}}
    if normaliser is None:  # residuals against ISP's G_rest at run time exceed the simulated ones
        normaliser = fit_normaliser(None, r, maps=maps, margin=RESIDUAL_MARGIN if s.prior.target == "residual" else 1.05)
    dataset = PriorDataset(None, r, normaliser, maps=maps)
    metadata = {"normaliser": normaliser.to_dict(), "uv_resolution": r, "categories": list(CATEGORIES),
                "frame": s.prior.frame, "target": s.prior.target, **extra,
                "layout": "x0 (4, R, 2R) = [U normalised (3); M in {-1, 1}], front columns [0, R), back [R, 2R)"}
    _write_run(s, out, samples, {"unet": unet.to_dict(), "train": train.to_dict(), "metadata": metadata},
               cfg_yaml)
    start = _prior_step(out)
    _log(f"dmap-train: prior on {len(dataset)} UV maps ({r}x{2 * r}), steps {start} -> {train.steps}, "
         f"run folder {out}")
    t0 = time.perf_counter()
    try:
        result = train_diffusion(dataset, unet, train, out, resume=True, metadata=metadata)
    except ValueError as exc:
        if "differs from the requested" in str(exc):
            raise ConfigError(f"{exc}") from None
        raise
    seconds = time.perf_counter() - t0
    logs = _read_jsonl(out / "loss.jsonl", result.step)
    tail = [rec["loss"] for rec in logs[-10:]]
    metrics = {"step": result.step, "final": logs[-1] if logs else None,
               "loss_last_10_logs": round(sum(tail) / len(tail), 6) if tail else None,
               "seconds": round(seconds, 2),
               "seconds_per_step": _seconds_per_step(logs, start, "time_s"),
               "device": str(next(result.model.parameters()).device)}
    _write_metrics(out, metrics)
    _log(f"dmap-train: prior step {result.step}, loss {metrics['loss_last_10_logs']}, "
         f"{metrics['seconds_per_step']} s/step on {metrics['device']}")
    return metrics


def _run_metrics(run: Path, step: int, log_name: str) -> dict:
    """Metrics of a run folder at checkpoint ``step`` (``metrics.json`` when it is that recent).

    ``loss_mean_last_10_logs`` (the mean ``loss`` of the last 10 log lines up to ``step``) is added
    either way: one log line of a diffusion loss is too noisy to compare runs by.
    """
    logs = _read_jsonl(run / log_name, step)
    losses = [float(r["loss"]) for r in logs[-10:] if isinstance(r.get("loss"), (int, float))]
    mean_loss = sum(losses) / len(losses) if losses else None
    path = run / METRICS_FILE
    if path.is_file():
        m = json.loads(path.read_text())
        if m.get("step") == step:
            return dict(m, loss_mean_last_10_logs=mean_loss)
    return {"step": step, "final": logs[-1] if logs else None, "loss_mean_last_10_logs": mean_loss}


def run_bundle(s: TrainSettings, out: Path) -> Path:
    """``task=bundle``: copies the latest ISP and/or prior checkpoints into a weight bundle."""
    from dmap.disp.bundle import isp_part, part_from_bundle, prior_part, write_disp_bundle

    b = s.bundle
    parts = []
    if b.isp_run is not None:
        run = Path(b.isp_run)
        info = _bundle_run(run, Task.isp)
        step = _isp_step(run)
        weights, cfg = run / "checkpoint.safetensors", run / "checkpoint.json"
        if step == 0 or not weights.is_file() or not cfg.is_file():
            raise InputError(f"{run} has no ISP checkpoint; train one with dmap-train task=isp out_dir={run}")
        parts.append(isp_part(weights, cfg, step=step, run=run, run_config=info.get("config", {}).get("isp"),
                              metrics=_run_metrics(run, step, "losses.jsonl"), data=info.get("data")))
    elif b.isp_bundle is not None:
        parts.append(part_from_bundle(b.isp_bundle, "isp"))
    if b.prior_run is not None:
        from dmap.train.diffusion import EMA_FILE

        run = Path(b.prior_run)
        info = _bundle_run(run, Task.prior)
        ckpt = run / "checkpoint"
        step = _prior_step(run)
        if step == 0 or not (ckpt / "config.json").is_file():
            raise InputError(f"{run} has no prior checkpoint; train one with dmap-train task=prior out_dir={run}")
        ema = b.prior_weights == "ema" and (ckpt / EMA_FILE).is_file()
        parts.append(prior_part(ckpt, EMA_FILE if ema else "model.safetensors", ema=ema, dtype=b.prior_dtype,
                                step=step, run=run, run_config=info.get("config"),
                                metrics=_run_metrics(run, step, "loss.jsonl"), data=info.get("data")))
    elif b.prior_bundle is not None:
        parts.append(part_from_bundle(b.prior_bundle, "prior"))
    bundle = write_disp_bundle(out, b.name, parts)
    _log(f"dmap-train: wrote bundle {out} ({', '.join(p.name for p in parts)}; "
         f"{len(bundle.manifest['files'])} files)")
    return out


def _bundle_run(run: Path, task: Task) -> dict:
    if not run.is_dir():
        raise InputError(f"run folder {run} does not exist; train it with dmap-train task={task.value} out_dir={run}")
    info = _read_run(run)
    if info is None:
        raise InputError(f"{run} is no dmap-train run folder (no {RUN_FILE})")
    if info.get("task") != task.value:
        raise InputError(f"{run} is a task={info.get('task')} run, not task={task.value}")
    return info


def run(cfg: Any) -> Any:
    """Runs the task of a composed config."""
    from omegaconf import OmegaConf

    s = settings_from_cfg(cfg)
    validate(s)
    if s.task != Task.bundle:
        _check_device(s.device)
    _set_threads(s)
    out = _default_out_dir(s)
    if s.task == Task.bundle:
        return run_bundle(s, out)
    cfg_yaml = OmegaConf.to_yaml(cfg)
    return run_isp(s, out, cfg_yaml) if s.task == Task.isp else run_prior(s, out, cfg_yaml)


# ------------------------------------------------------------------------------- entry point
def _preflight(argv: Sequence[str]) -> None:
    from hydra import compose, initialize_config_module
    from hydra.core.global_hydra import GlobalHydra

    from dmap.cli.config import CONFIG_MODULE, one_line_config_error

    GlobalHydra.instance().clear()
    try:
        with initialize_config_module(config_module=CONFIG_MODULE, version_base="1.3"):
            cfg = compose(config_name=CONFIG_NAME, overrides=list(argv))
    except Exception as exc:
        raise ConfigError(_enum_error(exc) or one_line_config_error(exc)) from None
    finally:
        GlobalHydra.instance().clear()
    s = settings_from_cfg(cfg)
    validate(s)
    if s.task != Task.bundle:
        _check_device(s.device)
        from dmap.train.data import select_samples

        out = _default_out_dir(s)
        fresh = not (out / RUN_FILE).is_file() or not s.resume
        if fresh and s.data.sample_list is not None:
            _frozen_samples(s)  # fails early on a missing sample
        elif fresh:
            select_samples(s.data.root, s.data.categories, s.data.split)  # fails early on no data


def _enum_error(exc: BaseException) -> str | None:
    """OmegaConf reports a bad enum value as 'Invalid value ...'; name the key and the options."""
    cur: BaseException | None = exc
    for _ in range(5):
        if cur is None:
            break
        text = str(cur)
        if "expected one of" in text:
            first = next(ln for ln in text.splitlines() if "expected one of" in ln).strip()
            key = next((ln.split(":", 1)[1].strip() for ln in text.splitlines()
                        if ln.strip().startswith("full_key:")), "")
            return f"unknown {key or 'value'}: {first}"
        cur = cur.__cause__ or cur.__context__
    return None


def main(argv: Sequence[str] | None = None) -> None:
    """Console entry point."""
    argv = list(sys.argv[1:] if argv is None else argv)
    _store_schema()
    if not any(a in ("-m", "--multirun") for a in argv) and not any(a.startswith("--") for a in argv):
        run_guarded(lambda: _preflight(argv))

    import hydra

    from dmap.cli.config import CONFIG_MODULE

    @hydra.main(version_base="1.3", config_path=f"pkg://{CONFIG_MODULE}", config_name=CONFIG_NAME)
    def _task(cfg: Any) -> None:
        run_guarded(lambda: run(cfg))

    saved = sys.argv
    sys.argv = [saved[0] if saved else "dmap-train", *argv]
    try:
        _task()
    finally:
        sys.argv = saved


if __name__ == "__main__":
    main()
