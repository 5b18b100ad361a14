"""Many views per synthetic drape, rendered once into a cache, for the image networks.

A drape is the costly part of a sample (~36 s of simulation); a render at another yaw is ~0.1 s.
:func:`build_view_cache` renders ``views_per_drape`` yaws of every selected drape (the first is
the sample's own view, the others drawn uniformly in ``+-max_yaw_deg`` from a seed fixed by the
sample) and stores the renders the networks need, one compressed file per drape, in a folder
keyed by everything that changes them. :class:`ViewDataset` reads a cache into memory and yields
training items for :func:`dmap.train.diffusion.train_diffusion`, with the augmentations that
estimated inputs need (noisy normals, a slightly wrong body, a ragged back mask), drawn afresh
every time an item is read. Nothing is rendered in the training loop.

Stored per view (``(K, ...)`` arrays in ``<cache>/<category>/<index:06d>.npz``):
``mask`` (2, H, W) bool, ``normals`` (2, 3, H, W) f16, ``coords`` (2, 3, H, W) f16,
``garment_depth`` (2, H, W) f16 encoded, ``parts`` (2, H, W) u8, ``body_depth`` (2, H, W) f16
encoded, ``ref`` (2,) f32 (reference depths, metres), ``yaw`` f32. Depths are encoded as in
:mod:`dmap.mapping.conditions`, so the cache is independent of the camera planes.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dmap.errors import InputError
from dmap.mapping import conditions as C
from dmap.types import CATEGORIES

CACHE_FORMAT = 1
INDEX_FILE = "views.json"


@dataclass
class ViewCacheSettings:
    """What a view cache holds (all of it goes into the cache key).

    Attributes:
        views_per_drape: renders per drape (the first at the sample's own yaw).
        max_yaw_deg: the other yaws are uniform in ``[-max_yaw_deg, max_yaw_deg]``.
        resolution: image size (pixels, square).
        margin: framing margin (``dmap.synth.dataset.RenderSettings.margin``).
        seed: seed of the extra yaws.
    """

    views_per_drape: int = 4
    max_yaw_deg: float = 45.0
    resolution: int = 128
    margin: float = 0.08
    seed: int = 0

    def key(self, samples_sha: str) -> str:
        blob = json.dumps({"format": CACHE_FORMAT, **dataclasses.asdict(self), "samples": samples_sha},
                          sort_keys=True)
        return hashlib.sha1(blob.encode()).hexdigest()[:12]


def view_yaws(sample: Any, settings: ViewCacheSettings) -> np.ndarray:
    """The yaws (radians) of a drape's views: its own, then seeded uniform draws."""
    h = int(hashlib.sha1(f"{sample.category}:{sample.index}:{settings.seed}".encode()).hexdigest()[:8], 16)
    rng = np.random.default_rng(h)
    extra = np.deg2rad(rng.uniform(-settings.max_yaw_deg, settings.max_yaw_deg, settings.views_per_drape - 1))
    return np.concatenate([[float(sample.view_angle)], extra]).astype(np.float64)


def render_view(sample: Any, yaw: float) -> dict[str, np.ndarray]:
    """Render one view of a drape at ``yaw`` and encode it for the cache."""
    from dmap.synth.dataset import SyntheticSample

    fields = {f.name: getattr(sample, f.name) for f in dataclasses.fields(SyntheticSample)}
    fields["view_angle"] = float(yaw)
    view = SyntheticSample(**fields)
    for cached in ("garment", "body", "pattern"):  # reuse the costly topology and body builds
        if cached in sample.__dict__:
            view.__dict__[cached] = sample.__dict__[cached]
    r = view.renders
    ref = C.reference_depths(r["body_depth_front"], r["body_depth_back"],
                             r["body_parts_front"], r["body_parts_back"])
    out: dict[str, Any] = {k: [] for k in ("mask", "normals", "coords", "garment_depth", "parts", "body_depth")}
    for view_name, d_ref in (("front", ref.front), ("back", ref.back)):
        m = r[f"garment_mask_{view_name}"]
        parts = r[f"body_parts_{view_name}"]
        out["mask"].append(m)
        out["normals"].append(r[f"normals_{view_name}"])
        out["coords"].append(r[f"coords_{view_name}"])
        out["garment_depth"].append(C.encode_depth(r[f"garment_depth_{view_name}"], m, d_ref))
        out["parts"].append(parts)
        out["body_depth"].append(C.encode_depth(r[f"body_depth_{view_name}"], parts > 0, d_ref))
    return {
        "mask": np.stack(out["mask"]).astype(bool),
        "normals": np.stack(out["normals"]).astype(np.float16),
        "coords": np.stack(out["coords"]).astype(np.float16),
        "garment_depth": np.stack(out["garment_depth"]).astype(np.float16),
        "parts": np.stack(out["parts"]).astype(np.uint8),
        "body_depth": np.stack(out["body_depth"]).astype(np.float16),
        "ref": np.asarray(ref.to_list(), np.float32),
        "yaw": np.float32(yaw),
    }


def _write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".partial", dir=path.parent)
    os.close(fd)
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _drape_file(cache: Path, category: str, index: int) -> Path:
    return cache / category / f"{index:06d}.npz"


