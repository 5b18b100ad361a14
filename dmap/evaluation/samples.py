"""Where the samples of an evaluation come from: sample sources, the choice of samples, shards.

A *sample source* reads one folder format. It lists the samples of a folder as
:class:`SampleRef` (category, index, file and a loader) without loading them: a file that cannot
be read fails when its sample is evaluated, is recorded as unreadable, and the run goes on.
dmap's synthetic dataset (``<root>/<category>/<index:06d>.npz``, ``docs/data.md``) is the
built-in source; another format registers its own with :func:`register_source`. What a loaded
sample must offer is what the pipeline's oracle stages and :func:`dmap.evaluation.scoring.score`
read: ``category``, ``index``, ``to_context(seed)``, ``camera``, ``observations.garment_silhouette``,
``garment_vertices`` and ``garment.mesh_faces`` (``describe`` reads more where it exists).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

from dmap.errors import InputError

SPLITS = ("train", "val", "test", "all")
"""``dmap.synth.dataset.SPLITS`` and ``all`` (every sample of the folder)."""


@dataclass(frozen=True)
class SampleRef:
    """One sample of a source, not loaded.

    Attributes:
        category: garment category.
        index: the sample's index within its category.
        path: its file (or folder).
        load: reads the sample; raises :class:`~dmap.errors.InputError` for a file it cannot read.
    """

    category: str
    index: int
    path: Path
    load: Callable[[], Any]

    @property
    def name(self) -> str:
        """``<category>_<index:06d>``: the name of the sample's record."""
        return f"{self.category}_{self.index:06d}"

    def digest(self) -> str | None:
        """sha256 of the sample's file (of a folder: of its files, :func:`content_digest`), or
        ``None`` when it cannot be read."""
        return content_digest(self.path)


class SampleSource(Protocol):
    """A folder format that :func:`choose_refs` can list samples from."""

    name: str

    def accepts(self, root: Path) -> bool:
        """Whether ``root`` is a folder of this format."""

    def refs(self, root: Path, split: str | None, categories: Sequence[str] | None) -> list[SampleRef]:
        """The samples of ``root`` in ``split`` (``None``: all) and ``categories`` (``None``: all), in a
        stable order (by category, then index).

        Raises:
            InputError: an unknown category or split.
        """


def _category_folders(root: Path) -> list[str]:
    from dmap.types import CATEGORIES

    return [c for c in CATEGORIES if (root / c).is_dir()]


class SyntheticSource:
    """dmap's synthetic dataset: ``<root>/<category>/<index:06d>.npz`` (``dmap.synth.dataset``)."""

    name = "synthetic"

    def accepts(self, root: Path) -> bool:
        """Whether a category folder of ``root`` holds a sample file."""
        return any(next((root / c).glob("[0-9]*.npz"), None) is not None for c in _category_folders(root))

    def refs(self, root: Path, split: str | None, categories: Sequence[str] | None) -> list[SampleRef]:
        from dmap.synth.dataset import SyntheticDataset, load_sample

        ds = SyntheticDataset(root, categories, split)
        settings = ds.render_settings
        return [SampleRef(c, i, p, lambda p=p: load_sample(p, settings)) for c, i, p in ds.items]


class CaseSource:
    """Test cases with no sewing pattern (``dmap.cases``, ``docs/cases.md``): every ``case.json``
    below the folder. All of them are test cases, so only ``split=all`` or ``test`` lists them; a
    case whose ``case.json`` cannot be read is listed (category ``unknown``) so that it is counted
    as unreadable while the run goes on."""

    name = "cases"

    def accepts(self, root: Path) -> bool:
        from dmap.cases import is_case_dataset

        return is_case_dataset(root)

    def refs(self, root: Path, split: str | None, categories: Sequence[str] | None) -> list[SampleRef]:
        from dmap.cases import CASE_FILE, CaseDataset, load_case

        if split not in (None, "test"):
            raise InputError(f"{root} is a folder of test cases (docs/cases.md): it has no {split!r} split; "
                             "use split=all")
        ds = CaseDataset(root, categories)
        refs = [SampleRef(c, i, f, lambda f=f, i=i: load_case(f, i)) for c, i, f in ds.items]
        for k, (folder, message) in enumerate(ds.unreadable):
            refs.append(SampleRef("unknown", k, folder / CASE_FILE, lambda message=message: _refuse(message)))
        return refs


