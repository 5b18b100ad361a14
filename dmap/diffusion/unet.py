"""Denoising networks: a thin wrapper around diffusers' ``UNet2DModel``.

The same network serves three stages of the paper:

* the DISP prior ``epsilon_theta`` over UV maps (unconditional, per-category class embedding), input
  ``x_t`` in the network layout ``(4, R, 2R)`` (see ``docs/conventions.md``);
* the back-normal model ``epsilon_theta^n`` and the mapping model ``epsilon_theta^m`` (conditional):
  the conditions are concatenated with ``x_t`` along the channel axis;
* their regression (single-pass) variants, which see only the conditions (``in_channels = 0``) and
  predict ``x_0`` directly.

Checkpoints are a directory holding ``config.json`` (the :class:`UNetConfig` plus free metadata)
and ``model.safetensors``; nothing is pickled. diffusers is imported only when a network is built.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

__all__ = [
    "UNetConfig",
    "build_unet",
    "DenoiserModel",
    "save_denoiser",
    "load_denoiser",
    "load_state_dict_checked",
    "hold_time_embedding",
    "PREDICTIONS",
    "CONFIG_FILE",
    "WEIGHTS_FILE",
]

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
PREDICTIONS = ("epsilon", "x0")
"""What a diffusion network's output is: the noise (the paper's DDPM) or the clean sample ``x_0``."""


@dataclass
class UNetConfig:
    """Settings of a denoising UNet.

    Attributes:
        in_channels: Channels of the diffused sample ``x_t`` (4 for the UV prior: ``[U; M]``).
            0 for a regression model that sees only the conditions.
        out_channels: Channels predicted (epsilon or ``x_0``); usually ``in_channels``, or the
            target's channels for a regression model.
        cond_channels: Channels of the conditioning images concatenated after ``x_t`` (0 = none).
        sample_size: ``(H, W)`` the network is meant for (``(R, 2R)`` for UV maps). Informative
            only: any size divisible by ``2 ** (len(block_out_channels) - 1)`` runs.
        block_out_channels: Channels per resolution level, finest first.
        layers_per_block: ResNet layers per level.
        attention_levels: Number of coarsest levels that carry self-attention (1 = only the lowest
            level, as measured in ``DESIGN.md`` section 7). The mid block always has attention.
        num_class_embeds: Number of garment categories for a class embedding added to the time
            embedding, or ``None`` for a category-agnostic model.
        norm_num_groups: GroupNorm groups (must divide every entry of ``block_out_channels``).
        attention_head_dim: Channels per attention head.
        dropout: Dropout in the ResNet blocks.
    """

    in_channels: int = 4
    out_channels: int = 4
    cond_channels: int = 0
    sample_size: tuple[int, int] = (64, 128)
    block_out_channels: tuple[int, ...] = (32, 64, 128, 128)
    layers_per_block: int = 1
    attention_levels: int = 1
    num_class_embeds: int | None = 4
    norm_num_groups: int = 32
    attention_head_dim: int = 8
    dropout: float = 0.0

    def __post_init__(self) -> None:
        self.sample_size = tuple(int(s) for s in self.sample_size)  # type: ignore[assignment]
        self.block_out_channels = tuple(int(c) for c in self.block_out_channels)
        if self.in_channels < 0 or self.cond_channels < 0 or self.out_channels <= 0:
            raise ValueError(f"UNetConfig: bad channel counts {self.in_channels=}, "
                             f"{self.cond_channels=}, {self.out_channels=}")
        if self.in_channels + self.cond_channels == 0:
            raise ValueError("UNetConfig: in_channels + cond_channels must be > 0")
        if not 0 <= self.attention_levels <= len(self.block_out_channels):
            raise ValueError(f"UNetConfig: attention_levels={self.attention_levels} outside "
                             f"[0, {len(self.block_out_channels)}]")
        bad = [c for c in self.block_out_channels if c % self.norm_num_groups]
        if bad:
            raise ValueError(f"UNetConfig: norm_num_groups={self.norm_num_groups} does not divide "
                             f"block_out_channels {bad}")

    @property
    def downsample_factor(self) -> int:
        """Factor by which spatial sizes must be divisible."""
        return 2 ** (len(self.block_out_channels) - 1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary (tuples become lists)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "UNetConfig":
        """Inverse of :meth:`to_dict`; unknown keys raise ``TypeError`` naming them."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise TypeError(f"UNetConfig: unknown keys {unknown}")
        return cls(**data)