def cache_drape(sample: Any, cache: Path, settings: ViewCacheSettings) -> Path:
    """Render and store every view of one drape (skipped when its file exists)."""
    path = _drape_file(cache, sample.category, sample.index)
    if path.is_file():
        return path
    from dmap.synth.dataset import RenderSettings

    sample.render_settings = RenderSettings(resolution=settings.resolution, margin=settings.margin,
                                            uv_resolution=sample.render_settings.uv_resolution)
    views = [render_view(sample, yaw) for yaw in view_yaws(sample, settings)]
    arrays = {k: np.stack([v[k] for v in views]) for k in views[0]}
    _write_npz(path, arrays)
    return path


def _cache_worker(args: tuple) -> str:
    path, cache, settings = args
    from dmap.synth.dataset import load_sample

    return str(cache_drape(load_sample(path), Path(cache), settings))


def build_view_cache(sample_paths: Sequence[str | os.PathLike], cache_root: str | os.PathLike,
                     settings: ViewCacheSettings, samples_sha: str, workers: int = 1,
                     progress: bool = True, log: Callable[[str], None] | None = None) -> Path:
    """Render the views of every sample into ``<cache_root>/<key>`` (resumable: done drapes stay).

    Args:
        sample_paths: sample files (``<root>/<category>/<index>.npz``).
        cache_root: parent folder of caches.
        settings: what to render.
        samples_sha: digest of the sample list (part of the key, e.g. ``SampleList.sha256``).
        workers: processes (warp's CPU kernels are single-threaded: one per core).

    Returns:
        The cache folder.
    """
    from tqdm.auto import tqdm

    cache = Path(cache_root) / settings.key(samples_sha)
    cache.mkdir(parents=True, exist_ok=True)
    entries = []
    for p in sample_paths:
        p = Path(p)
        entries.append({"category": p.parent.name, "index": int(p.stem), "sample": str(p)})
    todo = [e for e in entries if not _drape_file(cache, e["category"], e["index"]).is_file()]
    if log and todo:
        log(f"view cache {cache}: rendering {len(todo)} of {len(entries)} drapes "
            f"({settings.views_per_drape} views each, {workers} worker(s))")
    jobs = [(e["sample"], str(cache), settings) for e in todo]
    bar = tqdm(total=len(jobs), disable=not progress, desc="render views")
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            for _ in pool.imap_unordered(_cache_worker, jobs):
                bar.update(1)
    else:
        for job in jobs:
            _cache_worker(job)
            bar.update(1)
    bar.close()
    index = {"format": CACHE_FORMAT, "settings": dataclasses.asdict(settings), "samples_sha": samples_sha,
             "drapes": [{"category": e["category"], "index": e["index"]} for e in entries]}
    tmp = cache / (INDEX_FILE + ".tmp")
    tmp.write_text(json.dumps(index, indent=1))
    tmp.replace(cache / INDEX_FILE)
    return cache


@dataclass
class Augmentation:
    """Imperfections of estimated inputs, drawn per item (0 switches a term off).

    Attributes:
        normal_noise: maximum std of per-pixel Gaussian noise on N_F (drawn uniformly in [0, max]).
        normal_smooth_noise: maximum std of a smooth (8x8 upsampled) noise field on N_F.
        back_normal_noise: the same per-pixel maximum for the N_B condition of the mapping model
            (it comes from the back-normal model at inference).
        body_shift_px: the body renders (S, D^b) are shifted by up to this many pixels.
        body_depth_offset: std (metres) of an offset added to the encoded body depths.
        mask_jitter: probability of eroding or dilating the condition masks by one pixel.
        mirror: probability of mirroring the whole sample left to right, conditions and target
            (``dmap.mapping.conditions.mirror_channels``; the loss weights are flipped only). Off by
            default (the shipped bundles were trained without it); the pipeline's
            ``mirror_average`` uses the same symmetry at inference.
    """

    normal_noise: float = 0.1
    normal_smooth_noise: float = 0.1
    back_normal_noise: float = 0.2
    body_shift_px: int = 2
    body_depth_offset: float = 0.01
    mask_jitter: float = 0.3
    mirror: float = 0.0


