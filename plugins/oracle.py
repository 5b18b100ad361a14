"""Oracle test doubles: every estimator stage answered from a synthetic sample's ground truth.

These are *test doubles*, not estimators. They let the rest of the chain run end to end on
synthetic samples (and give the upper bound of the learned pipeline: "ground-truth mapping").
Each can perturb its answer with Gaussian noise to mimic an imperfect estimator. They read the
sample from the run context (``ctx.ground_truth``) and keep no state between inputs: the noise of
an input is drawn from its own generator, seeded by the stage's seed, the run's seed, the stage and
the input's name, so an input gets the same noise whatever else runs, and in any order. They answer
in the sample's own frame, which the ``identity`` framer keeps. They fail with a clear message on
inputs without ground truth (a photo).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from dmap.errors import InputError
from dmap.hookspecs import hookimpl
from dmap.testing import true_rest_garment


@dataclass
class OracleConfig:
    """Ground-truth answers of a synthetic sample.

    Attributes:
        noise_std: standard deviation of Gaussian noise added to the answer (unit: that of the
            output; normals are renormalised). 0 gives the exact ground truth.
        seed: seed of the noise.
    """

    name: str = "oracle"
    noise_std: float = 0.0
    seed: int = 0


@dataclass
class OraclePriorConfig:
    """Ground-truth rest and posed garment (the prior's upper bound).

    Attributes:
        uv_resolution: resolution R of the UV maps it reports.
    """

    name: str = "oracle"
    uv_resolution: int = 64


def _truth(ctx, stage: str):
    truth = ctx.ground_truth
    if truth is None:
        raise InputError(
            f"the oracle {stage} needs a synthetic sample with ground truth; "
            f"for a photo select a real estimator ({stage}=<name>, see dmap-plugins)"
        )
    return truth


class _Noise:
    """Gaussian noise of one input (a fresh generator per call: no state between inputs)."""

    def __init__(self, std: float, rng: np.random.Generator) -> None:
        self.std, self.rng = std, rng

    def __call__(self, a: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        if self.std <= 0:
            return a.copy()
        out = a + self.rng.normal(0.0, self.std, a.shape).astype(a.dtype)
        if mask is not None:
            out = out * mask
        return out

    def normals(self, n: np.ndarray, mask: np.ndarray) -> np.ndarray:
        if self.std <= 0:
            return n.copy()
        out = self(n)
        out /= np.maximum(np.linalg.norm(out, axis=0, keepdims=True), 1e-8)
        return (out * mask).astype(np.float32)


class _Oracle:
    stage = "stage"

    def __init__(self, cfg: OracleConfig):
        self.noise_std = float(cfg.noise_std)
        self.seed = int(cfg.seed)

    def noise(self, ctx) -> _Noise:
        """The noise of this stage for the input of ``ctx``."""
        key = [self.seed, int(ctx.seed), zlib.crc32(self.stage.encode()), zlib.crc32(ctx.input.name.encode())]
        return _Noise(self.noise_std, np.random.default_rng(key))


class OracleSegmenter(_Oracle):
    stage = "segmenter"

    def segment(self, inp, ctx):
        from dmap.types import Segmentation

        t = _truth(ctx, self.stage)
        return Segmentation(t.renders["garment_mask_front"].copy(), t.category)


class OracleNormalEstimator(_Oracle):
    stage = "normal_estimator"

    def estimate(self, inp, segmentation, ctx):
        from dmap.types import NormalMaps

        t = _truth(ctx, self.stage)
        m = t.renders["garment_mask_front"]
        return NormalMaps(self.noise(ctx).normals(t.renders["normals_front"], m), m.copy())


class OracleBodyEstimator(_Oracle):
    stage = "body_estimator"

    def estimate(self, inp, segmentation, ctx):
        from dmap.types import BodyEstimate

        t = _truth(ctx, self.stage)
        r = t.renders
        mask_f = r["body_parts_front"] > 0
        mask_b = r["body_parts_back"] > 0
        noise = self.noise(ctx)
        return BodyEstimate(
            model="anny",
            params={k: np.asarray(v) for k, v in t.body_params.items()},
            vertices=t.body_vertices.copy(),
            faces=t.body_faces.copy(),
            part_ids=t.body_part_ids.copy(),
            part_seg_front=r["body_parts_front"].copy(),
            part_seg_back=r["body_parts_back"].copy(),
            depth_front=noise(r["body_depth_front"], mask_f),
            depth_back=noise(r["body_depth_back"], mask_b),
            keypoints2d=r.get("keypoints2d"),
            camera=t.camera,
        )


class OracleBackNormalModel(_Oracle):
    stage = "back_normal_model"

    def predict(self, normals, body, category, ctx):
        from dataclasses import replace

        t = _truth(ctx, self.stage)
        m = t.renders["garment_mask_back"]
        return replace(normals, back=self.noise(ctx).normals(t.renders["normals_back"], m), back_mask=m.copy())


class OracleMappingModel(_Oracle):
    stage = "mapping_model"

    def predict(self, normals, body, category, ctx):
        from dmap.types import MappingOutput

        r = _truth(ctx, self.stage).renders
        mf, mb = r["garment_mask_front"], r["garment_mask_back"]
        noise = self.noise(ctx)
        return MappingOutput(
            coords_front=r["coords_front"].copy(),
            coords_back=r["coords_back"].copy(),
            depth_front=noise(r["garment_depth_front"], mf),
            depth_back=noise(r["garment_depth_back"], mb),
            mask_front=mf.copy(),
            mask_back=mb.copy(),
        )


class OracleGarmentPrior:
    stage = "garment_prior"

    def __init__(self, cfg: OraclePriorConfig):
        self.resolution = int(cfg.uv_resolution)

    def fit(self, observations, ctx):
        from dmap.types import GarmentEstimate, PosedGarment

        t = _truth(ctx, self.stage)
        posed_mesh = t.garment_mesh(t.garment_vertices)
        uv_map, uv_mask = t.uv_map(self.resolution)
        return GarmentEstimate(true_rest_garment(t, self.resolution), PosedGarment(posed_mesh, uv_map, uv_mask))


@hookimpl
def dmap_register_components(registry):
    add = registry.add
    add("segmenter", "oracle", OracleSegmenter, OracleConfig, "test double: ground-truth garment mask")
    add("normal_estimator", "oracle", OracleNormalEstimator, OracleConfig, "test double: ground-truth N_F")
    add("body_estimator", "oracle", OracleBodyEstimator, OracleConfig, "test double: ground-truth body and renders")
    add("back_normal_model", "oracle", OracleBackNormalModel, OracleConfig, "test double: ground-truth N_B")
    add("mapping_model", "oracle", OracleMappingModel, OracleConfig, "test double: ground-truth C and D^g")
    add("garment_prior", "oracle", OracleGarmentPrior, OraclePriorConfig,
        "test double: ground-truth rest and posed garment")
