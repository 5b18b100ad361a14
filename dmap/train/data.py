"""Adapters from the synthetic dataset (``dmap.synth.dataset``) to the DISP training loops.

* :func:`isp_garments`: ISP training garments (paper Sec. 3.1): the sewing pattern of every sample
  (SDF + label targets) with its *rest* UV map (atlas target), plus optional pattern-only garments
  drawn with :func:`dmap.synth.patterns.sample_pattern` (no drape needed) that widen the pattern
  space the SDF/label net sees at no simulation cost.
* :func:`fit_normaliser` and :class:`PriorDataset`: the UV diffusion prior's data (paper Sec. 3.2,
  Eqs. uv_map, uv_mask): the *posed* ground-truth UV map ``U`` and panel mask ``M`` of each sample
  (in the world frame, after its view rotation, or in the body frame, before it:
  ``dmap.geometry.frames``), normalised per category and laid out ``(4, R, 2R)``; or, for a
  residual prior, ``U`` minus the sample's rest garment skinned to its body
  (:func:`skinned_rest_maps`, body frame).
* :func:`select_samples` / :func:`data_record`: the list of sample files a run trains on (frozen in
  the run folder so that a resumed run sees the same data while ``dmap-synth`` keeps adding files)
  and its provenance record for the bundle manifest.

No augmentation is applied to the prior's maps: a horizontal flip of the UV layout would swap the
person's left and right while the labelled seams (``seam_side_left`` ...) stay put; the view
rotation about the vertical axis is already randomised by the generator (world frame) or removed
(body frame).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dmap.errors import InputError
from dmap.types import CATEGORIES

__all__ = [
    "LABEL_VOCABULARY",
    "SampleList",
    "select_samples",
    "data_record",
    "isp_label_names",
    "isp_garments",
    "uv_maps",
    "skinned_rest_maps",
    "residual_maps",
    "fit_normaliser",
    "PriorDataset",
    "FileDataset",
    "warn_missing",
]

LABEL_VOCABULARY: tuple[str, ...] = tuple(sorted((
    "armhole_left", "armhole_right", "cuff_left", "cuff_right", "hem", "hem_left", "hem_right",
    "neckline", "neckline_left", "neckline_right", "opening_left", "opening_right",
    "seam_inseam_left", "seam_inseam_right", "seam_shoulder_left", "seam_shoulder_right",
    "seam_side_left", "seam_side_right", "seam_sleeve_left", "seam_sleeve_right", "waist",
)))
"""Every boundary label a ``dmap.synth.patterns`` pattern can carry (its module docstring).

ISP's label head is sized from this fixed list (plus any label seen in the data), so a model's
``label_names`` does not depend on which patterns happened to be drawn."""

SPLIT_ALL = "all"


@dataclass(frozen=True)
class SampleList:
    """The sample files a run trains on.

    Attributes:
        root: dataset folder.
        split: ``"train"``, ``"val"``, ``"test"`` or ``"all"``.
        categories: the categories asked for, in :data:`dmap.types.CATEGORIES` order.
        items: ``(category, index, file name, size in bytes)`` per sample, sorted by category (in
            :data:`dmap.types.CATEGORIES` order) and index.
    """

    root: str
    split: str
    categories: tuple[str, ...]
    items: tuple[tuple[str, int, str, int], ...]

    def __len__(self) -> int:
        return len(self.items)

    def paths(self) -> list[Path]:
        """Sample file paths, in :attr:`items` order."""
        return [Path(self.root) / c / name for c, _, name, _ in self.items]

    def counts(self) -> dict[str, int]:
        """Number of samples per asked-for category (0 included)."""
        out = {c: 0 for c in self.categories}
        for c, *_ in self.items:
            out[c] = out.get(c, 0) + 1
        return out

    def missing_categories(self) -> list[str]:
        """Asked-for categories without any sample."""
        return [c for c, n in self.counts().items() if n == 0]

    def sha256(self) -> str:
        """sha256 over the sorted ``"<category>/<file name> <size>"`` lines: identifies the data."""
        lines = sorted(f"{c}/{name} {size}" for c, _, name, size in self.items)
        return hashlib.sha256("\n".join(lines).encode()).hexdigest()

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (inverse: :meth:`from_dict`)."""
        return {"root": self.root, "split": self.split, "categories": list(self.categories),
                "items": [list(i) for i in self.items]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SampleList":
        """Inverse of :meth:`to_dict`."""
        return cls(str(d["root"]), str(d["split"]), tuple(d["categories"]),
                   tuple((str(c), int(i), str(n), int(s)) for c, i, n, s in d["items"]))

    def dataset(self, render_settings: Any = None) -> "FileDataset":
        """A sequence of :class:`~dmap.synth.dataset.SyntheticSample` over these files."""
        return FileDataset(self, render_settings)


class FileDataset:
    """Loads the samples of a :class:`SampleList` lazily (a ``SyntheticDataset`` look-alike).

    Args:
        samples: the files.
        render_settings: passed to :func:`dmap.synth.dataset.load_sample`.
    """

    def __init__(self, samples: SampleList, render_settings: Any = None) -> None:
        self.samples = samples
        self.render_settings = render_settings
        self._paths = samples.paths()

    def __len__(self) -> int:
        return len(self._paths)

    def __getitem__(self, i: int) -> Any:
        from dmap.synth.dataset import load_sample

        path = self._paths[i]
        if not path.is_file():
            raise InputError(f"sample {path} of this run's data.json is gone; restore it or train "
                             "into a new out_dir")
        return load_sample(path, self.render_settings)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]


