"""Training data of the photo network: shaded renders of many yaws per drape, and their randomisation.

The costly part of a synthetic sample is its drape; a render at another yaw costs a few hundredths
of a second. :func:`build_photo_cache` renders ``views_per_drape`` yaws of every drape (the yaws of
:func:`dmap.mapping.views.view_yaws`, the same as the mapping networks' view cache, the first being
the sample's own view) with a fresh appearance (colours, texture, light, background) per extra view,
and stores, one compressed file per drape (``<cache>/<category>/<index:06d>.npz``, arrays ``(K, ...)``):

``rgb`` (3, H, W) uint8, the shaded front view (``SyntheticSample.renders["rgb"]``);
``labels`` (H, W) uint8, :data:`LABELS` (0 background, 1 visible body, 2 garment);
``normals`` (3, H, W) int8, camera-frame unit normals x 127 of the visible surface (garment normals on
the garment, the body's on the visible body), 0 on the background;
``keypoints`` (J, 3) float32, COCO keypoints (column, row, in-image flag) as
``BodyEstimate.keypoints2d``; ``yaw`` float32.

The view cache of :mod:`dmap.mapping.views` (``ViewCacheSettings``, its key and its atomic writes)
is reused; it stores no colour image, so the photo cache is a sibling folder ``photo-<key>``.
:class:`PhotoDataset` reads a cache into memory and yields items randomised afresh on every read
(:class:`AppearanceAugmentation`): backgrounds (solid, gradient, noise, crops of other renders),
garment recolouring and prints, skin tone, low-frequency lighting, colour, contrast and gamma, a
small scale and shift, a horizontal flip (left and right keypoints swapped, ``n_x`` negated),
blur, noise, JPEG (OpenCV) and grayscale.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dmap.body import flip_permutation
from dmap.mapping.views import ViewCacheSettings, _write_npz, view_yaws
from dmap.types import CATEGORIES

PHOTO_CACHE_FORMAT = 1
INDEX_FILE = "photo_views.json"
LABELS: tuple[str, ...] = ("background", "body", "garment")
"""Classes of the per-pixel label map, in index order."""
NORMAL_SCALE = 127.0


def cache_folder(cache_root: str | os.PathLike, settings: ViewCacheSettings, samples_sha: str) -> Path:
    """``<cache_root>/photo-<key>``: the key covers the settings, the sample list and this format."""
    return Path(cache_root) / f"photo-{settings.key(f'{samples_sha}:photo{PHOTO_CACHE_FORMAT}')}"


def view_appearance_seed(sample: Any, view: int) -> int:
    """The appearance seed of view ``view`` of a drape: the sample's own for view 0, fresh for the others."""
    if view == 0:
        return int(sample.appearance_seed)
    return int(np.random.default_rng([int(sample.appearance_seed), view, 7]).integers(2**31))


def render_photo_view(sample: Any, yaw: float, appearance_seed: int) -> dict[str, np.ndarray]:
    """Render one view of a drape at ``yaw`` with the appearance ``appearance_seed``, encoded for the cache."""
    from dmap.synth.dataset import SyntheticSample

    fields = {f.name: getattr(sample, f.name) for f in dataclasses.fields(SyntheticSample)}
    fields.update(view_angle=float(yaw), appearance_seed=int(appearance_seed))
    view = SyntheticSample(**fields)
    for cached in ("garment", "body", "pattern"):  # reuse the costly topology and body builds
        if cached in sample.__dict__:
            view.__dict__[cached] = sample.__dict__[cached]
    o = view.observations
    garment, body = o.garment_mask[0], o.body_mask[0]
    labels = np.where(garment, 2, np.where(body, 1, 0)).astype(np.uint8)
    normals = np.where(garment[None], o.garment_normals[0], np.where(body[None], o.body_normals[0], 0.0))
    kp = view.renders["keypoints2d"]
    return {
        "rgb": np.clip(np.round(o.shaded_rgb * 255.0), 0, 255).astype(np.uint8),
        "labels": labels,
        "normals": np.clip(np.round(normals * NORMAL_SCALE), -127, 127).astype(np.int8),
        "keypoints": np.asarray(kp, np.float32),
        "yaw": np.float32(yaw),
    }


