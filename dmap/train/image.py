"""Training of the image-space models: back normals (paper Sec. 4.1) and the mapping (Sec. 4.2).

Both models are one network per stage conditioned on the garment category (a class embedding),
in two variants:

* ``regression``: one forward pass ``x_0 = f(conditions)``, trained by a masked MSE on ``x_0``;
* ``diffusion``: the paper's conditional DDPM ``eps(x_t, t, conditions)`` with its loss, or
  (``objective=x0``) the same DDPM predicting ``x_0``, which, started from a regression model
  (``init_from``), samples the regression's output from its first step (``dmap.train.diffusion``).

The data are many rendered views per drape (:mod:`dmap.mapping.views`), cached once before the
loop and augmented per item (noisy N_F and N_B, a shifted body, ragged masks), so the networks are
not trained only on perfect oracle inputs. The loop itself is :func:`dmap.train.diffusion.train_diffusion`
(resumable checkpoints, EMA, a progress bar and a JSONL loss log).

Run-folder layout: ``checkpoint/`` (see ``dmap.train.diffusion``), ``loss.jsonl`` and ``run.json``
(settings, the sample list's digest and the view cache it trained on).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import List, Optional
from pathlib import Path
from typing import Any, Callable

from dmap._settings import Choice, settings_dict
from dmap.errors import ConfigError
from dmap.mapping import conditions as C
from dmap.mapping.views import Augmentation, ViewCacheSettings

RUN_FILE = "run.json"


class ImageModel(Choice):
    """Which image-space model."""

    back_normals = "back_normals"
    mapping = "mapping"


class Variant(Choice):
    """Single-pass regression or the paper's conditional diffusion model."""

    regression = "regression"
    diffusion = "diffusion"


class DiffusionObjective(Choice):
    """What the diffusion variant's network predicts: the noise (the paper's loss) or ``x_0``."""

    epsilon = "epsilon"
    x0 = "x0"


CHANNELS = {
    ImageModel.back_normals: (C.BACK_NORMAL_COND_CHANNELS, C.BACK_NORMAL_TARGET_CHANNELS),
    ImageModel.mapping: (C.MAPPING_COND_CHANNELS, C.MAPPING_TARGET_CHANNELS),
}
"""(condition channels, target channels) of each model (``dmap.mapping.conditions``)."""


@dataclass
class NetworkSettings:
    """The UNet of an image model (``dmap.diffusion.unet.UNetConfig``; channel counts follow the model).

    The default is small enough to train on two CPU cores (2.1M parameters, ~4 MB in fp16); the
    paper-scale network is ``block_out_channels=[64,128,256,256] norm_num_groups=32`` at
    ``views.resolution=192`` on a GPU.
    """

    block_out_channels: List[int] = field(default_factory=lambda: [32, 48, 64, 96])
    layers_per_block: int = 1
    attention_levels: int = 1
    norm_num_groups: int = 16
    attention_head_dim: int = 8


@dataclass
class ImageTrainSettings:
    """Everything a run of ``dmap-train task=back_normals|mapping`` trains with.

    Attributes:
        model: back normals or mapping.
        variant: regression (default) or diffusion.
        objective: the diffusion variant's loss: ``epsilon`` (the paper's) or ``x0`` (the network
            predicts ``x_0``; with ``init_from`` a regression model it starts as that model).
        views: what the view cache renders.
        augmentation: imperfections of the conditions during training.
        network: the UNet.
        train: optimisation (``dmap.train.diffusion.TrainConfig`` fields; ``decay_from`` starts a
            cosine decay of the learning rate to ``lr_floor * lr`` at ``steps``, ``dmap.train.lr``).
        init_from: a model folder (``config.json`` + weights, e.g. ``<bundle>/mapping`` of a shipped
            bundle) whose weights start a fresh run (a run with a checkpoint resumes from it instead).
        cache_root: parent folder of view caches.
        cache_workers: processes rendering the cache.
    """

    model: ImageModel = ImageModel.mapping
    variant: Variant = Variant.regression
    objective: DiffusionObjective = DiffusionObjective.epsilon
    views: ViewCacheSettings = field(default_factory=ViewCacheSettings)
    augmentation: Augmentation = field(default_factory=Augmentation)
    network: NetworkSettings = field(default_factory=NetworkSettings)
    steps: int = 6000
    batch_size: int = 8
    lr: float = 1e-3
    warmup_steps: int = 200
    decay_from: Optional[int] = None
    lr_floor: float = 0.05
    ema_decay: float = 0.999
    checkpoint_every: int = 100
    log_every: int = 10
    seed: int = 0
    device: str = "auto"
    num_workers: int = 0
    progress: bool = True
    init_from: Optional[str] = None
    cache_root: str = ".cache/views"
    cache_workers: int = 1


def unet_config(s: ImageTrainSettings) -> Any:
    """The ``UNetConfig`` of a run: conditions and target channels from the model, a category embedding."""
    from dmap.diffusion.unet import UNetConfig
    from dmap.types import CATEGORIES

    cond, target = CHANNELS[s.model]
    n = s.network
    return UNetConfig(
        in_channels=0 if s.variant == Variant.regression else target,
        out_channels=target, cond_channels=cond,
        sample_size=(s.views.resolution, s.views.resolution),
        block_out_channels=tuple(n.block_out_channels), layers_per_block=n.layers_per_block,
        attention_levels=n.attention_levels, num_class_embeds=len(CATEGORIES),
        norm_num_groups=n.norm_num_groups, attention_head_dim=n.attention_head_dim)


