"""The per-sample job of an evaluation: reconstruct, score, describe, record; over one shard.

:func:`evaluate_sample` is everything one sample costs; :func:`evaluate_shard` runs it for the
samples of a shard that have no finished record of the run key yet, writing each record as soon as
it is made (``dmap.evaluation.store``). A sample that cannot be read is recorded as unreadable
and one whose reconstruction raises as failed; the run goes on. A configuration or model-file
error stops the run: it would fail every sample.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from dmap.errors import ConfigError, InputError, ModelFileError


@dataclass
class ShardSummary:
    """What a shard run did.

    Attributes:
        evaluated: samples reconstructed and scored now.
        resumed: samples skipped because they had a finished record of the run key.
        unreadable: samples whose file could not be read (recorded now).
        failed: samples whose reconstruction or scoring raised (recorded now).
    """

    evaluated: int = 0
    resumed: int = 0
    unreadable: int = 0
    failed: int = 0


def _one_line(exc: BaseException) -> str:
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def evaluate_sample(pipeline: Any, ref: Any, run_key: str, seed: int = 0, digest: str | None = None) -> dict:
    """The record of one sample: its metrics, descriptors and timings, or why it has none.

    Args:
        pipeline: a ``dmap.pipeline.Pipeline``.
        ref: the sample (``dmap.evaluation.samples.SampleRef``).
        run_key: the run key's digest, stored in the record.
        seed: the run context's seed.
        digest: the sample file's sha256 (computed when not given).

    Returns:
        ``{"name", "category", "index", "source", "sample_sha256", "run_key", "status", "error",
        "metrics", "descriptors", "seconds", "score_seconds"}`` and, for a scored sample,
        ``torch_threads``; ``status`` is ``ok``, ``unreadable`` or ``failed``. A scored sample whose
        garment the refiner changed also has ``prior``: ``{"metrics", "seconds"}`` of the garment
        prior's garment with the estimated body, as ``experiment=no_refine`` would score it, and the
        seconds of the stages up to the prior (``dmap.evaluation.report.stage_rows``).

    Raises:
        ConfigError, ModelFileError: the configuration or its weights cannot run at all.
    """
    from dmap.evaluation.scoring import FINE_PIXEL_M, describe, score

    digest = ref.digest() if digest is None else digest
    record = {"name": ref.name, "category": ref.category, "index": int(ref.index), "source": str(ref.path),
              "sample_sha256": digest, "run_key": run_key, "status": "ok", "error": None,
              "metrics": None, "descriptors": None, "seconds": None, "score_seconds": None}
    if digest is None:
        return {**record, "status": "unreadable", "error": f"cannot read {ref.path}"}
    try:
        sample = ref.load()
    except InputError as exc:
        return {**record, "status": "unreadable", "error": " ".join(str(exc).split())}
    t0 = time.perf_counter()
    try:
        result = pipeline.run(sample.to_context(seed))
        t1 = time.perf_counter()
        metrics = score(result.garment.mesh, sample, FINE_PIXEL_M, body=result.body)
        prior = _prior_stage(result, sample, t1 - t0)
        descriptors = describe(sample)
    except (ConfigError, ModelFileError):
        raise
    except Exception as exc:  # one sample's failure is recorded; the run goes on
        return {**record, "status": "failed", "error": _one_line(exc), "seconds": time.perf_counter() - t0}
    extra = {} if prior is None else {"prior": prior}
    return {**record, "metrics": metrics, "descriptors": descriptors, "seconds": t1 - t0,
            "score_seconds": time.perf_counter() - t1, "torch_threads": _torch_threads(), **extra}


REFINER_STAGES = ("body_refiner", "garment_refiner")
"""The stages after the garment prior (``dmap.pipeline.Pipeline.run``)."""


def _prior_stage(result: Any, sample: Any, seconds: float) -> dict | None:
    """The prior's garment scored as the run without refinement scores it (the observations' body, the
    seconds without the refiners'), or ``None`` when the garment refiner left it as it was."""
    from dmap.evaluation.scoring import FINE_PIXEL_M, score

    if result.prior is None or result.garment is result.prior.posed:
        return None
    refine = sum(float(result.timings.get(stage, 0.0)) for stage in REFINER_STAGES)
    return {"metrics": score(result.prior.posed.mesh, sample, FINE_PIXEL_M, body=result.observations.body),
            "seconds": seconds - refine}


def _torch_threads() -> int | None:
    """torch's intra-op thread count, which the refiners' results depend on in the last digits."""
    import sys

    torch = sys.modules.get("torch")  # only if the pipeline imported it
    return int(torch.get_num_threads()) if torch is not None else None


def evaluate_shard(make_pipeline: Callable[[], Any], refs: Sequence[Any], folder: Any, run_key: str, seed: int = 0,
                   log: Callable[[str], None] | None = None) -> ShardSummary:
    """Evaluate the samples of ``refs`` that have no finished record in ``folder``.

    Args:
        make_pipeline: builds the pipeline; called once, before the first sample that needs it
            (a run that only resumes loads no model).
        refs: the shard's samples.
        folder: the ``dmap.evaluation.store.ResultsFolder`` claimed for ``run_key``.
        run_key: the run key's digest.
        seed: the run context's seed.
        log: called with one line per sample.
    """
    summary = ShardSummary()
    pipeline = None
    for i, ref in enumerate(refs, 1):
        digest = ref.digest()
        if folder.finished(ref.name, run_key, digest) is not None:
            summary.resumed += 1
            continue
        if pipeline is None and digest is not None:
            pipeline = make_pipeline()
        record = evaluate_sample(pipeline, ref, run_key, seed, digest)
        folder.write_record(record)
        where = f"[{i}/{len(refs)}] {ref.category}/{ref.index:06d}"
        if record["status"] == "ok":
            summary.evaluated += 1
            line = ", ".join(f"{k}={v:.4f}" for k, v in record["metrics"].items())
        else:
            setattr(summary, record["status"], getattr(summary, record["status"]) + 1)
            line = f"{record['status']}, skipped: {record['error']}"
        if log:
            log(f"{where}: {line}")
    return summary