def _drape_file(cache: Path, category: str, index: int) -> Path:
    return cache / category / f"{index:06d}.npz"


def cache_photo_drape(sample: Any, cache: Path, settings: ViewCacheSettings) -> Path:
    """Render and store every view of one drape (skipped when its file exists)."""
    path = _drape_file(cache, sample.category, sample.index)
    if path.is_file():
        return path
    from dmap.synth.dataset import RenderSettings

    sample.render_settings = RenderSettings(resolution=settings.resolution, margin=settings.margin,
                                            uv_resolution=sample.render_settings.uv_resolution)
    views = [render_photo_view(sample, yaw, view_appearance_seed(sample, j))
             for j, yaw in enumerate(view_yaws(sample, settings))]
    _write_npz(path, {k: np.stack([v[k] for v in views]) for k in views[0]})
    return path


def build_photo_cache(sample_paths: Sequence[str | os.PathLike], cache_root: str | os.PathLike,
                      settings: ViewCacheSettings, samples_sha: str, progress: bool = True,
                      log: Callable[[str], None] | None = None) -> Path:
    """Render the photo views of every sample into :func:`cache_folder` (resumable: done drapes stay).

    Args:
        sample_paths: sample files (``<root>/<category>/<index>.npz``).
        cache_root: parent folder of caches.
        settings: yaws, resolution and framing margin.
        samples_sha: digest of the sample list (``dmap.train.data.SampleList.sha256``).
        progress: a tqdm bar.
        log: receives one line when drapes are rendered.

    Returns:
        The cache folder (with its index ``photo_views.json``).
    """
    from tqdm.auto import tqdm

    from dmap.synth.dataset import load_sample

    cache = cache_folder(cache_root, settings, samples_sha)
    cache.mkdir(parents=True, exist_ok=True)
    entries = [{"category": Path(p).parent.name, "index": int(Path(p).stem), "sample": str(p)} for p in sample_paths]
    todo = [e for e in entries if not _drape_file(cache, e["category"], e["index"]).is_file()]
    if log and todo:
        log(f"photo view cache {cache}: rendering {len(todo)} of {len(entries)} drapes "
            f"({settings.views_per_drape} views each)")
    for e in tqdm(todo, disable=not progress, desc="render photo views"):
        cache_photo_drape(load_sample(e["sample"]), cache, settings)
    index_path = cache / INDEX_FILE
    names = json.loads(index_path.read_text()).get("keypoint_names", []) if index_path.is_file() else []
    if not names:
        from dmap.body import BodyModel

        params = load_sample(entries[0]["sample"]).body_params
        names = list(BodyModel(params["resolution"]).from_params(params).keypoint_names)
    index = {"format": PHOTO_CACHE_FORMAT, "settings": dataclasses.asdict(settings), "samples_sha": samples_sha,
             "keypoint_names": names, "labels": list(LABELS),
             "drapes": [{"category": e["category"], "index": e["index"]} for e in entries]}
    tmp = cache / (INDEX_FILE + ".tmp")
    tmp.write_text(json.dumps(index, indent=1))
    tmp.replace(index_path)
    return cache


