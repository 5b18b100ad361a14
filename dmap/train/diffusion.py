"""Training loop for the denoising networks (DISP prior, back-normal and mapping models).

Objectives:

* ``"epsilon"``: the DDPM loss ``E ||eps - eps_theta(sqrt(ab_t) x_0 + sqrt(1 - ab_t) eps, cond, t)||^2``
  (paper Sec. 3.2 and the mapping-model loss of Sec. 4.2);
* ``"x0"``: the same diffusion, the network predicting ``x_0`` instead of the noise,
  ``E ||x_0 - x_theta(x_t, cond, t)||^2`` (a deviation from the paper's loss, offered beside it; the
  samplers turn ``x_0`` into the noise it implies). Started from a regression model's weights
  (``init_weights``) it predicts the regression's ``x_0`` at every timestep from step 0
  (:func:`dmap.diffusion.unet.hold_time_embedding`) and learns from there to use ``x_t``;
* ``"regression"``: a single-pass model ``x_0 = f(cond)`` (``UNetConfig.in_channels = 0``), trained by
  MSE on ``x_0``: it converges in far fewer steps and is the first variant for the conditional stages
  (``DESIGN.md`` section 7).

The dataset yields dicts ``{"x0": (C, H, W), "cond": (Cc, H, W) optional, "category": int optional,
"loss_mask": (1 or C, H, W) optional}``; ``loss_mask`` weights the per-pixel squared error (a
regression target's pixels of weight 0 are left out; the diffusion objectives give every pixel at
least weight 1, since the sampler feeds every pixel of ``x_t`` back to the network).

Layout of ``out_dir``::

    checkpoint/config.json        UNetConfig + metadata (objective, schedule, train config, user extras)
    checkpoint/model.safetensors  weights
    checkpoint/ema.safetensors    EMA weights (if enabled)
    checkpoint/optimizer.pt       AdamW state (torch.save; loaded with weights_only=True)
    checkpoint/state.json         {"step": ...}
    loss.jsonl                    one JSON object per logged step

Under ``torchrun`` the loop is data-parallel (``dmap.train.distributed``): ``batch_size`` is the
global batch, split over the processes; rank 0 writes the folder.

``load_denoiser(out_dir / "checkpoint", weights_file="ema.safetensors")`` gives the model to sample with.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import torch
from torch import nn
from torch.utils.data import BatchSampler, DataLoader, Dataset, RandomSampler

from dmap._settings import Choice, nested
from dmap.diffusion.schedule import NoiseSchedule, ScheduleConfig
from dmap.train import distributed as ddp
from dmap.train.data import truncate_log
from dmap.train.lr import learning_rate
from dmap.diffusion.unet import (CONFIG_FILE, WEIGHTS_FILE, DenoiserModel, UNetConfig, hold_time_embedding,
                                 load_state_dict_checked, save_denoiser)

__all__ = ["Objective", "TrainConfig", "TrainResult", "train_diffusion", "EMA_FILE", "CHECKPOINT_DIR"]

CHECKPOINT_DIR = "checkpoint"
EMA_FILE = "ema.safetensors"
OPTIMIZER_FILE = "optimizer.pt"
STATE_FILE = "state.json"
LOG_FILE = "loss.jsonl"


class Objective(Choice):
    """What the network learns: the noise of a DDPM, ``x_0`` of a DDPM, or ``x_0`` in one pass (regression)."""

    epsilon = "epsilon"
    x0 = "x0"
    regression = "regression"


@dataclass
class TrainConfig:
    """Training settings.

    Attributes:
        steps: Total optimiser steps (a resumed run continues up to this number).
        batch_size: Samples per step: the global batch, split over the processes of a DDP run
            (``dmap.train.distributed``).
        lr: Peak AdamW learning rate.
        weight_decay: AdamW weight decay.
        betas: AdamW betas.
        warmup_steps: Linear learning-rate warm-up.
        decay_from: First step of a cosine learning-rate decay to ``lr * lr_floor`` at ``steps``
            (``None``: constant after the warm-up). A constant-rate run is annealed by resuming it
            with ``decay_from`` at its current step (``dmap.train.lr``).
        lr_floor: Final learning rate of the decay as a fraction of ``lr``.
        grad_clip: Max gradient norm (``None`` = no clipping).
        ema_decay: EMA decay of the weights (``None`` = no EMA); warmed up as
            ``min(decay, (1 + step) / (10 + step))``.
        objective: ``"epsilon"``, ``"x0"`` or ``"regression"`` (module docstring).
        schedule: Noise schedule (``epsilon`` and ``x0`` only).
        checkpoint_every: Steps between checkpoints (one is always written at the end).
        log_every: Steps between JSONL log lines (mean loss since the last line).
        seed: Seed of initialisation, data order, timesteps and noise.
        num_workers: DataLoader workers.
        device: ``"auto"`` (CUDA if available), ``"cpu"``, ``"cuda"``, ...
        progress: Show a tqdm bar.
    """

    steps: int = 10_000
    batch_size: int = 16
    lr: float = 2e-4
    weight_decay: float = 1e-2
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 100
    decay_from: int | None = None
    lr_floor: float = 0.05
    grad_clip: float | None = 1.0
    ema_decay: float | None = 0.999
    objective: Objective = Objective.epsilon
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    checkpoint_every: int = 250
    log_every: int = 10
    seed: int = 0
    num_workers: int = 0
    device: str = "auto"
    progress: bool = True

    def __post_init__(self) -> None:
        self.schedule = nested(ScheduleConfig, self.schedule)
        self.betas = tuple(float(b) for b in self.betas)
        try:
            self.objective = Objective(self.objective)
        except ValueError:
            raise ValueError(f"TrainConfig: objective {self.objective!r} not in {[o.value for o in Objective]}") from None
        if self.steps < 0 or self.batch_size < 1:
            raise ValueError("TrainConfig: steps must be >= 0 and batch_size >= 1")
        if not 0.0 <= self.lr_floor <= 1.0 or (self.decay_from is not None and self.decay_from < 0):
            raise ValueError(f"TrainConfig: lr_floor ({self.lr_floor}) must lie in [0, 1] and decay_from "
                             f"({self.decay_from}) be a step >= 0 or null")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary of these training settings (a task's settings that extend them, such as
        ``dmap.train.settings.PriorTask``, keep their own fields out)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(TrainConfig)}  # not a subclass's own
        return dict(d, objective=self.objective.value, schedule=self.schedule.to_dict(), betas=list(self.betas))


@dataclass
class TrainResult:
    """What :func:`train_diffusion` returns.

    Attributes:
        model: The trained network (raw weights), in eval mode.
        ema_model: The EMA network, or ``None`` without EMA. Sample with this one when present.
        step: Steps done in total.
        checkpoint_dir: Where the last checkpoint is.
    """

    model: DenoiserModel
    ema_model: DenoiserModel | None
    step: int
    checkpoint_dir: Path


def _resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _batches(dataset: Dataset, cfg: TrainConfig, start_epoch: int,
             world: ddp.World = ddp.World()) -> Iterator[dict[str, torch.Tensor]]:
    epoch = start_epoch
    drop_last = len(dataset) >= cfg.batch_size  # type: ignore[arg-type]
    while True:
        gen = torch.Generator().manual_seed(cfg.seed * 7919 + epoch)
        if world.distributed:  # the batches of one process (same draws from gen), each rank taking its slice
            order = BatchSampler(RandomSampler(dataset, generator=gen), cfg.batch_size, drop_last)
            loader = DataLoader(dataset, batch_sampler=ddp.ShardedBatchSampler(order, world.rank, world.size),
                                generator=gen, num_workers=cfg.num_workers)
        else:
            loader = DataLoader(dataset, batch_size=cfg.batch_size, shuffle=True, generator=gen,
                                drop_last=drop_last, num_workers=cfg.num_workers)
        for batch in loader:
            yield batch
        epoch += 1


@torch.no_grad()
def _ema_update(ema: nn.Module, model: nn.Module, decay: float) -> None:
    for e, p in zip(ema.state_dict().values(), model.state_dict().values()):
        if e.dtype.is_floating_point:
            e.lerp_(p, 1.0 - decay)
        else:
            e.copy_(p)


def _loss(model: DenoiserModel, batch: dict[str, torch.Tensor], cfg: TrainConfig,
          schedule: NoiseSchedule | None, gen: torch.Generator, device: torch.device,
          rows: tuple[int, int] | None = None) -> torch.Tensor:
    """The batch's loss; ``rows = (lo, total)``: the batch is rows ``lo...`` of a global batch of
    ``total`` (a DDP rank's slice), whose timesteps and noise are drawn whole and sliced alike."""
    config = ddp.unwrap(model).config
    x0 = batch["x0"].to(device, torch.float32)
    cond = batch.get("cond")
    cond = None if cond is None else cond.to(device, torch.float32)
    category = batch.get("category") if config.num_class_embeds is not None else None
    if config.num_class_embeds is not None and category is None:
        raise ValueError("train_diffusion: the model has a class embedding but the batch has no 'category'")
    if category is not None:
        category = torch.as_tensor(category).to(device, torch.long)
    diffusion = cfg.objective != Objective.regression
    if diffusion:
        bsz = x0.shape[0]
        lo, total = rows or (0, bsz)
        t = torch.randint(0, schedule.num_train_timesteps, (total,), generator=gen)[lo:lo + bsz].to(device)
        eps = torch.randn((total, *x0.shape[1:]), generator=gen)[lo:lo + bsz].to(device)
        x_t = schedule.q_sample(x0, t, eps)
        pred, target = model(x_t, t, cond, category), (eps if cfg.objective == Objective.epsilon else x0)
    else:
        pred, target = model(None, torch.zeros(x0.shape[0], dtype=torch.long, device=device),
                             cond, category), x0
    err = (pred - target).square()
    weight = batch.get("loss_mask")
    if weight is None:
        return err.mean()
    weight = weight.to(device, torch.float32).expand_as(err)
    if diffusion:
        # every pixel must be learned, also where the target does not matter (a normal outside the
        # garment): the sampler feeds the whole x_t back to the network, so a pixel left out of the
        # loss would drift and corrupt the rest. The mask only raises weights.
        weight = weight.clamp_min(1.0)
    return (err * weight).sum() / weight.sum().clamp_min(1.0)


def _write_checkpoint(out_dir: Path, model: DenoiserModel, ema: DenoiserModel | None,
                      optimizer: torch.optim.Optimizer, step: int, metadata: dict[str, Any]) -> Path:
    final = out_dir / CHECKPOINT_DIR
    tmp = out_dir / (CHECKPOINT_DIR + ".tmp")
    old = out_dir / (CHECKPOINT_DIR + ".old")
    shutil.rmtree(tmp, ignore_errors=True)
    save_denoiser(model, tmp, metadata=metadata)
    if ema is not None:
        from safetensors.torch import save_file

        save_file({k: v.detach().cpu().contiguous() for k, v in ema.state_dict().items()},
                  str(tmp / EMA_FILE))
    torch.save(optimizer.state_dict(), tmp / OPTIMIZER_FILE)
    (tmp / STATE_FILE).write_text(json.dumps({"step": step}))
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.rename(old)
    tmp.rename(final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def _save_checkpoint(world: ddp.World, out_dir: Path, model: DenoiserModel, ema: DenoiserModel | None,
                     optimizer: torch.optim.Optimizer, step: int, metadata: dict[str, Any]) -> Path:
    """Rank 0 writes the checkpoint (:func:`_write_checkpoint`); every rank waits until it is in place."""
    if world.main:
        _write_checkpoint(out_dir, model, ema, optimizer, step, metadata)
    ddp.barrier()
    return out_dir / CHECKPOINT_DIR


def train_diffusion(
    dataset: Dataset,
    unet_config: UNetConfig,
    train_config: TrainConfig | None = None,
    out_dir: str | Path = "outputs/diffusion",
    resume: bool = True,
    metadata: dict[str, Any] | None = None,
    init_weights: str | Path | None = None,
) -> TrainResult:
    """Train (or resume training) a denoising network.

    Args:
        dataset: Map-style dataset of dicts (see the module docstring).
        unet_config: Network settings; a regression model needs ``in_channels == 0`` and conditions.
        train_config: Training settings (defaults: :class:`TrainConfig`).
        out_dir: Output directory (checkpoint and loss log).
        resume: Continue from ``out_dir/checkpoint`` if it exists (the saved ``UNetConfig`` must
            equal ``unet_config``); otherwise start afresh (an old log is overwritten).
        metadata: JSON-serialisable extras stored with the checkpoint (e.g. ``UVNormaliser.to_dict()``).
        init_weights: a ``.safetensors`` file of the same network whose weights (and EMA) start a
            fresh run (ignored when resuming from a checkpoint); the optimiser starts afresh. The
            weights of a regression model may start a diffusion model (its input convolution is
            widened with zeros for ``x_t``; for the ``x0`` objective the time embedding is also held
            at its ``t = 0`` value, so the network starts as the regression).

    Returns:
        A :class:`TrainResult`.

    Under ``torchrun`` (``WORLD_SIZE > 1``) each process trains a DDP replica on its slice of every
    batch and rank 0 writes ``out_dir`` (``dmap.train.distributed``); the process group is created here
    (``gloo`` on the CPU, ``nccl`` on CUDA) unless the caller made one.
    """
    from tqdm.auto import tqdm

    cfg = train_config or TrainConfig()
    if cfg.objective == "regression" and unet_config.in_channels != 0:
        raise ValueError("train_diffusion: objective='regression' needs UNetConfig.in_channels == 0 "
                         "(the model sees only the conditions)")
    if cfg.objective != "regression" and unet_config.in_channels != unet_config.out_channels:
        raise ValueError(f"train_diffusion: objective={cfg.objective.value!r} needs in_channels == out_channels")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ddp.release_others()  # under dmap-train, rank 0 has prepared the run folder by now
    device = ddp.rank_device(_resolve_device(cfg.device))
    owned = ddp.init(device=device)
    world = ddp.world()
    torch.manual_seed(cfg.seed)
    model = DenoiserModel(unet_config, prediction="x0" if cfg.objective == Objective.x0 else "epsilon").to(device)
    ema = copy.deepcopy(model).requires_grad_(False) if cfg.ema_decay is not None else None
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.lr, betas=tuple(cfg.betas),
                                  weight_decay=cfg.weight_decay)
    schedule = NoiseSchedule(cfg.schedule) if cfg.objective != "regression" else None
    meta = {"objective": cfg.objective.value, "schedule": cfg.schedule.to_dict(), "train": cfg.to_dict(),
            **(metadata or {})}

    step = 0
    ckpt = out_dir / CHECKPOINT_DIR
    log_path = out_dir / LOG_FILE
    if resume and (ckpt / STATE_FILE).is_file():
        saved = json.loads((ckpt / CONFIG_FILE).read_text())["unet"]
        if UNetConfig.from_dict(saved) != unet_config:
            raise ValueError(f"{ckpt / CONFIG_FILE}: saved UNetConfig differs from the requested one; "
                             "use another out_dir or resume=False")
        load_state_dict_checked(model, ckpt / WEIGHTS_FILE)
        if ema is not None:
            if (ckpt / EMA_FILE).is_file():
                load_state_dict_checked(ema, ckpt / EMA_FILE)
            else:
                ema.load_state_dict(model.state_dict())
        optimizer.load_state_dict(torch.load(ckpt / OPTIMIZER_FILE, map_location=device,
                                             weights_only=True))
        step = int(json.loads((ckpt / STATE_FILE).read_text())["step"])
        if world.main:
            truncate_log(log_path, step)
    else:
        if world.main and log_path.exists():
            log_path.unlink()
        if init_weights is not None:
            if load_state_dict_checked(model, init_weights, widen_input=True) and cfg.objective == Objective.x0:
                hold_time_embedding(model, 0)
            if ema is not None:
                ema.load_state_dict(model.state_dict())

    n = len(dataset)  # type: ignore[arg-type]
    per_epoch = max(n // cfg.batch_size, 1) if n >= cfg.batch_size else 1
    rows = None
    if world.distributed:  # this rank's rows of every global batch
        rows = (ddp.shard(min(n, cfg.batch_size), world.rank, world.size)[0], min(n, cfg.batch_size))
    batches = _batches(dataset, cfg, start_epoch=step // per_epoch, world=world)
    for _ in range(step % per_epoch):  # replay the position inside the current epoch
        next(batches)

    net = ddp.wrap(model, device)
    net.train()
    bar = tqdm(total=cfg.steps, initial=step, disable=not (cfg.progress and world.main),
               desc=f"train {cfg.objective}")
    running, count, t0 = 0.0, 0, time.perf_counter()
    with log_path.open("a") if world.main else contextlib.nullcontext() as log:
        while step < cfg.steps:
            batch = next(batches)
            gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
            lr = learning_rate(step, cfg.lr, warmup_steps=cfg.warmup_steps, steps=cfg.steps,
                               decay_from=cfg.decay_from, floor=cfg.lr_floor)
            for group in optimizer.param_groups:
                group["lr"] = lr
            loss = _loss(net, batch, cfg, schedule, gen, device, rows)
            if not torch.isfinite(loss):
                raise FloatingPointError(f"train_diffusion: non-finite loss at step {step}")
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = (torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
                         if cfg.grad_clip is not None else torch.tensor(float("nan")))
            optimizer.step()
            step += 1
            if ema is not None:
                _ema_update(ema, model, min(cfg.ema_decay, (1 + step) / (10 + step)))
            running += loss.item()
            count += 1
            bar.update(1)
            if step % cfg.log_every == 0 or step == cfg.steps:
                mean = ddp.mean_over_ranks(running / count)
                bar.set_postfix(loss=f"{mean:.4f}")
                if log is not None:
                    record = {"step": step, "loss": mean, "lr": lr, "grad_norm": float(grad_norm),
                              "time_s": round(time.perf_counter() - t0, 3)}
                    if world.distributed:
                        record["world_size"] = world.size
                    log.write(json.dumps(record) + "\n")
                    log.flush()
                running, count = 0.0, 0
            if step % cfg.checkpoint_every == 0 and step < cfg.steps:
                _save_checkpoint(world, out_dir, model, ema, optimizer, step, meta)
    bar.close()
    ckpt = _save_checkpoint(world, out_dir, model, ema, optimizer, step, meta)
    ddp.teardown(owned)
    model.eval()
    if ema is not None:
        ema.eval()
    return TrainResult(model=model, ema_model=ema, step=step, checkpoint_dir=ckpt)