def select_samples(root: str | os.PathLike, categories: Sequence[str] | None = None,
                   split: str = "train") -> SampleList:
    """Lists the samples of a dataset folder (deterministic splits: ``dmap.synth.dataset.split_of``).

    Args:
        root: dataset folder ``<root>/<category>/<index:06d>.npz``.
        categories: categories to use (default: all of :data:`dmap.types.CATEGORIES`).
        split: ``"train"``, ``"val"``, ``"test"`` or ``"all"``.

    Returns:
        The sample list (may lack some categories: see :meth:`SampleList.missing_categories`).

    Raises:
        InputError: the folder does not exist, a category or split is unknown, or no sample matches.
    """
    from dmap.synth.dataset import SPLITS, SyntheticDataset

    if split != SPLIT_ALL and split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {', '.join((*SPLITS, SPLIT_ALL))}")
    cats = list(categories) if categories else list(CATEGORIES)
    for c in cats:
        if c not in CATEGORIES:
            raise InputError(f"unknown category {c!r}; expected one of {', '.join(CATEGORIES)}")
    cats = [c for c in CATEGORIES if c in cats]
    ds = SyntheticDataset(root, categories=cats, split=None if split == SPLIT_ALL else split)
    items = tuple(sorted(((c, int(i), p.name, p.stat().st_size) for c, i, p in ds.items),
                         key=lambda it: (CATEGORIES.index(it[0]), it[1])))
    samples = SampleList(str(Path(root)), split, tuple(cats), items)
    if not items:
        raise InputError(f"no {'' if split == SPLIT_ALL else split + ' '}samples of "
                         f"{', '.join(cats)} in {root}; generate some with dmap-synth "
                         f"(or set data.split=all)")
    return samples


def data_record(samples: SampleList) -> dict[str, Any]:
    """Provenance of the training data for a bundle manifest.

    Returns:
        ``{"root", "split", "categories", "samples_per_category", "num_samples", "sha256",
        "synth_config"}``; ``synth_config`` is the content of ``<root>/synth_config.json`` or
        ``None``.
    """
    cfg_path = Path(samples.root) / "synth_config.json"
    synth_config = None
    if cfg_path.is_file():
        try:
            synth_config = json.loads(cfg_path.read_text())
        except json.JSONDecodeError:
            synth_config = None
    return {"root": str(Path(samples.root).resolve()), "split": samples.split,
            "categories": list(samples.categories), "samples_per_category": samples.counts(),
            "num_samples": len(samples), "sha256": samples.sha256(), "synth_config": synth_config}


