"""Helpers for tests, baselines and plugin authors that work on synthetic samples with ground truth."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["true_rest_garment"]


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
