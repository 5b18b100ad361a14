"""The results folder of an evaluation: its run key and one record per sample, each written atomically.

Layout (``docs/evaluation.md``)::

    <output_dir>/run.json                          the run key and what it was computed from
    <output_dir>/samples/<category>_<index:06d>.json   one record per evaluated sample

A record is written to a temporary file beside it and renamed into place, so a killed run leaves
whole records or none; the next run with the same key skips the samples that have one. The folder
belongs to one run key: a run with another key is refused (the message names both keys and the
settings that differ) unless it is asked to discard the old results (``overwrite=true``).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator, Mapping

from dmap.errors import ConfigError, InputError

RUN_FORMAT = "dmap.evaluate-run/1"
"""``format`` of ``run.json``."""

RECORD_FORMAT = "dmap.evaluate-sample/1"
"""``format`` of a per-sample record."""

STATUSES = ("ok", "unreadable", "failed")
"""A record's ``status``: scored; the sample file could not be read (skipped, not retried while the
file is unchanged); the reconstruction or the scoring raised (retried by the next run)."""

PRIOR_FOLDER = "prior"
"""Subfolder with the report of the garment prior's garments when refinement ran (``dmap-evaluate``)."""
REPORT_FILES = ("results.json", "results.md", "samples.csv")
"""What the report step writes beside ``run.json`` (and the ``plots`` folder)."""


def write_atomic(path: str | os.PathLike, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data.encode() if isinstance(data, str) else data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: str | os.PathLike, obj: Any) -> Path:
    """:func:`write_atomic` of ``obj`` as indented JSON."""
    return write_atomic(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


class ResultsFolder:
    """The results folder of one run key.

    Args:
        root: the folder (``output_dir``); created when a run claims it.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    @property
    def run_file(self) -> Path:
        return self.root / "run.json"

    @property
    def samples_dir(self) -> Path:
        return self.root / "samples"

    def record_path(self, name: str) -> Path:
        """Where the record of the sample ``name`` (``<category>_<index:06d>``) goes."""
        return self.samples_dir / f"{name}.json"

    def stored_run(self) -> dict | None:
        """The parsed ``run.json``, or ``None`` when there is none.

        Raises:
            InputError: ``run.json`` exists but is not a run file of this format.
        """
        if not self.run_file.is_file():
            return None
        try:
            stored = json.loads(self.run_file.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"{self.run_file} is damaged ({type(exc).__name__}); remove it or give another output_dir") from None
        if not isinstance(stored, dict) or stored.get("format") != RUN_FORMAT or "run_key" not in stored:
            raise InputError(f"{self.run_file} is not a dmap-evaluate run file ({RUN_FORMAT}); "
                             "give another output_dir")
        return stored

    def claim(self, key: Any, overwrite: bool = False) -> bool:
        """Make the folder the results folder of ``key`` (a :class:`~dmap.evaluation.runkey.RunKey`).

        Returns:
            whether results of another key were discarded.

        Raises:
            ConfigError: the folder holds results of another key (or of a dmap-evaluate before run
                keys) and ``overwrite`` is false.
        """
        from dmap.evaluation.runkey import differences

        stored = self.stored_run()
        discarded = False
        if stored is not None and stored["run_key"] != key.digest:
            if not overwrite:
                changed = differences(stored.get("settings", {}), key.settings)
                what = (f"; they differ in {', '.join(changed[:4])}" + (f" and {len(changed) - 4} more" if len(changed) > 4 else "")
                        if changed else "")
                raise ConfigError(
                    f"{self.root} holds results of run key {stored['run_key'][:12]}, this run's key is {key.short}"
                    f"{what}; give another output_dir, or overwrite=true to discard those results")
            self.discard()
            discarded = True
        elif stored is None and (self.root / "results.json").is_file():
            if not overwrite:
                raise ConfigError(f"{self.root} holds results of a dmap-evaluate without a run key, this run's key is "
                                  f"{key.short}; give another output_dir, or overwrite=true to replace them")
            self.discard()
            discarded = True
        if stored is None or discarded:
            write_json(self.run_file, {"format": RUN_FORMAT, **key.to_json()})
        return discarded

    def discard(self) -> None:
        """Remove what an evaluation wrote here (records, report, plots, the prior's report, ``run.json``);
        other files stay."""
        shutil.rmtree(self.samples_dir, ignore_errors=True)
        shutil.rmtree(self.root / "plots", ignore_errors=True)
        shutil.rmtree(self.root / PRIOR_FOLDER, ignore_errors=True)
        for name in (*REPORT_FILES, self.run_file.name):
            (self.root / name).unlink(missing_ok=True)

    def read_record(self, name: str) -> dict | None:
        """The record of sample ``name``, or ``None`` when it is missing or not a record."""
        try:
            record = json.loads(self.record_path(name).read_text())
        except (OSError, json.JSONDecodeError):
            return None
        if not isinstance(record, dict) or record.get("format") != RECORD_FORMAT:
            return None
        return record

    def finished(self, name: str, run_key: str, sample_sha256: str | None) -> dict | None:
        """The record of sample ``name`` if it need not be evaluated again: of this run key and of
        the same sample file, scored or unreadable (a failed one is tried again)."""
        record = self.read_record(name)
        if record is None or record.get("run_key") != run_key or record.get("sample_sha256") != sample_sha256:
            return None
        return record if record.get("status") in ("ok", "unreadable") else None

    def write_record(self, record: Mapping[str, Any]) -> Path:
        """Write a sample's record atomically (its ``name`` says where)."""
        if record.get("status") not in STATUSES:
            raise ValueError(f"record status {record.get('status')!r} is not one of {STATUSES}")
        return write_json(self.record_path(str(record["name"])), {"format": RECORD_FORMAT, **record})

    def records(self, run_key: str) -> Iterator[dict]:
        """Every record of ``run_key`` in the folder, in file-name order."""
        if not self.samples_dir.is_dir():
            return
        for path in sorted(self.samples_dir.glob("*.json")):
            record = self.read_record(path.stem)
            if record is not None and record.get("run_key") == run_key:
                yield record