def _progress(iterable, total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(iterable, total=total, desc=desc, disable=not enabled, leave=False, file=sys.stderr)


def _extra_patterns(categories: Sequence[str], per_category: int, seed: int) -> list[tuple[str, Any]]:
    """Pattern-only garments: ``(category, Pattern)`` drawn from ``numpy.random.default_rng([seed,
    category id, k])`` (independent of the dataset's own RNG streams, which start from its seed)."""
    from dmap.synth.patterns import sample_pattern

    out = []
    for c in categories:
        cid = CATEGORIES.index(c)
        for k in range(per_category):
            rng = np.random.default_rng([seed, 1000 + cid, k])
            out.append((c, sample_pattern(c, rng)))
    return out


def isp_label_names(patterns: Sequence[Any]) -> tuple[str, ...]:
    """The label vocabulary of ISP: :data:`LABEL_VOCABULARY` plus any other label in ``patterns``.

    Args:
        patterns: ``dmap.synth.patterns.Pattern`` objects.

    Returns:
        Sorted label names.
    """
    from dmap.isp.sdf import pattern_label_names

    return tuple(sorted(set(LABEL_VOCABULARY) | set(pattern_label_names(patterns))))


def isp_garments(dataset: Sequence[Any], uv_resolution: int = 64, extra_patterns_per_category: int = 0,
                 seed: int = 0, categories: Sequence[str] | None = None,
                 label_names: Sequence[str] | None = None, progress: bool = False,
                 rest_anchor: str = "none") -> list[Any]:
    """ISP training garments from synthetic samples, plus pattern-only garments.

    Args:
        dataset: ``SyntheticSample`` sequence (a ``SyntheticDataset`` or :meth:`SampleList.dataset`).
        uv_resolution: ``R`` of the rest UV maps (atlas targets).
        extra_patterns_per_category: pattern-only garments (``rest_uv_map=None``) per category.
        seed: seed of the extra patterns.
        categories: categories to draw extra patterns for (default: those of the dataset).
        label_names: label vocabulary (default: :func:`isp_label_names` of all patterns used). Pass
            the model's ``label_names`` when it is already fixed.
        progress: show a tqdm bar while the rest maps are rasterised.
        rest_anchor: ``"joint"`` also computes each sample's ``rest_anchor`` (the anchor joint of its
            rest body, ``dmap.isp.anchor.rest_anchor_point``); ``"none"`` leaves it ``None``.

    Returns:
        ``list[ISPGarment]``: the dataset's garments first (in dataset order, each with
        ``rest_uv_map (2, 3, R, R)`` metres and ``rest_mask (2, R, R) bool``), then the extra ones,
        category by category.
    """
    from dmap.isp.sdf import panels_from_pattern
    from dmap.train.isp import ISPGarment

    from dmap.isp.anchor import REST_ANCHORS, rest_anchor_point

    if rest_anchor not in REST_ANCHORS:
        raise ValueError(f"isp_garments: rest_anchor must be one of {REST_ANCHORS}, got {rest_anchor!r}")
    real = []
    for s in _progress(dataset, len(dataset), "ISP data", progress):
        uv, mask = s.uv_map(uv_resolution, rest=True)
        anchor = rest_anchor_point(s.body_params, s.category) if rest_anchor == "joint" else None
        real.append((s.category, s.pattern, np.asarray(uv, np.float32), np.asarray(mask, bool), anchor))
    if categories is None:
        categories = [c for c in CATEGORIES if any(r[0] == c for r in real)]
    extra = _extra_patterns(categories, extra_patterns_per_category, seed)
    names = tuple(label_names) if label_names is not None else isp_label_names(
        [r[1] for r in real] + [p for _, p in extra])
    out = []
    for c, pattern, uv, mask, anchor in real:
        front, back = panels_from_pattern(pattern, names)
        out.append(ISPGarment(front=front, back=back, category=c, rest_uv_map=uv, rest_mask=mask,
                              rest_anchor=anchor))
    for c, pattern in extra:
        front, back = panels_from_pattern(pattern, names)
        out.append(ISPGarment(front=front, back=back, category=c))
    return out


def uv_maps(dataset: Sequence[Any], resolution: int, rest: bool = False, progress: bool = False,
            frame: str = "world") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-truth UV maps of every sample.

    Args:
        dataset: ``SyntheticSample`` sequence.
        resolution: ``R``.
        rest: rest maps instead of posed ones.
        progress: show a tqdm bar.
        frame: frame of the posed maps, ``"world"`` or ``"body"`` (``dmap.geometry.frames``).

    Returns:
        ``(maps (N, 2, 3, R, R) float32 metres, masks (N, 2, R, R) bool, categories (N,) int64)``,
        category indices in :data:`dmap.types.CATEGORIES`.
    """
    maps, masks, cats = [], [], []
    for s in _progress(dataset, len(dataset), "UV maps", progress):
        uv, m = s.uv_map(resolution, rest=rest, frame=frame)
        maps.append(np.asarray(uv, np.float32))
        masks.append(np.asarray(m, bool))
        cats.append(CATEGORIES.index(s.category))
    r = resolution
    if not maps:
        return (np.zeros((0, 2, 3, r, r), np.float32), np.zeros((0, 2, r, r), bool),
                np.zeros(0, np.int64))
    return np.stack(maps), np.stack(masks), np.asarray(cats, np.int64)


def skinned_rest_maps(dataset: Sequence[Any], resolution: int, masks: np.ndarray, k: int = 8,
                      smoothing: int = 50, progress: bool = False) -> np.ndarray:
    """Each sample's rest garment skinned to its own body, as UV maps in the body frame.

    What a residual prior subtracts (``prior.target=residual``): the simulated rest garment
    (``rest_vertices``) posed by linear-blend skinning of the sample's body
    (:func:`dmap.geometry.skinning.skin_rest_garment_local`, weights as the ``isp_skinning``
    baseline), rasterised on the garment's own pattern and filled on ``masks``.

    Args:
        dataset: ``SyntheticSample`` sequence.
        resolution: ``R``.
        masks: ``(N, 2, R, R)`` bool, the cells each map must fill (the posed maps' masks).
        k, smoothing: skinning weights (:func:`dmap.geometry.skinning.garment_skinning_weights`).
        progress: show a tqdm bar.

    Returns:
        ``(N, 2, 3, R, R)`` float32 metres (sentinel outside ``masks``).
    """
    from dmap.geometry.skinning import skin_rest_garment_local
    from dmap.geometry.uvmap import rasterize_garment

    out = []
    for s, m in zip(_progress(dataset, len(dataset), "skinned rest maps", progress), masks):
        mesh = s.garment_mesh(s.rest_vertices)
        posed = skin_rest_garment_local(mesh, s.body_params, k=k, smoothing=smoothing)
        out.append(rasterize_garment(mesh, posed, resolution, m))
    r = int(resolution)
    return np.stack(out).astype(np.float32) if out else np.zeros((0, 2, 3, r, r), np.float32)


def residual_maps(maps: np.ndarray, masks: np.ndarray, base: np.ndarray) -> np.ndarray:
    """``maps - base`` inside ``masks``, the sentinel outside (``(N, 2, 3, R, R)`` float32)."""
    from dmap.geometry.uvmap import SENTINEL

    inside = np.asarray(masks, bool)[:, :, None]
    return np.where(inside, np.asarray(maps, np.float32) - np.asarray(base, np.float32), SENTINEL).astype(np.float32)


def fit_normaliser(dataset: Sequence[Any], uv_resolution: int = 64,
                   maps: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, margin: float = 1.05) -> Any:
    """Fits the prior's per-category :class:`~dmap.diffusion.normaliser.UVNormaliser` on posed maps.

    Args:
        dataset: ``SyntheticSample`` sequence (ignored when ``maps`` is given).
        uv_resolution: ``R``.
        maps: precomputed :func:`uv_maps` output, to rasterise only once.
        margin: the scale's safety factor (``UVNormaliser.fit``).

    Returns:
        The normaliser (``K = len(CATEGORIES)`` rows; categories without data get pooled values).
    """
    from dmap.diffusion.normaliser import UVNormaliser

    uv, m, c = maps if maps is not None else uv_maps(dataset, uv_resolution)
    if len(uv) == 0:
        raise InputError("fit_normaliser: no samples")
    return UVNormaliser.fit(list(uv), list(m), [int(x) for x in c], num_categories=len(CATEGORIES), margin=margin)


class PriorDataset:
    """The prior's training set: encoded posed UV maps, cached in memory (a torch map dataset).

    Args:
        dataset: ``SyntheticSample`` sequence.
        uv_resolution: ``R``.
        normaliser: the :class:`~dmap.diffusion.normaliser.UVNormaliser` (from :func:`fit_normaliser`).
        maps: precomputed :func:`uv_maps` output (``dataset`` is then ignored).
        progress: show a tqdm bar while the maps are rasterised.

    Items are ``{"x0": (4, R, 2R) float32, "category": int64 scalar tensor}``: normalised positions
    (sentinel -1 outside the mask) and the mask in ``{-1, 1}``, front in columns ``[0, R)``, back in
    ``[R, 2R)`` (conventions.md). No augmentation (see the module docstring).
    """

    def __init__(self, dataset: Sequence[Any], uv_resolution: int, normaliser: Any,
                 maps: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                 progress: bool = False) -> None:
        import torch

        uv, m, c = maps if maps is not None else uv_maps(dataset, uv_resolution, progress=progress)
        if len(uv) == 0:
            raise InputError("PriorDataset: no samples")
        self.normaliser = normaliser
        self.uv_resolution = int(uv_resolution)
        cat = torch.as_tensor(c, dtype=torch.long)
        x0 = normaliser.encode(torch.as_tensor(uv), torch.as_tensor(m), cat)   # (N, 4, R, 2R)
        self.x0 = x0.to(torch.float32).contiguous()
        self.category = cat
        if not torch.isfinite(self.x0).all():
            raise InputError("PriorDataset: a UV map holds non-finite positions; regenerate the sample")

    def __len__(self) -> int:
        return int(self.x0.shape[0])

    def __getitem__(self, i: int) -> dict[str, Any]:
        return {"x0": self.x0[i], "category": self.category[i]}


def warn_missing(samples: SampleList, log: Callable[[str], None]) -> None:
    """Logs one line per asked-for category that has no sample in the chosen split."""
    for c in samples.missing_categories():
        log(f"dmap-train: warning: no {samples.split} sample of category {c!r} in {samples.root}; "
            f"the model will not learn {c} from data")


def truncate_log(path: Path, step: int) -> None:
    """Drop the JSONL log lines of steps after ``step`` (the checkpoint a run resumes from), so a
    resumed run does not log the steps of an interrupted one twice."""
    if not path.is_file():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line).get("step", 0) <= step:
                keep.append(line)
        except json.JSONDecodeError:
            continue
    path.write_text("".join(k + "\n" for k in keep))
