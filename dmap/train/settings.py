"""Settings of ``dmap-train``: which task, on which data, with the method's own training configs.

Each task's settings extend the method's own dataclass with what the task adds around it, as the
``disp`` plugin's config extends the DISP settings: ``isp`` is a
:class:`~dmap.train.isp.ISPTrainConfig` (its ``model`` an :class:`~dmap.isp.networks.ISPConfig`)
plus the pattern-only garments and the IoU check; ``prior`` is a
:class:`~dmap.train.diffusion.TrainConfig` plus its :class:`~dmap.diffusion.unet.UNetConfig`
(``prior.unet``) and what the prior models. So every setting has one home and one default, and the
override paths are the field paths (``isp.model.width``, ``prior.batch_size``,
``prior.unet.block_out_channels``). The composed config is :class:`TrainSettings`
(``conf/train.yaml``); :func:`validate` checks what types cannot.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

from omegaconf import MISSING

from dmap._settings import Choice, as_choice
from dmap.diffusion.unet import UNetConfig
from dmap.errors import ConfigError
from dmap.isp.networks import ISPConfig
from dmap.train.data import LABEL_VOCABULARY
from dmap.train.diffusion import Objective, TrainConfig
from dmap.train.distributed import Backend
from dmap.train.image import ImageModel, ImageTrainSettings
from dmap.train.isp import ISPTrainConfig
from dmap.train.photo_settings import PhotoBundleSettings, PhotoTrainSettings, validate_photo, validate_photo_bundle
from dmap.types import CATEGORIES

__all__ = ["Task", "Split", "Frame", "Target", "PriorWeights", "PriorDtype", "DataSettings", "ISPTask",
           "PriorTask", "BundleSettings", "TrainSettings", "validate", "unet_config"]


class Task(Choice):
    """What ``dmap-train`` does (``dmap.train.tasks.TASKS`` has the function of each)."""

    isp = "isp"
    prior = "prior"
    bundle = "bundle"
    back_normals = "back_normals"
    mapping = "mapping"
    image_bundle = "image_bundle"
    photo = "photo"
    photo_bundle = "photo_bundle"


class Split(Choice):
    """The deterministic splits of a dataset (``dmap.synth.dataset.split_of``), or all of them."""

    train = "train"
    val = "val"
    test = "test"
    all = "all"


class Frame(Choice):
    """Where the prior sees the garments (``dmap.geometry.frames.FRAMES``)."""

    body = "body"
    world = "world"


class Target(Choice):
    """What the prior models (``dmap.geometry.frames.PRIOR_TARGETS``)."""

    position = "position"
    residual = "residual"


class PriorWeights(Choice):
    """Which weights of a prior run a bundle takes."""

    ema = "ema"
    raw = "raw"


class PriorDtype(Choice):
    """The precision a bundle stores the prior's weights in."""

    float16 = "float16"
    float32 = "float32"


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
    split: Split = Split.train
    uv_resolution: int = 64
    sample_list: Optional[str] = None


def _task_isp_model() -> ISPConfig:
    """The ISP a run trains: one model for all categories over the label vocabulary of the world."""
    return ISPConfig(label_names=LABEL_VOCABULARY, categories=CATEGORIES, conditioning="embedding")


@dataclass
class ISPTask(ISPTrainConfig):
    """``task=isp``: ISP's training config (paper Sec. 3.1) and what the task adds around it.

    ``model`` is one embedding-conditioned ISP over all categories whose label vocabulary is
    ``dmap.train.data.LABEL_VOCABULARY``; its ``rest_anchor`` (``joint``, ``dmap.isp.anchor``) says
    whether the atlas learns rest positions relative to the rest body's anchor joint.

    Attributes:
        extra_patterns_per_category: pattern-only garments drawn per category
            (``dmap.synth.patterns.sample_pattern``; SDF and label loss only).
        iou_garments_per_category: garments per category whose panel-mask IoU is reported.
    """

    model: ISPConfig = field(default_factory=_task_isp_model)
    extra_patterns_per_category: int = 64
    iou_garments_per_category: int = 32