def build_unet(config: UNetConfig) -> nn.Module:
    """Build the diffusers ``UNet2DModel`` described by ``config``.

    Args:
        config: Network settings. The UNet's input channels are
            ``config.in_channels + config.cond_channels``.

    Returns:
        A ``diffusers.UNet2DModel``.
    """
    from diffusers import UNet2DModel  # lazy: diffusers is slow to import

    levels = len(config.block_out_channels)
    n_attn = config.attention_levels
    down = tuple("AttnDownBlock2D" if i >= levels - n_attn else "DownBlock2D" for i in range(levels))
    up = tuple("AttnUpBlock2D" if i < n_attn else "UpBlock2D" for i in range(levels))
    return UNet2DModel(
        sample_size=config.sample_size,
        in_channels=config.in_channels + config.cond_channels,
        out_channels=config.out_channels,
        down_block_types=down,
        up_block_types=up,
        block_out_channels=config.block_out_channels,
        layers_per_block=config.layers_per_block,
        num_class_embeds=config.num_class_embeds,
        norm_num_groups=config.norm_num_groups,
        attention_head_dim=config.attention_head_dim,
        dropout=config.dropout,
    )


class DenoiserModel(nn.Module):
    """``epsilon_theta(x_t, t [, conditions, category])`` (or ``x_0`` for a regression model).

    Args:
        config: Network settings.
        prediction: what a diffusion network (``in_channels > 0``) predicts: ``"epsilon"`` (the
            noise) or ``"x0"`` (the clean sample, the ``x0`` objective of ``dmap.train.diffusion``);
            a checkpoint stores it as its metadata's ``objective``. Samplers convert ``x0`` into
            the noise it implies (:func:`dmap.diffusion.sampling.sample`).

    Attributes:
        prediction: as above.
    """

    def __init__(self, config: UNetConfig, prediction: str = "epsilon") -> None:
        super().__init__()
        if prediction not in PREDICTIONS:
            raise ValueError(f"DenoiserModel: prediction {prediction!r} not in {list(PREDICTIONS)}")
        self.config = config
        self.prediction = prediction
        self.unet = build_unet(config)

    def forward(
        self,
        x_t: torch.Tensor | None,
        t: torch.Tensor | int,
        cond: torch.Tensor | None = None,
        category: torch.Tensor | int | None = None,
    ) -> torch.Tensor:
        """Predict the noise (or ``x_0``).

        Args:
            x_t: Noisy sample ``(B, in_channels, H, W)``; ``None`` when ``in_channels == 0``.
            t: Diffusion timestep(s): an int or a ``(B,)``/scalar integer tensor.
            cond: Conditions ``(B, cond_channels, H, W)``; required iff ``cond_channels > 0``.
            category: Garment category index ``(B,)`` long tensor or int; required iff the model has a
                class embedding, ignored (must be ``None`` or is dropped) otherwise.

        Returns:
            Prediction ``(B, out_channels, H, W)``.
        """
        cfg = self.config
        parts = []
        if cfg.in_channels:
            if x_t is None or x_t.ndim != 4 or x_t.shape[1] != cfg.in_channels:
                raise ValueError(f"DenoiserModel: x_t must be (B, {cfg.in_channels}, H, W), got "
                                 f"{None if x_t is None else tuple(x_t.shape)}")
            parts.append(x_t)
        if cfg.cond_channels:
            if cond is None or cond.ndim != 4 or cond.shape[1] != cfg.cond_channels:
                raise ValueError(f"DenoiserModel: cond must be (B, {cfg.cond_channels}, H, W), got "
                                 f"{None if cond is None else tuple(cond.shape)}")
            parts.append(cond)
        elif cond is not None:
            raise ValueError("DenoiserModel: cond given to a model with cond_channels=0")
        inp = parts[0] if len(parts) == 1 else torch.cat(parts, dim=1)
        batch, _, height, width = inp.shape
        f = cfg.downsample_factor
        if height % f or width % f:
            raise ValueError(f"DenoiserModel: spatial size {(height, width)} not divisible by {f}")
        t = torch.as_tensor(t, device=inp.device)
        if t.ndim == 0:
            t = t.expand(batch)
        labels = None
        if cfg.num_class_embeds is not None:
            if category is None:
                raise ValueError("DenoiserModel: this model needs a category (num_class_embeds="
                                 f"{cfg.num_class_embeds})")
            labels = torch.as_tensor(category, device=inp.device, dtype=torch.long)
            if labels.ndim == 0:
                labels = labels.expand(batch)
            if labels.min() < 0 or labels.max() >= cfg.num_class_embeds:
                raise ValueError(f"DenoiserModel: category {labels.tolist()} outside "
                                 f"[0, {cfg.num_class_embeds})")
        return self.unet(inp, t, class_labels=labels).sample


def save_denoiser(model: DenoiserModel, directory: str | Path,
                  metadata: dict[str, Any] | None = None, state_dict: dict | None = None) -> Path:
    """Write ``config.json`` and ``model.safetensors`` into ``directory``.

    Args:
        model: The network.
        directory: Target directory (created).
        metadata: JSON-serialisable extras stored next to the config (e.g. the
            :class:`~dmap.diffusion.normaliser.UVNormaliser`, the noise schedule, the objective).
        state_dict: Weights to write instead of ``model.state_dict()`` (e.g. EMA weights).

    Returns:
        The directory.
    """
    from safetensors.torch import save_file

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    state = model.state_dict() if state_dict is None else state_dict
    state = {k: v.detach().cpu().contiguous() for k, v in state.items()}
    tmp = directory / (WEIGHTS_FILE + ".tmp")
    save_file(state, str(tmp))
    tmp.replace(directory / WEIGHTS_FILE)
    payload = {"unet": model.config.to_dict(), "metadata": metadata or {}}
    tmp = directory / (CONFIG_FILE + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2))
    tmp.replace(directory / CONFIG_FILE)
    return directory