def _refuse(message: str) -> Any:
    raise InputError(message)


_SOURCES: list[SampleSource] = [SyntheticSource(), CaseSource()]


def register_source(source: SampleSource) -> None:
    """Add a folder format; sources are tried in the order they were added, the built-in first (it
    accepts a folder only if a category folder in it holds a ``<index>.npz``).

    Raises:
        ValueError: a source of that name is registered.
    """
    if any(s.name == source.name for s in _SOURCES):
        raise ValueError(f"a sample source named {source.name!r} is registered")
    _SOURCES.append(source)


def sources() -> tuple[SampleSource, ...]:
    """The registered sample sources."""
    return tuple(_SOURCES)


def find_source(root: str | os.PathLike) -> SampleSource:
    """The first registered source that reads ``root``.

    Raises:
        InputError: ``root`` is not a folder, or no source reads it.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"dataset folder {root} does not exist; give data=<folder of samples> "
                         "(e.g. one written by dmap-synth)")
    for source in _SOURCES:
        if source.accepts(root):
            return source
    if _category_folders(root):  # a synthetic dataset without samples (yet): "no samples in ... for split"
        return _SOURCES[0]
    names = ", ".join(s.name for s in _SOURCES)
    raise InputError(f"no samples in {root}: it is not a dataset folder of a known format ({names}; "
                     "a synthetic dataset has one folder per category, e.g. skirt/000000.npz)")


def choose_refs(data: str | os.PathLike, split: str = "test", per_category: int = 0,
                categories: Sequence[str] | None = None) -> list[SampleRef]:
    """The first ``per_category`` samples (0: all) of each category of ``split`` in ``data``.

    Args:
        data: the dataset folder.
        split: ``train``, ``val``, ``test`` or ``all`` (every sample of the folder).
        per_category: at most this many samples per category; 0: all.
        categories: the categories to take; ``None``: all.

    Raises:
        InputError: no folder, an unknown format, split or category, or no sample matches.
    """
    if split not in SPLITS:
        raise InputError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
    source = find_source(data)
    refs = source.refs(Path(data), None if split == "all" else split, categories)
    chosen, count = [], {}
    for ref in refs:
        if per_category and count.get(ref.category, 0) >= per_category:
            continue
        count[ref.category] = count.get(ref.category, 0) + 1
        chosen.append(ref)
    if not chosen:
        which = f"categories {', '.join(categories)}" if categories else "any category"
        hint = "generate more with dmap-synth or use split=all" if split != "all" else "generate some with dmap-synth"
        raise InputError(f"no samples in {data} for split {split!r} and {which}; {hint}")
    return chosen


def choose_samples(data: str | os.PathLike, split: str = "test", per_category: int = 0,
                   categories: Sequence[str] | None = None) -> list[Any]:
    """The samples of :func:`choose_refs`, loaded (for scripts that take every sample at once).

    Raises:
        InputError: as :func:`choose_refs`, or a sample cannot be read.
    """
    return [ref.load() for ref in choose_refs(data, split, per_category, categories)]


def shard(refs: Sequence[SampleRef], index: int, count: int) -> list[SampleRef]:
    """Shard ``index`` of ``count``: every ``count``-th sample from the ``index``-th, so that each
    shard gets about as many samples of each category.

    Raises:
        ValueError: ``index`` is not in ``[0, count)``.
    """
    if count < 1 or not 0 <= index < count:
        raise ValueError(f"shard {index} of {count}: the shard must be in [0, num_shards) and num_shards >= 1")
    return list(refs[index::count])


def content_digest(path: str | os.PathLike) -> str | None:
    """sha256 of a file; of a folder, of the sorted list of its files' relative paths and sha256s
    (hidden files left out); ``None`` for a path that does not exist or cannot be read."""
    from dmap.disp.bundle import sha256_of

    path = Path(path)
    try:
        if path.is_file():
            return sha256_of(path)
        if path.is_dir():
            h = hashlib.sha256()
            for p in sorted(q for q in path.rglob("*") if q.is_file()):
                rel = p.relative_to(path)
                if any(part.startswith(".") for part in rel.parts):
                    continue
                h.update(f"{rel.as_posix()}\0{sha256_of(p)}\n".encode())
            return h.hexdigest()
    except OSError:
        return None
    return None
