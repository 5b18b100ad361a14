"""The tiny DISP weight bundles of the tests, from one factory cached for the test session
(imported by test modules; not a test itself).

An ISP briefly trained on the 4 fixture patterns and an untrained UV prior: every number that comes
out of such a bundle is finite but meaningless, which is what tests of plumbing, errors and scripts
need. :func:`tiny_bundle` builds each bundle once per session (and each ISP once, shared by the
bundles that differ only in their prior) in a temporary folder removed at exit; a test that changes
a bundle works on a copy (:func:`build_tiny_bundle`).
"""

from __future__ import annotations

import atexit
import json
import shutil
import tempfile
from pathlib import Path

FIXTURE = Path(__file__).resolve().parent / "fixtures" / "synth"


def fixture_samples():
    """One fixture sample per category, in ``dmap.types.CATEGORIES`` order."""
    from dmap.synth.dataset import load_sample
    from dmap.types import CATEGORIES

    return [load_sample(FIXTURE / c / "000000.npz") for c in CATEGORIES]


_CACHE: dict[tuple, Path] = {}
_ROOT: list[Path] = []


def _session_folder(name: str) -> Path:
    """A new folder in this session's cache (created on first use, removed at exit)."""
    if not _ROOT:
        _ROOT.append(Path(tempfile.mkdtemp(prefix="dmap-tiny-bundles-")))
        atexit.register(shutil.rmtree, _ROOT[0], True)
    folder = _ROOT[0] / f"{len(_CACHE):02d}-{name}"
    folder.mkdir()
    return folder


def _cached(key: tuple, build) -> Path:
    if key not in _CACHE:
        _CACHE[key] = build(_session_folder(str(key[0])))
    return _CACHE[key]


def _tiny_isp(resolution: int, steps: int, width: int, depth: int, rest_anchor: str) -> Path:
    """The run folder of an ISP trained on the fixture patterns (``isp.safetensors``, ``isp.json``)."""

    def build(folder: Path) -> Path:
        import torch

        from dmap.isp.anchor import rest_anchor_point
        from dmap.isp.networks import ISPConfig
        from dmap.isp.sdf import panels_from_pattern, pattern_label_names
        from dmap.train.isp import ISPGarment, ISPTrainConfig, train_isp
        from dmap.types import CATEGORIES

        torch.set_num_threads(1)
        samples = fixture_samples()
        names = pattern_label_names([s.pattern for s in samples])
        garments = []
        for s in samples:
            front, back = panels_from_pattern(s.pattern, names)
            rest_uv, rest_mask = s.uv_map(resolution, rest=True)
            anchor = rest_anchor_point(s.body_params, s.category) if rest_anchor == "joint" else None
            garments.append(ISPGarment(front, back, s.category, rest_uv, rest_mask, anchor))
        cfg = ISPTrainConfig(
            model=ISPConfig(latent_dim=8, width=width, depth=depth, num_frequencies=4,
                            label_names=names, categories=CATEGORIES, conditioning="embedding",
                            rest_anchor=rest_anchor),
            steps=steps, garments_per_step=4, points_per_garment=256 * depth,
            atlas_points_per_garment=64 * depth, pool_size=1024 * 2 ** (depth - 1),
            lr_net=5e-3, lr_latent=1e-2, log_every=steps, checkpoint_every=10_000, progress=False)
        train_isp(garments, cfg, folder, resume=False)
        return folder

    return _cached(("isp", resolution, steps, width, depth, rest_anchor), build)


def tiny_bundle(resolution: int, *, isp_steps: int = 60, isp_width: int = 32, isp_depth: int = 2,
                prior_channels: tuple[int, int] = (8, 16), normaliser_file: bool = False, frame: str | None = None,
                rest_anchor: str = "none", target: str = "position") -> Path:
    """The tiny DISP bundle of these settings, built once per test session (shared: do not change it).

    Args:
        resolution: ``R`` of the UV maps.
        isp_steps, isp_width, isp_depth: size and training length of the ISP.
        prior_channels: ``block_out_channels`` of the (untrained) prior UNet.
        normaliser_file: record the normaliser and ``R`` in ``prior/normaliser.json`` (the other
            accepted place) instead of the prior's metadata.
        frame: record this prior frame (``"world"``/``"body"``) in the metadata and fit the
            normaliser in it; ``None`` records none (read as ``"world"``).
        rest_anchor: the ISP's ``rest_anchor`` (``"joint"``: rest positions relative to the
            fixture bodies' anchor joints).
        target: the prior's ``target``; ``"residual"`` (needs ``frame="body"``) fits the normaliser
            on the posed maps minus the skinned rest garments (``dmap.train.data``).

    Returns:
        The bundle folder.
    """
    isp = _tiny_isp(resolution, isp_steps, isp_width, isp_depth, rest_anchor)

    def build(folder: Path) -> Path:
        import torch

        from dmap.diffusion.normaliser import UVNormaliser
        from dmap.diffusion.unet import DenoiserModel, UNetConfig, save_denoiser
        from dmap.disp.bundle import write_bundle
        from dmap.types import CATEGORIES

        samples = fixture_samples()
        torch.manual_seed(0)
        c0, c1 = prior_channels
        prior = DenoiserModel(UNetConfig(sample_size=(resolution, 2 * resolution), block_out_channels=(c0, c1),
                                         norm_num_groups=c0 // 2, attention_head_dim=8))
        maps = [s.uv_map(resolution, frame=frame or "world") for s in samples]
        if target == "residual":
            import numpy as np

            from dmap.train.data import residual_maps, skinned_rest_maps

            uv, masks = np.stack([m for m, _ in maps]), np.stack([k for _, k in maps])
            res = residual_maps(uv, masks, skinned_rest_maps(samples, resolution, masks))
            maps = list(zip(res, masks))
        norm = UVNormaliser.fit([m for m, _ in maps], [k for _, k in maps],
                                [CATEGORIES.index(s.category) for s in samples])
        meta = {"objective": "epsilon", "normaliser": norm.to_dict()}
        if frame is not None:
            meta["frame"] = frame
        if target != "position":
            meta["target"], meta["skinning"] = target, {"k": 8, "smoothing": 50}
        if not normaliser_file:
            meta["uv_resolution"] = resolution
        save_denoiser(prior, folder / "prior", metadata=meta)
        files = {"isp.safetensors": isp / "isp.safetensors", "isp.json": isp / "isp.json",
                 "prior/model.safetensors": folder / "prior" / "model.safetensors",
                 "prior/config.json": folder / "prior" / "config.json"}
        if normaliser_file:
            (folder / "normaliser.json").write_text(json.dumps({"normaliser": norm.to_dict(),
                                                                 "uv_resolution": resolution}))
            files["prior/normaliser.json"] = folder / "normaliser.json"
        return write_bundle(folder / "bundle", files, {"name": "disp-tiny", "data": "tests/fixtures/synth"})

    key = ("bundle", resolution, isp_steps, isp_width, isp_depth, tuple(prior_channels), normaliser_file, frame,
           rest_anchor, target)
    return _cached(key, build)


def build_tiny_bundle(out_dir: Path, work: Path, resolution: int, **settings) -> Path:
    """A copy of :func:`tiny_bundle` at ``out_dir``, for a test that may change it.

    Args:
        out_dir: the bundle folder to create.
        work: unused (the bundle is built once per session in its cache).
        resolution, settings: as :func:`tiny_bundle`.

    Returns:
        ``out_dir``.
    """
    shutil.copytree(tiny_bundle(resolution, **settings), out_dir)
    return Path(out_dir)