INPUT_CONV = "unet.conv_in.weight"


def load_state_dict_checked(module: nn.Module, path: str | Path, widen_input: bool = False) -> bool:
    """Load safetensors weights into ``module``, requiring identical names and shapes.

    Args:
        module: Target module.
        path: A ``.safetensors`` file.
        widen_input: accept an input convolution with fewer input channels than the module's and put
            it on the module's last channels, zeros on the first: the weights of a regression model
            (conditions only) start a diffusion model of the same network (``x_t`` first, then the
            conditions), which then begins by ignoring ``x_t``.

    Returns:
        Whether the input convolution was widened.

    Raises:
        FileNotFoundError: The file does not exist.
        ValueError: Missing, unexpected or wrongly shaped tensors (one line, naming the file).
    """
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no weights file {path}")
    loaded = load_file(str(path))
    expected = module.state_dict()
    widened = False
    if widen_input and INPUT_CONV in loaded and INPUT_CONV in expected:
        have, want = loaded[INPUT_CONV], expected[INPUT_CONV]
        if have.ndim == 4 and have.shape[1] < want.shape[1] and have.shape[0] == want.shape[0]:
            wide = torch.zeros(want.shape, dtype=have.dtype)
            wide[:, want.shape[1] - have.shape[1]:] = have
            loaded[INPUT_CONV] = wide
            widened = True
    missing = sorted(set(expected) - set(loaded))
    unexpected = sorted(set(loaded) - set(expected))
    wrong = [f"{k}: file {tuple(loaded[k].shape)} vs model {tuple(expected[k].shape)}"
             for k in expected if k in loaded and loaded[k].shape != expected[k].shape]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing (e.g. {missing[0]})")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected (e.g. {unexpected[0]})")
    if wrong:
        problems.append(f"{len(wrong)} wrong shapes (e.g. {wrong[0]})")
    if problems:
        raise ValueError(f"{path}: weights do not match the model: {'; '.join(problems)}")
    module.load_state_dict(loaded, strict=True)
    return widened


@torch.no_grad()
def hold_time_embedding(model: DenoiserModel, t: int = 0) -> None:
    """Make ``model``'s time embedding the constant it takes at timestep ``t``, in place.

    The first linear layer of the embedding MLP gets zero weights and the bias that gives, for every
    timestep, the value it had at ``t``; its weights still receive gradients, so training learns the
    timestep dependence from there. A regression network (always run at ``t = 0``) widened into an
    ``x0``-predicting diffusion network (:func:`load_state_dict_checked` with ``widen_input``) and
    held at ``t = 0`` predicts exactly the regression's ``x_0`` at every step, whatever ``x_t``.
    """
    unet = model.unet
    layer = unet.time_embedding.linear_1
    proj = unet.time_proj(torch.full((1,), t, dtype=torch.long, device=layer.weight.device))
    layer.bias.copy_(layer(proj.to(layer.weight.dtype))[0])
    layer.weight.zero_()


def load_denoiser(directory: str | Path, map_location: str | torch.device = "cpu",
                  weights_file: str = WEIGHTS_FILE) -> tuple[DenoiserModel, dict[str, Any]]:
    """Read a checkpoint written by :func:`save_denoiser`.

    Args:
        directory: Checkpoint directory.
        map_location: Device for the model.
        weights_file: Name of the weights file inside ``directory`` (e.g. ``ema.safetensors``).

    Returns:
        ``(model, metadata)``; the model is in eval mode, its ``prediction`` the metadata's
        ``objective`` (``"epsilon"`` when absent).

    Raises:
        FileNotFoundError: ``config.json`` or the weights file is missing.
        ValueError: The config cannot be parsed, or the weights do not match it.
    """
    directory = Path(directory)
    cfg_path = directory / CONFIG_FILE
    if not cfg_path.is_file():
        raise FileNotFoundError(f"no {CONFIG_FILE} in {directory}")
    try:
        payload = json.loads(cfg_path.read_text())
        config = UNetConfig.from_dict(payload["unet"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{cfg_path}: invalid denoiser config: {exc}") from exc
    meta = payload.get("metadata", {})
    prediction = meta.get("objective", "epsilon") if config.in_channels else "epsilon"
    if prediction not in PREDICTIONS:
        raise ValueError(f"{cfg_path}: metadata objective {prediction!r} of a diffusion network is not one of "
                         f"{list(PREDICTIONS)}")
    model = DenoiserModel(config, prediction=prediction)
    load_state_dict_checked(model, directory / weights_file)
    return model.to(map_location).eval(), meta