def _smooth_field(rng: np.random.Generator, shape: tuple[int, int], std: float) -> np.ndarray:
    import cv2

    coarse = rng.normal(0.0, std, (3, 8, 8)).astype(np.float32)
    return np.stack([cv2.resize(c, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC) for c in coarse])


def _noisy_normals(rng: np.random.Generator, n: np.ndarray, mask: np.ndarray, pix: float, smooth: float) -> np.ndarray:
    out = n.astype(np.float32).copy()
    if pix > 0:
        out += rng.normal(0.0, rng.uniform(0.0, pix), out.shape).astype(np.float32)
    if smooth > 0:
        out += _smooth_field(rng, n.shape[1:], rng.uniform(0.0, smooth))
    out /= np.maximum(np.linalg.norm(out, axis=0, keepdims=True), 1e-6)
    return (out * mask).astype(np.float32)


def _shift(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    out = np.zeros_like(a)
    H, W = a.shape[-2:]
    ys, yd = (slice(0, H - dy), slice(dy, H)) if dy >= 0 else (slice(-dy, H), slice(0, H + dy))
    xs, xd = (slice(0, W - dx), slice(dx, W)) if dx >= 0 else (slice(-dx, W), slice(0, W + dx))
    out[..., yd, xd] = a[..., ys, xs]
    return out


def _jitter_mask(rng: np.random.Generator, m: np.ndarray, p: float) -> np.ndarray:
    if p <= 0 or rng.random() >= p:
        return m
    import cv2

    k = np.ones((3, 3), np.uint8)
    op = cv2.erode if rng.random() < 0.5 else cv2.dilate
    return op(m.astype(np.uint8), k).astype(bool)


def cached_drapes(cache: Path, categories: Sequence[str] | None, split: str | None, max_drapes: int | None,
                  kind: str = "view cache", build: str = "dmap-train", empty: str = "",
                  index_file: str = INDEX_FILE) -> tuple[dict, list[dict]]:
    """A view cache's index, and the index entries (``category``, ``index``, ...) of its drapes in
    ``categories`` (all by default) and ``split`` (all when ``None``), the first ``max_drapes`` of them.

    Args:
        kind, build, empty: the messages' name of the cache, the command that builds it, and the
            word before "drape" when nothing is left.
        index_file: the cache's index file name.

    Raises:
        InputError: ``cache`` has no index, or no drape is left.
    """
    index_path = cache / index_file
    if not index_path.is_file():
        raise InputError(f"{cache} is not a {kind} (no {index_file}); build it with {build}")
    index = json.loads(index_path.read_text())
    cats = set(categories or CATEGORIES)
    drapes = [d for d in index["drapes"] if d["category"] in cats]
    if split is not None:
        from dmap.synth.dataset import split_of

        drapes = [d for d in drapes if split_of(d["category"], d["index"]) == split]
    if max_drapes is not None:
        drapes = drapes[:max_drapes]
    if not drapes:
        raise InputError(f"{kind} {cache} holds no {empty}drape of {sorted(cats)}")
    return index, drapes


class ViewDataset:
    """Training items of one image model from a view cache.

    Args:
        cache: a folder made by :func:`build_view_cache`.
        model: ``"back_normals"`` or ``"mapping"``.
        categories: categories to keep (default all).
        augmentation: imperfections of the conditions (``None``: exact renders, for validation).
        seed: seed of the augmentations (items differ per read, reproducibly per worker).
        max_drapes: keep only the first N drapes (tests).
        first_view_only: keep only each drape's own view (the one the reconstruction sees).
        split: keep only the drapes of this split (``dmap.synth.dataset.split_of``), or all.
    """

    def __init__(self, cache: str | os.PathLike, model: str, categories: Sequence[str] | None = None,
                 augmentation: Augmentation | None = None, seed: int = 0, max_drapes: int | None = None,
                 first_view_only: bool = False, split: str | None = None) -> None:
        if model not in ("back_normals", "mapping"):
            raise InputError(f"ViewDataset model {model!r}: use back_normals or mapping")
        cache = Path(cache)
        _, drapes = cached_drapes(cache, categories, split, max_drapes)
        parts: dict[str, list] = {}
        cat_ids: list[int] = []
        names: list[str] = []
        for d in drapes:
            with np.load(_drape_file(cache, d["category"], d["index"]), allow_pickle=False) as z:
                k = 1 if first_view_only else len(z["yaw"])
                for key in ("mask", "normals", "coords", "garment_depth", "parts", "body_depth", "ref"):
                    parts.setdefault(key, []).append(z[key][:k])
            cat_ids += [CATEGORIES.index(d["category"])] * k
            names += [f"{d['category']}/{d['index']:06d}#{j}" for j in range(k)]
        self.arrays = {k: np.concatenate(v) for k, v in parts.items()}
        self.category = np.asarray(cat_ids, np.int64)
        self.names = names
        self.model = model
        self.augmentation = augmentation
        self.seed = int(seed)
        self._reads = 0

    def __len__(self) -> int:
        return len(self.category)

    def raw(self, i: int) -> dict[str, np.ndarray]:
        """The stored view ``i`` (encoded depths, as float32)."""
        a = self.arrays
        return {"mask": a["mask"][i], "normals": a["normals"][i].astype(np.float32),
                "coords": a["coords"][i].astype(np.float32),
                "garment_depth": a["garment_depth"][i].astype(np.float32),
                "parts": a["parts"][i].astype(np.int64), "body_depth": a["body_depth"][i].astype(np.float32),
                "ref": a["ref"][i]}

    def __getitem__(self, i: int) -> dict[str, Any]:
        v = self.raw(i)
        aug = self.augmentation
        m_f, m_b = v["mask"][0], v["mask"][1]
        n_f, n_b = v["normals"][0], v["normals"][1]
        parts, bdepth = v["parts"].copy(), v["body_depth"].copy()
        cm_f, cm_b = m_f, m_b
        if aug is not None:
            self._reads += 1
            rng = np.random.default_rng([self.seed, i, self._reads, os.getpid()])
            cm_f = _jitter_mask(rng, m_f, aug.mask_jitter)
            n_f = _noisy_normals(rng, n_f, cm_f, aug.normal_noise, aug.normal_smooth_noise)
            if aug.body_shift_px > 0:
                dy, dx = rng.integers(-aug.body_shift_px, aug.body_shift_px + 1, 2)
                parts, bdepth = _shift(parts, int(dy), int(dx)), _shift(bdepth, int(dy), int(dx))
            if aug.body_depth_offset > 0:
                bdepth = np.where(parts > 0, bdepth + rng.normal(0.0, aug.body_depth_offset) / C.DEPTH_SCALE,
                                  0.0).astype(np.float32)
            if self.model == "mapping":
                cm_b = _jitter_mask(rng, m_b, aug.mask_jitter)
                n_b = _noisy_normals(rng, n_b, cm_b, aug.back_normal_noise, aug.normal_smooth_noise)
        ref = C.DepthReference(0.0, 0.0)  # depths are stored encoded: the identity reference
        enc = lambda d: d * np.float32(C.DEPTH_SCALE)  # noqa: E731  (encoded -> metres around 0)
        if self.model == "back_normals":
            cond, _ = C.back_normal_conditions(n_f, cm_f, parts[0], enc(bdepth[0]), parts[1], enc(bdepth[1]), ref)
            x0 = C.back_normal_target(v["normals"][1], m_b)
            loss_mask = C.back_normal_loss_mask(m_b)
        else:
            cond, _ = C.mapping_conditions(n_f, cm_f, n_b, cm_b, parts[0], enc(bdepth[0]), parts[1],
                                           enc(bdepth[1]), ref)
            x0 = C.mapping_target(v["coords"][0], enc(v["garment_depth"][0]), m_f,
                                  v["coords"][1], enc(v["garment_depth"][1]), m_b, ref)
            loss_mask = C.mapping_loss_mask(m_f, m_b)
        if aug is not None and aug.mirror > 0 and rng.random() < aug.mirror:
            cond_names, out_names = C.LAYOUTS[self.model]
            cond, x0 = C.mirror_channels(cond, cond_names), C.mirror_channels(x0, out_names)
            loss_mask = np.ascontiguousarray(loss_mask[..., ::-1])
        return {"x0": x0, "cond": cond, "category": int(self.category[i]), "loss_mask": loss_mask}