@dataclass
class PriorTask(TrainConfig):
    """``task=prior``: the UV prior's training config (paper Sec. 3.2) and what the task adds.

    One category-conditioned model (class embedding over ``dmap.types.CATEGORIES``); its UNet is
    ``unet`` (``in_channels = out_channels = 4``, no conditions; ``sample_size`` is set to
    ``(R, 2R)`` from ``data.uv_resolution``).

    ``frame`` is where the prior sees the garments (``dmap.geometry.frames``): ``body`` (default:
    before the view rotation, so every training garment faces the same way) or ``world`` (as the
    images see them; the priors of ``disp-v1`` and ``disp-v3``). It is stored in the checkpoint's
    metadata; a resumed run keeps the frame it was started with.

    ``target`` is what the prior models: ``position`` (the paper: the posed UV map ``U`` itself)
    or ``residual`` (*deviation*: ``U`` minus the sample's rest garment skinned to its body,
    ``dmap.train.data.skinned_rest_maps``, in the body frame; at reconstruction time the ``disp``
    prior adds back ISP's ``G_rest`` skinned to the body estimate). ``skin_k`` and
    ``skin_smoothing`` are the skinning weights' ``k`` and ``smoothing`` (as ``isp_skinning``); all
    three are stored in the checkpoint.
    """

    unet: UNetConfig = field(default_factory=UNetConfig)
    frame: Frame = Frame.body
    target: Target = Target.position
    skin_k: int = 8
    skin_smoothing: int = 50

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.unet, dict):
            self.unet = UNetConfig(**self.unet)
        self.frame = as_choice(Frame, self.frame, "prior.frame")
        self.target = as_choice(Target, self.target, "prior.target")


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
    prior_weights: PriorWeights = PriorWeights.ema
    prior_dtype: PriorDtype = PriorDtype.float16


@dataclass
class ImageBundleSettings:
    """``task=image_bundle``: the image-model runs that go into a weight bundle.

    Attributes:
        name: bundle name; the default folder is ``dmap_plugins/assets/weights/<name>``.
        back_normals_run: run folder of ``task=back_normals`` (``None``: not in the bundle).
        mapping_run: run folder of ``task=mapping`` (``None``: not in the bundle).
        dtype: ``float16`` (default) or ``float32`` storage of the EMA weights.
    """

    name: str = "mapping-local"
    back_normals_run: Optional[str] = None
    mapping_run: Optional[str] = None
    dtype: PriorDtype = PriorDtype.float16


@dataclass
class TrainSettings:
    """Top level of ``conf/train.yaml``.

    Attributes:
        task: ``isp``, ``prior`` or ``bundle`` (required).
        out_dir: run folder (default ``runs/<task>``) or, for ``bundle``, the bundle folder.
        threads: ``torch.set_num_threads`` (0 = torch's default).
        resume: continue from the checkpoint in ``out_dir``; ``false`` deletes it and starts afresh.
        ddp_backend: the collective backend when ``torchrun`` starts several processes (``prior``,
            ``back_normals``, ``mapping``; ``dmap.train.distributed``): ``auto`` (``nccl`` when the
            task's device is CUDA, else ``gloo``), ``gloo`` or ``nccl``.
        data: the training data.
        isp: ``task=isp`` (steps, seed, progress bars, the model, ... of the ISP run).
        prior: ``task=prior`` (steps, seed, device -- ``auto`` trains on CUDA when there is one --,
            progress bars, the UNet, ... of the prior run).
        bundle: ``task=bundle``.
        back_normals: ``task=back_normals`` (the back-normal model, ``dmap.train.image``).
        mapping: ``task=mapping`` (the mapping model).
        image_bundle: ``task=image_bundle``.
        photo: ``task=photo`` (the photo network: mask and category, N_F, keypoints; ``dmap.train.photo``).
        photo_bundle: ``task=photo_bundle``.
    """

    task: Task = MISSING
    out_dir: Optional[str] = None
    threads: int = 0
    resume: bool = True
    ddp_backend: Backend = Backend.auto
    data: DataSettings = field(default_factory=DataSettings)
    isp: ISPTask = field(default_factory=ISPTask)
    prior: PriorTask = field(default_factory=PriorTask)
    bundle: BundleSettings = field(default_factory=BundleSettings)
    back_normals: ImageTrainSettings = field(default_factory=lambda: ImageTrainSettings(model=ImageModel.back_normals))
    mapping: ImageTrainSettings = field(default_factory=lambda: ImageTrainSettings(model=ImageModel.mapping))
    image_bundle: ImageBundleSettings = field(default_factory=ImageBundleSettings)
    photo: PhotoTrainSettings = field(default_factory=PhotoTrainSettings)
    photo_bundle: PhotoBundleSettings = field(default_factory=PhotoBundleSettings)


def _check(cond: bool, message: str) -> None:
    if not cond:
        raise ConfigError(message)


def unet_config(s: TrainSettings) -> UNetConfig:
    """The prior's ``UNetConfig``: ``prior.unet`` at ``(R, 2R)`` (``R = data.uv_resolution``)."""
    from dataclasses import replace

    r = s.data.uv_resolution
    try:
        return replace(s.prior.unet, sample_size=(r, 2 * r))
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"invalid prior.unet settings: {exc}") from None


