"""Settings of ``dmap-train task=photo`` and ``task=photo_bundle`` (fields ``photo`` and
``photo_bundle`` of ``dmap.train.settings.TrainSettings``); the training itself is
:mod:`dmap.train.photo`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from dmap._settings import Choice
from dmap.errors import ConfigError
from dmap.mapping.views import ViewCacheSettings
from dmap.photo.data import AppearanceAugmentation
from dmap.photo.losses import LossWeights
from dmap.photo.network import PhotoNetConfig


@dataclass
class PhotoTrainSettings:
    """Everything a run of ``dmap-train task=photo`` trains with.

    Attributes:
        network: the architecture (:class:`~dmap.photo.network.PhotoNetConfig`).
        views: what the photo view cache renders (yaws per drape, resolution, framing margin).
        augmentation: the appearance and geometry randomisation of training items.
        loss: weights of the loss terms and the heatmap width.
        steps: total optimisation steps (a resumed run continues up to it).
        batch_size: images per step.
        lr: peak AdamW learning rate (linear warm-up over ``warmup_steps``, then cosine to 5 %).
        weight_decay: AdamW weight decay.
        ema_decay: decay of the EMA weights that are validated and shipped.
        checkpoint_every: steps between checkpoints.
        log_every: steps between lines of ``loss.jsonl``.
        val_every: steps between validations (and one at the end).
        val_images: val-split views measured per validation (evenly spread; 0 = all).
        time_limit_min: stop after this many minutes of this invocation (0 = no limit).
        seed: seed of initialisation, data order and randomisation.
        progress: a tqdm bar.
        cache_root: parent folder of view caches (shared with the mapping networks' caches).
    """

    network: PhotoNetConfig = field(default_factory=PhotoNetConfig)
    views: ViewCacheSettings = field(default_factory=ViewCacheSettings)
    augmentation: AppearanceAugmentation = field(default_factory=AppearanceAugmentation)
    loss: LossWeights = field(default_factory=LossWeights)
    steps: int = 4000
    batch_size: int = 12
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    ema_decay: float = 0.998
    checkpoint_every: int = 100
    log_every: int = 10
    val_every: int = 250
    val_images: int = 120
    time_limit_min: float = 0.0
    seed: int = 0
    progress: bool = True
    cache_root: str = ".cache/views"


def validate_photo(s: PhotoTrainSettings) -> None:
    """Checks values that types cannot (one-line :class:`ConfigError`)."""
    checks = [
        (s.steps >= 0 and s.batch_size >= 1, "photo.steps must be >= 0 and photo.batch_size >= 1"),
        (s.lr > 0 and 0 <= s.ema_decay < 1, "photo.lr must be > 0 and photo.ema_decay in [0, 1)"),
        (min(s.checkpoint_every, s.log_every, s.val_every) >= 1,
         "photo.checkpoint_every, photo.log_every and photo.val_every must be >= 1"),
        (s.views.views_per_drape >= 1 and s.views.resolution % 16 == 0,
         "photo.views: views_per_drape >= 1 and a resolution divisible by 16"),
        (len(s.network.channels) == 5, "photo.network.channels needs 5 widths (strides 1, 2, 4, 8, 16)"),
        (s.time_limit_min >= 0 and s.val_images >= 0, "photo.time_limit_min and photo.val_images must be >= 0"),
    ]
    for ok, message in checks:
        if not ok:
            raise ConfigError(message)


class WeightsChoice(Choice):
    """Which weights of a photo run a bundle takes."""

    best = "best"
    last = "last"


@dataclass
class PhotoBundleSettings:
    """``task=photo_bundle``: a photo run's weights into a weight bundle with a manifest.

    Attributes:
        run: the run folder of ``task=photo`` (required).
        name: bundle name; the default folder is ``dmap_plugins/assets/weights/<name>``.
        weights: ``best`` (the best validation, default) or ``last`` (the EMA weights of the checkpoint).
        dtype: ``float16`` (default; loaded back as float32) or ``float32`` storage.
        val_images: val-split views measured for the manifest (0 = all).
    """

    run: Optional[str] = None
    name: str = "photo-local"
    weights: WeightsChoice = WeightsChoice.best
    dtype: str = "float16"
    val_images: int = 0


def validate_photo_bundle(b: PhotoBundleSettings) -> None:
    """Checks what types cannot (one-line :class:`ConfigError`)."""
    if not b.run:
        raise ConfigError("task=photo_bundle needs photo_bundle.run=<run folder of dmap-train task=photo>")
    if not b.name or "/" in b.name or b.name.startswith("."):
        raise ConfigError(f"photo_bundle.name {b.name!r} must be a plain folder name, e.g. photo-v1")
    if b.dtype not in ("float16", "float32"):
        raise ConfigError(f"photo_bundle.dtype={b.dtype!r} is not one of float16, float32")
