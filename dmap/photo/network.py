"""The photo network: one small UNet with four heads over a shared encoder.

From an RGB image ``(B, 3, H, W)`` in [0, 1] (H = W = 128 in training; any size divisible by 16
runs) it predicts, in one forward pass:

* ``labels``: ``(B, 3, H, W)`` logits of :data:`dmap.photo.data.LABELS` (background, visible body,
  garment): the garment mask and the person silhouette;
* ``normals``: ``(B, 3, H, W)`` unnormalised front normals N_F in the camera frame (x right, y up,
  z towards the camera; ``docs/conventions.md``), meaningful on the person;
* ``heatmaps``: ``(B, J, H/2, W/2)`` logits of a spatial softmax per COCO keypoint (J = 23, the
  order of ``dmap.body.Body.keypoint_names``);
* ``in_image``: ``(B, J)`` logits that each keypoint lies in the image;
* ``category``: ``(B, 4)`` logits over :data:`dmap.types.CATEGORIES`, pooled from the encoder.

One network rather than three: the tasks share what they need to see (where the person and the
garment are, how the surface bends), one forward pass costs a third of three, and one run trains
all of it on one core. Checkpoint folder: ``config.json`` (:class:`PhotoNetConfig` under
``"network"``, plus ``"metadata"``) and ``model.safetensors`` (loaded as float32, never unpickled).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, List

import torch
from torch import nn
from torch.nn import functional as F

from dmap.errors import InputError

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"
FORMAT = "dmap.photo-net"


@dataclass
class PhotoNetConfig:
    """The architecture of a :class:`PhotoNet`.

    Attributes:
        channels: feature channels at strides 1, 2, 4, 8, 16.
        num_keypoints: J, heatmap channels (23 COCO-style keypoints of ``dmap.body``).
        num_labels: classes of the label map (3: background, body, garment).
        num_categories: garment categories (4).
    """

    channels: List[int] = field(default_factory=lambda: [16, 32, 64, 96, 128])
    num_keypoints: int = 23
    num_labels: int = 3
    num_categories: int = 4

    def __post_init__(self) -> None:
        if len(self.channels) != 5 or min(self.channels) < 1:
            raise InputError(f"PhotoNetConfig.channels needs 5 positive widths (strides 1..16), got {self.channels}")


def _conv(cin: int, cout: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class _Residual(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.a = _conv(c, c)
        self.b = nn.Sequential(nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.b(self.a(x)))


class PhotoNet(nn.Module):
    """The network (see the module docstring for its outputs)."""

    def __init__(self, config: PhotoNetConfig) -> None:
        super().__init__()
        self.config = config
        c = list(config.channels)
        self.stem = _conv(3, c[0])
        self.down = nn.ModuleList([nn.Sequential(_conv(c[i - 1], c[i], 2), _Residual(c[i])) for i in range(1, 5)])
        self.up = nn.ModuleList([nn.Sequential(_conv(c[i + 1] + c[i], c[i]), *([_conv(c[i], c[i])] if i else []))
                                 for i in range(3, -1, -1)])  # one conv at full resolution
        self.pixel_head = nn.Conv2d(c[0], config.num_labels + 3, 1)
        self.heatmap_head = nn.Conv2d(c[1], config.num_keypoints, 1)
        self.global_head = nn.Linear(c[4], config.num_categories + config.num_keypoints)

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """Run on ``(B, 3, H, W)`` images in [0, 1] (H, W divisible by 16)."""
        x = self.stem(image * 2.0 - 1.0)
        feats = [x]
        for block in self.down:
            x = block(x)
            feats.append(x)
        out: dict[str, torch.Tensor] = {}
        pooled = feats[4].mean(dim=(2, 3))
        g = self.global_head(pooled)
        out["category"] = g[:, : self.config.num_categories]
        out["in_image"] = g[:, self.config.num_categories:]
        for j, block in enumerate(self.up):
            level = 3 - j
            skip = feats[level]
            x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            x = block(torch.cat([x, skip], dim=1))
            if level == 1:
                out["heatmaps"] = self.heatmap_head(x)
        pix = self.pixel_head(x)
        out["labels"] = pix[:, : self.config.num_labels]
        out["normals"] = pix[:, self.config.num_labels:]
        return out


def save_photo_net(net: PhotoNet, folder: str | Path, metadata: dict[str, Any] | None = None,
                   state: dict[str, torch.Tensor] | None = None, dtype: torch.dtype | None = None) -> Path:
    """Write ``config.json`` and ``model.safetensors`` into ``folder`` (created).

    Args:
        net: the network (its config goes into ``config.json``).
        folder: the checkpoint folder.
        metadata: stored under ``"metadata"`` (keypoint names, labels, categories, input size).
        state: the tensors to store instead of ``net.state_dict()`` (e.g. EMA weights).
        dtype: store floating tensors in this dtype (e.g. ``torch.float16``; loaded back as float32).
    """
    from safetensors.torch import save_file

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in (state or net.state_dict()).items()}
    if dtype is not None:
        tensors = {k: v.to(dtype) if v.is_floating_point() else v for k, v in tensors.items()}
    save_file(tensors, str(folder / WEIGHTS_FILE))
    record = {"format": FORMAT, "network": dataclasses.asdict(net.config), "metadata": metadata or {}}
    (folder / CONFIG_FILE).write_text(json.dumps(record, indent=2))
    return folder


def read_photo_config(folder: str | Path) -> tuple[PhotoNetConfig, dict[str, Any]]:
    """The :class:`PhotoNetConfig` and metadata of a checkpoint folder (one-line error if it is not one)."""
    path = Path(folder) / CONFIG_FILE
    try:
        record = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{folder} is not a photo-network folder: cannot read {CONFIG_FILE} ({exc}); "
                         "give the folder of a dmap-train task=photo checkpoint or of the photo-v1 bundle") from None
    if record.get("format") != FORMAT:
        raise InputError(f"{path} is not a photo network (format {record.get('format')!r}, expected {FORMAT!r})")
    try:
        return PhotoNetConfig(**record["network"]), dict(record.get("metadata", {}))
    except TypeError as exc:
        raise InputError(f"{path}: unreadable network settings ({exc})") from None


def load_photo_net(folder: str | Path, weights_file: str = WEIGHTS_FILE) -> PhotoNet:
    """Build the network of a checkpoint folder and load its weights (float32, eval mode).

    Raises:
        InputError: a missing or damaged folder, or weights that do not fit the network (named).
    """
    from safetensors.torch import load_file

    folder = Path(folder)
    config, metadata = read_photo_config(folder)
    net = PhotoNet(config)
    path = folder / weights_file
    if not path.is_file():
        raise InputError(f"{folder} has no {weights_file}; train the network with dmap-train task=photo")
    try:
        state = load_file(str(path))
    except Exception as exc:  # safetensors raises its own error types on damaged files
        raise InputError(f"{path} is not a readable safetensors file ({exc})") from None
    state = {k: v.float() if v.is_floating_point() else v for k, v in state.items()}
    missing, unexpected = set(net.state_dict()) - set(state), set(state) - set(net.state_dict())
    if missing or unexpected:
        raise InputError(f"{path} does not fit its config.json: missing {sorted(missing)[:3]}, "
                         f"unexpected {sorted(unexpected)[:3]}")
    try:
        net.load_state_dict(state)
    except RuntimeError as exc:
        raise InputError(f"{path} does not fit its config.json: {str(exc).splitlines()[-1].strip()}") from None
    net.metadata = metadata  # type: ignore[attr-defined]
    return net.eval()