def validate(s: TrainSettings) -> None:
    """Checks values that types cannot (raises :class:`ConfigError` with one line)."""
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
        return
    if s.task == Task.image_bundle:
        b = s.image_bundle
        _check(b.back_normals_run is not None or b.mapping_run is not None,
               "task=image_bundle needs image_bundle.back_normals_run=<run folder> and/or image_bundle.mapping_run=<run folder>")
        _check(bool(b.name) and "/" not in b.name and not b.name.startswith("."),
               f"image_bundle.name {b.name!r} must be a plain folder name, e.g. mapping-v5")
        return
    if s.task == Task.photo:
        validate_photo(s.photo)
        return
    if s.task == Task.photo_bundle:
        validate_photo_bundle(s.photo_bundle)
        return
    if s.task in (Task.back_normals, Task.mapping):
        m = getattr(s, s.task.value)
        _check(m.model.value == s.task.value, f"{s.task.value}.model must be {s.task.value}")
        _check(m.steps >= 0 and m.batch_size >= 1, f"{s.task.value}.steps must be >= 0 and batch_size >= 1")
        _check(m.views.views_per_drape >= 1 and m.views.resolution % 8 == 0,
               f"{s.task.value}.views: views_per_drape >= 1 and a resolution divisible by 8")
        _check(m.variant.value == "diffusion" or m.objective.value == "epsilon",
               f"{s.task.value}.objective={m.objective.value} is an objective of the diffusion variant; "
               f"add {s.task.value}.variant=diffusion")
        _check(m.init_from is None or Path(m.init_from).exists() or "://" in m.init_from,
               f"{s.task.value}.init_from={m.init_from} does not exist; name a model folder (config.json + weights)")
        return
    bad = [c for c in s.data.categories if c not in CATEGORIES]
    _check(not bad and bool(s.data.categories),
           f"data.categories: unknown {bad or '(empty)'}; choose from {', '.join(CATEGORIES)}")
    _check(s.data.uv_resolution >= 8, f"data.uv_resolution must be >= 8, got {s.data.uv_resolution}")
    if s.task == Task.isp:
        i = s.isp
        _check(i.steps >= 0, f"isp.steps must be >= 0, got {i.steps}")
        _check(i.extra_patterns_per_category >= 0, "isp.extra_patterns_per_category must be >= 0")
        _check(i.log_every >= 1 and i.checkpoint_every >= 1, "isp.log_every and isp.checkpoint_every must be >= 1")
        _check(i.init_from is None or Path(i.init_from).is_file(),
               f"isp.init_from={i.init_from} is not a file; name an ISP model (isp.safetensors of a run)")
        for name in ("garments_per_step", "points_per_garment", "atlas_points_per_garment", "pool_size"):
            _check(getattr(i, name) >= 1, f"isp.{name} must be >= 1, got {getattr(i, name)}")
        _check(0.0 <= i.atlas_jitter <= 1.0, f"isp.atlas_jitter must be in [0, 1] (cell sizes), got {i.atlas_jitter}")
        return
    p = s.prior
    unet = unet_config(s)
    _check(p.steps >= 0, f"prior.steps must be >= 0, got {p.steps}")
    _check((unet.in_channels, unet.out_channels, unet.cond_channels) == (4, 4, 0),
           "the UV prior maps [U; M] to its noise: prior.unet.in_channels=4, out_channels=4, cond_channels=0")
    _check(unet.num_class_embeds == len(CATEGORIES),
           f"prior.unet.num_class_embeds must be {len(CATEGORIES)} (one class per garment category)")
    _check(p.objective == Objective.epsilon, "prior.objective must be epsilon (the UV prior is a DDPM)")
    _check(s.data.uv_resolution % unet.downsample_factor == 0,
           f"data.uv_resolution={s.data.uv_resolution} must be divisible by "
           f"{unet.downsample_factor} (2 ** (len(prior.unet.block_out_channels) - 1))")
    _check(p.log_every >= 1 and p.checkpoint_every >= 1, "prior.log_every and prior.checkpoint_every must be >= 1")
    _check(p.target != Target.residual or p.frame == Frame.body,
           "prior.target=residual needs prior.frame=body (the skinned rest garment is built in the body frame)")
    _check(p.skin_k >= 1 and p.skin_smoothing >= 0,
           f"prior.skin_k must be >= 1 and prior.skin_smoothing >= 0, got {p.skin_k}, {p.skin_smoothing}")
