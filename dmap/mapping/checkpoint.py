"""Loading an image model's checkpoint folder as a :class:`~dmap.diffusion.denoiser.TorchDenoiser`.

A checkpoint folder holds ``config.json`` (the UNet settings and metadata naming the model and its
channel layout) and ``model.safetensors`` (or ``ema.safetensors`` in a training run's
``checkpoint/``). Weights are read with safetensors only. Everything about the file is checked
before use, and a mismatch is one line naming the file and what is wrong.
"""

from __future__ import annotations

import json
from pathlib import Path

from dmap.errors import ModelFileError


def resolve_weights(location: str) -> Path:
    """An asset URI (``builtin://...``) or a path, as an existing folder."""
    from dmap.registry import resolve_asset

    from dmap.errors import ConfigError

    hint = "train them with dmap-train task=back_normals|mapping or give weights=<checkpoint folder>"
    try:
        path = Path(resolve_asset(location)) if "://" in location else Path(location)
    except ConfigError:
        raise ModelFileError(f"image-model weights {location} are not shipped with this install; {hint}") from None
    if not path.exists():
        raise ModelFileError(f"image-model weights {location} not found; {hint}")
    return path


def load_image_network(location: str, stage: str, cond_channels: int, out_channels: int):
    """Load and check a torch image network.

    Args:
        location: checkpoint folder (or asset URI).
        stage: ``back_normal_model`` or ``mapping_model`` (for messages).
        cond_channels, out_channels: the layout the stage needs.

    Returns:
        :class:`dmap.diffusion.denoiser.TorchDenoiser` over the network, in eval mode.

    Raises:
        ModelFileError: missing files, a config of another model, wrong channel counts, or weights
            that do not fit the config.
    """
    from dmap.diffusion.unet import load_denoiser
    from dmap.diffusion.denoiser import TorchDenoiser

    path = resolve_weights(location)
    weights = "model.safetensors"
    if not (path / weights).is_file() and (path / "ema.safetensors").is_file():
        weights = "ema.safetensors"
    try:
        model, meta = load_denoiser(path, weights_file=weights)
    except (FileNotFoundError, ValueError) as exc:
        raise ModelFileError(f"{stage} weights {path}: {exc}") from None
    cfg = model.config
    if cfg.cond_channels != cond_channels or cfg.out_channels != out_channels:
        raise ModelFileError(f"{stage} weights {path}: the network takes {cfg.cond_channels} condition channels and "
                             f"predicts {cfg.out_channels}, this stage needs {cond_channels} and {out_channels}; "
                             "is it the other image model?")
    if cfg.in_channels not in (0, out_channels):
        raise ModelFileError(f"{stage} weights {path}: in_channels {cfg.in_channels} is neither 0 (regression) "
                             f"nor {out_channels} (diffusion)")
    if cfg.num_class_embeds is None:
        raise ModelFileError(f"{stage} weights {path}: the network has no category embedding")
    return TorchDenoiser(model.float().eval())


def read_metadata(location: str) -> dict:
    """The metadata stored in a checkpoint folder's ``config.json``."""
    path = resolve_weights(location)
    try:
        return json.loads((path / "config.json").read_text()).get("metadata", {})
    except (OSError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{path / 'config.json'}: {exc}") from None


def onnx_cache_dir() -> Path:
    """Where ONNX files exported on first use go: ``$DMAP_CACHE_DIR/onnx`` or ``~/.cache/dmap/onnx``."""
    import os

    root = os.environ.get("DMAP_CACHE_DIR") or str(Path.home() / ".cache" / "dmap")
    return Path(root) / "onnx"


def onnx_from_checkpoint(location: str, stage: str, cond_channels: int, out_channels: int) -> Path:
    """The ONNX form of a torch checkpoint folder, exported into the cache on first use.

    The shipped bundles hold each network once (as safetensors); the ONNX file is made from them
    (``dmap.export.image``), checked for parity with torch, and kept under a name that carries the
    weights' sha256, so a changed checkpoint is exported again.

    Returns:
        The ``.onnx`` file.
    """
    from dmap.disp.bundle import sha256_of
    from dmap.export.image import export_image_network, parity

    folder = resolve_weights(location)
    net = load_image_network(str(folder), stage, cond_channels, out_channels)
    weights = folder / ("model.safetensors" if (folder / "model.safetensors").is_file() else "ema.safetensors")
    path = onnx_cache_dir() / f"{stage}-{sha256_of(weights)[:16]}.onnx"
    if not path.is_file():
        model = net.model
        export_image_network(model, path, stage, {"dmap.source": str(folder)})
        err = parity(model, path)
        if err > 1e-4:
            path.unlink()
            raise ModelFileError(f"{stage}: the ONNX export of {folder} differs from torch by {err:.2e}; "
                                 "use the torch option")
    return path
