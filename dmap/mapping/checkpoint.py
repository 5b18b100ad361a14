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


def weights_file(folder: Path) -> Path:
    """The weights of a model folder: ``model.safetensors`` (a bundle's, or a training run's raw
    weights in its ``checkpoint/``), else ``ema.safetensors``. A run's EMA weights are what
    ``dmap-train task=image_bundle`` packs; a ``checkpoint/`` folder given directly samples with the
    raw weights (early in a run, while the EMA still lags behind them)."""
    model = folder / "model.safetensors"
    return model if model.is_file() or not (folder / "ema.safetensors").is_file() else folder / "ema.safetensors"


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
    try:
        model, meta = load_denoiser(path, weights_file=weights_file(path).name)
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
    from dmap.export.image import export_checked

    folder = resolve_weights(location)
    net = load_image_network(str(folder), stage, cond_channels, out_channels)
    path = onnx_cache_dir() / f"{stage}-{sha256_of(weights_file(folder))[:16]}.onnx"
    if not path.is_file():
        export_checked(net.model, path, stage, {"dmap.source": str(folder)})
    return path
