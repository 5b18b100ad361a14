"""Helpers for tests, the evaluator, baselines and plugin authors, on synthetic samples with ground truth.

A plugin author checks a new stage on the shipped example with every other stage answered from the
ground truth::

    from dmap.evaluate import score
    from dmap.testing import oracle_pipeline, shipped_sample

    sample = shipped_sample()
    result = oracle_pipeline(segmenter=MySegmenterConfig()).run(sample.to_context())
    print(score(result.garment.mesh, sample))

The pipeline comes from the one builder, :meth:`dmap.pipeline.Pipeline.from_config`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["SHIPPED_EXAMPLE", "ORACLE_CONFIG", "oracle_config", "oracle_pipeline", "shipped_sample",
           "true_rest_garment"]

SHIPPED_EXAMPLE = "builtin://examples/synthetic_skirt.npz"
"""Asset URI of the synthetic sample shipped with dmap (the default ``input`` of dmap-reconstruct)."""

ORACLE_CONFIG: dict[str, str] = {
    "segmenter": "oracle",
    "framer": "identity",
    "normal_estimator": "oracle",
    "body_estimator": "oracle",
    "back_normal_model": "oracle",
    "mapping_model": "oracle",
    "garment_prior": "oracle",
    "body_refiner": "none",
    "garment_refiner": "none",
}
"""Stage -> component of the oracle pipeline: every estimator answers from the ground truth, the
framer keeps the sample's frame, the refiners pass the garment through."""


def oracle_config(pipeline: Any = None, **stages: Any) -> dict[str, Any]:
    """The config of the oracle pipeline (:data:`ORACLE_CONFIG`) with some stages replaced.

    Args:
        pipeline: ``PipelineSettings`` (or a mapping of its fields); ``None``: the defaults.
        **stages: stage -> its component's config (a config dataclass, a mapping with ``name``,
            or a name), e.g. ``garment_prior=DISPConfig(weights=...)``.

    Returns:
        A config for :meth:`dmap.pipeline.Pipeline.from_config`.

    Raises:
        InputError: a keyword that is no stage.
    """
    from dmap.errors import InputError

    unknown = sorted(set(stages) - set(ORACLE_CONFIG))
    if unknown:
        raise InputError(f"oracle_config: {unknown[0]!r} is no stage; stages: {', '.join(ORACLE_CONFIG)}")
    return {**ORACLE_CONFIG, **stages, "pipeline": pipeline}


def oracle_pipeline(pipeline: Any = None, registry: Any = None, **stages: Any) -> Any:
    """The oracle pipeline (:func:`oracle_config`) built by :meth:`dmap.pipeline.Pipeline.from_config`.

    Args:
        pipeline: ``PipelineSettings`` or a mapping of its fields.
        registry: where the components come from (default: the process-wide registry).
        **stages: stage -> its component's config, replacing the oracle's.

    Returns:
        The ``Pipeline``; run it on ``sample.to_context()`` (the oracles read the ground truth there).
    """
    from dmap.pipeline import Pipeline

    return Pipeline.from_config(oracle_config(pipeline, **stages), registry)


def shipped_sample(registry: Any = None) -> Any:
    """The synthetic sample shipped with dmap (:data:`SHIPPED_EXAMPLE`, a skirt).

    Returns:
        ``dmap.synth.dataset.SyntheticSample``; ``.to_context()`` runs it through a pipeline.
    """
    from dmap.registry import resolve_asset
    from dmap.synth.dataset import load_sample

    return load_sample(resolve_asset(SHIPPED_EXAMPLE, registry))


def true_rest_garment(truth: Any, resolution: int) -> Any:
    """The sample's own rest garment as a ``RestGarment`` (test doubles and baselines only).

    Args:
        truth: a ``SyntheticSample``.
        resolution: ``R`` of the panel mask.

    Returns:
        ``RestGarment(z = zeros(1), M = the true panel mask (2, R, R), G_rest = the simulated rest
        garment)``; no latent code exists for it.
    """
    from dmap.types import RestGarment

    _, mask = truth.uv_map(resolution, rest=True)
    return RestGarment(np.zeros(1, np.float32), np.asarray(mask, bool).copy(), truth.garment_mesh(truth.rest_vertices))