def map_points(A: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Apply an OpenCV affine map ``A`` (``(2, 3)`` or ``(3, 3)``, on pixel indices: centres at integers)
    to ``(N, 2)`` points in dmap's pixel coordinates (``docs/conventions.md``: centres at ``j + 0.5``)."""
    A = np.asarray(A, np.float64)
    return ((np.asarray(xy, np.float64) - 0.5) @ A[:2, :2].T + A[:2, 2] + 0.5).astype(np.float32)


@dataclass
class AppearanceAugmentation:
    """Randomisation of a rendered view, drawn per item (a probability of 0 switches a term off).

    Attributes:
        background: probability of replacing the rendered background (solid, gradient, coloured
            noise or a crop of another render, equally likely).
        recolour: probability of recolouring the garment (a random hue turn and saturation) ...
        pattern: ... and of printing a random stripe or noise pattern on it.
        skin: probability of changing the skin tone (a random per-channel gain on the body).
        lighting: probability of a low-frequency multiplicative light field over the image.
        colour: probability of global brightness, contrast, gamma, saturation and channel gains.
        scale: maximum relative zoom (uniform in ``[1 - scale, 1 + scale]``).
        shift_px: maximum shift in pixels.
        flip: probability of a horizontal flip.
        blur: probability of a Gaussian blur (sigma up to 1.5 px).
        noise: maximum std of additive Gaussian pixel noise.
        jpeg: probability of a JPEG round trip (quality 25-95, OpenCV).
        grayscale: probability of a grayscale image.
    """

    background: float = 0.8
    recolour: float = 0.5
    pattern: float = 0.25
    skin: float = 0.5
    lighting: float = 0.5
    colour: float = 0.8
    scale: float = 0.08
    shift_px: int = 6
    flip: float = 0.5
    blur: float = 0.3
    noise: float = 0.03
    jpeg: float = 0.5
    grayscale: float = 0.05


def _smooth_noise(rng: np.random.Generator, channels: int, size: int, cells: int) -> np.ndarray:
    import cv2

    coarse = rng.random((cells, cells, channels)).astype(np.float32)
    out = cv2.resize(coarse, (size, size), interpolation=cv2.INTER_CUBIC)
    return out.reshape(size, size, channels)


def _background(rng: np.random.Generator, size: int, other: np.ndarray | None) -> np.ndarray:
    """A random ``(H, W, 3)`` float background."""
    kind = int(rng.integers(4 if other is not None else 3))
    if kind == 0:
        return np.broadcast_to(rng.random(3).astype(np.float32), (size, size, 3)).copy()
    if kind == 1:
        a, b = rng.random(3), rng.random(3)
        d = rng.normal(size=2)
        d /= np.linalg.norm(d) + 1e-9
        yy, xx = np.mgrid[0:size, 0:size] / (size - 1) - 0.5
        t = np.clip(xx * d[0] + yy * d[1] + 0.5, 0, 1)[..., None]
        return (a * (1 - t) + b * t).astype(np.float32)
    if kind == 2:
        field = _smooth_noise(rng, 3, size, int(rng.integers(2, 17)))
        return np.clip(field * rng.uniform(0.3, 1.0) + rng.uniform(0, 0.5), 0, 1).astype(np.float32)
    img = other.transpose(1, 2, 0).astype(np.float32) / 255.0
    img = img[:, ::-1] if rng.random() < 0.5 else img
    return np.roll(img, (int(rng.integers(size)), int(rng.integers(size))), axis=(0, 1)).copy()


def _hue_turn(rgb: np.ndarray, angle: float, saturation: float) -> np.ndarray:
    """Turn the hue of ``(N, 3)`` colours by ``angle`` radians about the grey axis, scale chroma."""
    grey = rgb.mean(axis=1, keepdims=True)
    chroma = rgb - grey
    k = np.ones(3) / np.sqrt(3.0)
    c, s = np.cos(angle), np.sin(angle)
    turned = chroma * c + np.cross(k, chroma) * s + np.outer(chroma @ k, k) * (1 - c)
    return np.clip(grey + saturation * turned, 0, 1)


def augment_view(rng: np.random.Generator, rgb: np.ndarray, labels: np.ndarray, normals: np.ndarray,
                 keypoints: np.ndarray, aug: AppearanceAugmentation, flip_perm: np.ndarray,
                 other_rgb: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Randomise one rendered view.

    Args:
        rng: the generator of this read.
        rgb: ``(3, H, W)`` uint8 render.
        labels: ``(H, W)`` uint8 :data:`LABELS`.
        normals: ``(3, H, W)`` float32 camera-frame normals (0 on the background).
        keypoints: ``(J, 3)`` float32 (column, row, in-image flag), pixel centres at ``j + 0.5``.
        aug: what to randomise.
        flip_perm: :func:`flip_permutation` of the keypoints.
        other_rgb: another ``(3, H, W)`` uint8 render whose crops may become the background.

    Returns:
        ``(rgb (3, H, W) float32 in [0, 1], labels, normals, keypoints)`` after the same geometric
        change; keypoints that leave the image get flag 0.
    """
    import cv2

    H, W = labels.shape
    img = rgb.transpose(1, 2, 0).astype(np.float32) / 255.0
    n = normals.transpose(1, 2, 0).copy()
    lab = labels.copy()
    kp = keypoints.copy()
    garment, body = lab == 2, lab == 1
    if rng.random() < aug.recolour and garment.any():
        img[garment] = _hue_turn(img[garment], rng.uniform(-np.pi, np.pi), rng.uniform(0.3, 1.6))
    if rng.random() < aug.pattern and garment.any():
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        if rng.random() < 0.5:
            theta, period = rng.uniform(0, np.pi), rng.uniform(3, 16)
            w = (np.sin((xx * np.cos(theta) + yy * np.sin(theta)) * 2 * np.pi / period) > 0).astype(np.float32)
        else:
            w = _smooth_noise(rng, 1, H, int(rng.integers(4, 33)))[..., 0]
        tint = rng.random(3).astype(np.float32)
        strength = rng.uniform(0.3, 0.9)
        shade = img[garment].mean(axis=1, keepdims=True)
        img[garment] = img[garment] * (1 - strength * w[garment, None]) + \
            strength * w[garment, None] * tint * np.clip(shade * 1.5, 0, 1)
    if rng.random() < aug.skin and body.any():
        img[body] = np.clip(img[body] * rng.uniform(0.5, 1.4, 3), 0, 1)
    if rng.random() < aug.background:
        bg = _background(rng, H, other_rgb)
        alpha = (lab > 0).astype(np.float32)
        if rng.random() < 0.5:
            alpha = cv2.GaussianBlur(alpha, (3, 3), 0.6)
        img = img * alpha[..., None] + bg * (1 - alpha[..., None])
    if rng.random() < aug.lighting:
        img = img * (0.5 + _smooth_noise(rng, 1, H, int(rng.integers(2, 5))) * rng.uniform(0.4, 1.0))
    if rng.random() < aug.colour:
        img = img * rng.uniform(0.6, 1.3) + rng.uniform(-0.1, 0.1)
        img = (img - img.mean()) * rng.uniform(0.7, 1.3) + img.mean()
        img = np.clip(img, 0, 1) ** rng.uniform(0.7, 1.4)
        grey = img.mean(axis=2, keepdims=True)
        img = grey + (img - grey) * rng.uniform(0.5, 1.4)
        img = img * rng.uniform(0.85, 1.15, 3)
    img = np.clip(img, 0, 1).astype(np.float32)
    # geometry: zoom about the centre, shift, flip (the same for every array)
    s = 1.0 + rng.uniform(-aug.scale, aug.scale)
    tx, ty = rng.uniform(-aug.shift_px, aug.shift_px, 2)
    flip = rng.random() < aug.flip
    A = np.array([[s, 0, (1 - s) * (W - 1) / 2 + tx], [0, s, (1 - s) * (H - 1) / 2 + ty]], np.float32)
    if flip:
        A[0] = [-s, 0, (W - 1) - A[0, 2]]
    if s != 1.0 or tx or ty or flip:
        img = cv2.warpAffine(img, A, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        lab = cv2.warpAffine(lab, A, (W, H), flags=cv2.INTER_NEAREST, borderValue=0)
        n = cv2.warpAffine(n, A, (W, H), flags=cv2.INTER_NEAREST, borderValue=(0, 0, 0))
        xy = map_points(A, kp[:, :2])
        if flip:
            n[..., 0] *= -1.0
            xy, flags = xy[flip_perm], kp[flip_perm, 2]
        else:
            flags = kp[:, 2]
        inside = (xy[:, 0] >= 0) & (xy[:, 0] <= W) & (xy[:, 1] >= 0) & (xy[:, 1] <= H)
        kp = np.concatenate([xy, (flags * inside)[:, None]], axis=1).astype(np.float32)
    n[lab == 0] = 0.0
    if rng.random() < aug.blur:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 1.5))
    if aug.noise > 0:
        img = img + rng.normal(0, rng.uniform(0, aug.noise), img.shape).astype(np.float32)
    img = np.clip(img, 0, 1)
    if rng.random() < aug.jpeg:
        ok, buf = cv2.imencode(".jpg", (img * 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(25, 96))])
        if ok:
            img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).astype(np.float32) / 255.0
    if rng.random() < aug.grayscale:
        img = np.repeat(img.mean(axis=2, keepdims=True), 3, axis=2)
    return (np.ascontiguousarray(img.transpose(2, 0, 1), np.float32), lab.astype(np.int64),
            np.ascontiguousarray(n.transpose(2, 0, 1), np.float32), kp)


class PhotoDataset:
    """Training (or validation) items from a photo view cache.

    Args:
        cache: a folder made by :func:`build_photo_cache`.
        split: keep only the drapes of this split (``dmap.synth.dataset.split_of``), or all (``None``).
        categories: categories to keep (default all).
        augmentation: the randomisation (``None``: the renders as they are, for validation).
        seed: seed of the randomisation (items differ per read; the n-th read of item i is the same in
            every process, so an evaluation on randomised views is reproducible).
        first_view_only: only each drape's own view (the sample's render, the pipeline's input).
        max_drapes: keep only the first N drapes (tests).

    Items: ``{"image": (3, H, W) float32, "labels": (H, W) int64, "normals": (3, H, W) float32,
    "keypoints": (J, 3) float32, "category": int}``.
    """

    def __init__(self, cache: str | os.PathLike, split: str | None = None, categories: Sequence[str] | None = None,
                 augmentation: AppearanceAugmentation | None = None, seed: int = 0,
                 first_view_only: bool = False, max_drapes: int | None = None) -> None:
        from dmap.mapping.views import cached_drapes

        cache = Path(cache)
        index, drapes = cached_drapes(cache, categories, split, max_drapes, kind="photo view cache",
                                      build="dmap-train task=photo", empty=f"{split} " if split else "",
                                      index_file=INDEX_FILE)
        parts: dict[str, list] = {}
        cat_ids: list[int] = []
        self.names: list[str] = []
        for d in drapes:
            with np.load(_drape_file(cache, d["category"], d["index"]), allow_pickle=False) as z:
                k = 1 if first_view_only else len(z["yaw"])
                for key in ("rgb", "labels", "normals", "keypoints"):
                    parts.setdefault(key, []).append(z[key][:k])
            cat_ids += [CATEGORIES.index(d["category"])] * k
            self.names += [f"{d['category']}/{d['index']:06d}#{j}" for j in range(k)]
        self.arrays = {k: np.concatenate(v) for k, v in parts.items()}
        self.category = np.asarray(cat_ids, np.int64)
        self.keypoint_names: tuple[str, ...] = tuple(index["keypoint_names"])
        self.flip_perm = flip_permutation(self.keypoint_names)
        self.augmentation = augmentation
        self.seed = int(seed)
        self._reads = 0

    def __len__(self) -> int:
        return len(self.category)

    def __getitem__(self, i: int) -> dict[str, Any]:
        a = self.arrays
        rgb, labels = a["rgb"][i], a["labels"][i]
        normals = a["normals"][i].astype(np.float32) / NORMAL_SCALE
        kp = a["keypoints"][i].astype(np.float32)
        if self.augmentation is None:
            image = rgb.astype(np.float32) / 255.0
            labels = labels.astype(np.int64)
        else:
            self._reads += 1
            rng = np.random.default_rng([self.seed, i, self._reads])
            other = a["rgb"][int(rng.integers(len(self)))]
            image, labels, normals, kp = augment_view(rng, rgb, labels, normals, kp, self.augmentation,
                                                      self.flip_perm, other)
        norm = np.linalg.norm(normals, axis=0, keepdims=True)
        normals = np.divide(normals, norm, out=np.zeros_like(normals), where=norm > 0)
        return {"image": image, "labels": labels, "normals": normals, "keypoints": kp,
                "category": int(self.category[i])}