def train_config(s: ImageTrainSettings) -> Any:
    from dmap.train.diffusion import TrainConfig

    return TrainConfig(steps=s.steps, batch_size=s.batch_size, lr=s.lr, warmup_steps=s.warmup_steps,
                       decay_from=s.decay_from, lr_floor=s.lr_floor, ema_decay=s.ema_decay,
                       checkpoint_every=s.checkpoint_every, log_every=s.log_every,
                       objective="regression" if s.variant == Variant.regression else s.objective.value,
                       seed=s.seed, device=s.device, num_workers=s.num_workers, progress=s.progress)


def prepare_views(data_root: str, s: ImageTrainSettings, log: Callable[[str], None] = print) -> Path:
    """Render (or reuse) the view cache of every sample under ``data_root`` (all splits)."""
    from dmap.mapping.views import build_view_cache
    from dmap.train.data import select_samples

    samples = select_samples(data_root, split="all")
    return build_view_cache(samples.paths(), s.cache_root, s.views, samples.sha256(),
                            workers=s.cache_workers, progress=s.progress, log=log)


def train_image_model(data_root: str, out_dir: str | Path, s: ImageTrainSettings, resume: bool = True,
                      log: Callable[[str], None] = print, max_drapes: int | None = None) -> Any:
    """Train (or resume) one image model on the train split of ``data_root``.

    Args:
        data_root: a ``dmap-synth`` dataset folder.
        out_dir: run folder.
        s: settings.
        resume: continue from ``out_dir``'s checkpoint (same network required).
        log: receives progress lines.
        max_drapes: train on only this many drapes (tests).

    Returns:
        ``dmap.train.diffusion.TrainResult``.
    """
    from dmap.mapping.views import ViewDataset
    from dmap.train.diffusion import train_diffusion

    if s.variant == Variant.diffusion and s.batch_size < 2:
        raise ConfigError("the diffusion variant needs batch_size >= 2")
    out = Path(out_dir)
    cache = prepare_views(data_root, s, log)
    data = ViewDataset(cache, s.model.value, augmentation=s.augmentation, seed=s.seed, split="train",
                       max_drapes=max_drapes)
    log(f"{s.model.value} ({s.variant.value}): {len(data)} views of the train split from {cache}")
    out.mkdir(parents=True, exist_ok=True)
    record = {"task": s.model.value, "settings": settings_dict(s), "data_root": str(data_root),
              "view_cache": str(cache), "num_views": len(data)}
    (out / RUN_FILE).write_text(json.dumps(record, indent=2))
    meta = {"image_model": s.model.value, "variant": s.variant.value,
            "conditions": list(C.BACK_NORMAL_COND_NAMES if s.model == ImageModel.back_normals else C.MAPPING_COND_NAMES),
            "targets": list(C.BACK_NORMAL_TARGET_NAMES if s.model == ImageModel.back_normals else C.MAPPING_TARGET_NAMES),
            "depth_scale": C.DEPTH_SCALE, "num_parts": C.NUM_PARTS}
    init = None
    if s.init_from and not (out / "checkpoint" / "state.json").is_file():
        from dmap.mapping.checkpoint import resolve_weights, weights_file

        folder = resolve_weights(s.init_from)
        init = weights_file(folder)
        log(f"starting from the weights of {folder}")
    return train_diffusion(data, unet_config(s), train_config(s), out_dir=out, resume=resume, metadata=meta,
                           init_weights=init)


IMAGE_BUNDLE_FORMAT = "dmap.image-model-bundle"


def bundle_image_models(runs: dict[str, str | Path], out_dir: str | Path, metrics: dict | None = None,
                        dtype: str = "float16", log: Callable[[str], None] = print) -> Path:
    """Copy the EMA weights of image-model runs into a weight bundle with a manifest.

    Args:
        runs: ``{"back_normals": run folder, "mapping": run folder}`` (either may be missing).
        out_dir: the bundle folder (``<out_dir>/<model>/config.json + model.safetensors``,
            ``manifest.json``); written beside, then moved into place.
        metrics: validation metrics to record.
        dtype: ``float16`` (stored halves, loaded as float32) or ``float32``.

    Returns:
        The bundle folder.
    """
    import shutil

    import torch
    from safetensors.torch import load_file, save_file

    from dmap.disp.bundle import sha256_of
    from dmap.train.data import data_record, select_samples

    out = Path(out_dir)
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    manifest: dict[str, Any] = {"format": IMAGE_BUNDLE_FORMAT, "models": {}, "metrics": metrics or {}}
    for model, run in runs.items():
        run = Path(run)
        ckpt = run / "checkpoint"
        weights = ckpt / ("ema.safetensors" if (ckpt / "ema.safetensors").is_file() else "model.safetensors")
        if not weights.is_file():
            raise ConfigError(f"{run} has no checkpoint to bundle; train it first")
        state = load_file(str(weights))
        if dtype == "float16":
            state = {k: v.to(torch.float16) if v.is_floating_point() else v for k, v in state.items()}
        (tmp / model).mkdir()
        save_file(state, str(tmp / model / "model.safetensors"))
        shutil.copy2(ckpt / "config.json", tmp / model / "config.json")
        record = json.loads((run / RUN_FILE).read_text())
        step = json.loads((ckpt / "state.json").read_text())["step"]
        samples = select_samples(record["data_root"], split="train")
        manifest["models"][model] = {
            "step": step, "settings": record["settings"], "num_views": record["num_views"],
            "data": data_record(samples), "dtype": dtype,
            "sha256": {f: sha256_of(tmp / model / f) for f in ("config.json", "model.safetensors")},
        }
        log(f"{model}: step {step} from {run}")
    (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
    shutil.rmtree(out, ignore_errors=True)
    tmp.replace(out)
    return out
