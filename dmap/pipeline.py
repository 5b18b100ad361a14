"""The reconstruction pipeline: the stages of the paper's Fig. 2, in order.

    image ─ segmenter ─ framer ─ normal estimator (N_F) ─ body estimator (S, D^b)
          ─ back-normal model (N_B) ─ mapping model (C, D^g)
          ─ back-projection (U~, M~) ─ garment prior DISP (z*, M, G_rest, U^, G)
          ─ body refiner ─ garment refiner ─ result

The pipeline knows only the protocols of :mod:`dmap.interfaces`; the implementations are built
from the registry by name. :meth:`Pipeline.from_config` is the one builder: dmap-reconstruct,
dmap-evaluate, the scripts and ``dmap.testing`` use it. No Hydra here: a config is any mapping of
stage -> component config (a composed Hydra config is one). Each run carries its own
:class:`~dmap.types.RunContext`; the stages keep no per-input state.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping

from dmap.errors import ConfigError, InputError
from dmap.registry import STAGES, ComponentRegistry, check_implementation, default_registry
from dmap.types import ImageInput, Observations, PartialUVMap, Reconstruction, RunContext


DEFAULT_UV_RESOLUTION = 64
"""R of the UV maps when neither the pipeline settings nor the garment prior name one."""


@dataclass
class PipelineSettings:
    """Settings of the core (non-plugin) steps.

    Attributes:
        uv_resolution: R, the resolution of the UV position maps (front and back panels). 0 (the
            default): the garment prior's, when it declares one (a prior with weights declares the
            resolution of its bundle, ``uv_resolution``), else :data:`DEFAULT_UV_RESOLUTION`. A value
            that disagrees with the prior's is refused when the pipeline is built.
        use_back_view: assemble U~ from the back mapping too (the paper's default); ``False`` is
            the front-only ablation.
        uv_cell_rule: how a cell of U~ is valued from its pixels: ``"mean"`` (the mean of its own
            pixels' points, the default) or ``"linear"`` (the local plane through the pixels
            around the cell, read at its centre: the more accurate U~, which pays off with an
            accurate pattern); ``dmap.geometry.backproject``.
        uv_cell_sigma: width (cells) of the ``"linear"`` rule's weights. With ground-truth mapping
            0.25 and 0.35 are within 0.03 cm of each other and better than 0.5 or 1
            (``examples/uv_cell_rule.py``); 0.35 keeps a little more of the neighbours for
            noisier, estimated mappings, which may want more still.
    """

    uv_resolution: int = 0
    use_back_view: bool = True
    uv_cell_rule: str = "mean"
    uv_cell_sigma: float = 0.35

    def __post_init__(self) -> None:
        from dmap.geometry.backproject import CELL_RULES

        if self.uv_resolution != 0 and not 8 <= self.uv_resolution <= 1024:
            raise InputError(f"pipeline.uv_resolution is {self.uv_resolution}; use a value in [8, 1024] "
                             "(or 0: the garment prior's)")
        if self.uv_cell_rule not in CELL_RULES:
            raise InputError(f"pipeline.uv_cell_rule is {self.uv_cell_rule!r}; use one of {', '.join(CELL_RULES)}")
        if not self.uv_cell_sigma > 0:
            raise InputError(f"pipeline.uv_cell_sigma is {self.uv_cell_sigma}; use a positive width in cells")


class Pipeline:
    """Runs one reconstruction from an :class:`~dmap.types.ImageInput` (in a :class:`~dmap.types.RunContext`).

    Args:
        stages: stage name -> implementation (each satisfying its protocol, checked as
            :meth:`dmap.registry.ComponentRegistry.create` checks a plugin).
        settings: core settings.

    Raises:
        InputError: a stage is missing or unknown.
        PluginError: an implementation does not satisfy its stage's protocol.
        ConfigError: ``settings.uv_resolution`` disagrees with the garment prior's.
    """

    def __init__(self, stages: Mapping[str, Any], settings: PipelineSettings | None = None) -> None:
        missing = [s for s in STAGES if s not in stages]
        if missing:
            raise InputError(f"pipeline is missing stages: {', '.join(missing)}")
        for stage, impl in stages.items():
            if stage not in STAGES:
                raise InputError(f"unknown stage {stage!r}; stages: {', '.join(STAGES)}")
            check_implementation(stage, impl, f"{stage} {type(impl).__name__}")
        self.stages = dict(stages)
        self.settings = _with_uv_resolution(settings or PipelineSettings(), self.stages["garment_prior"])

    @classmethod
    def from_config(cls, config: Mapping[str, Any], registry: ComponentRegistry | None = None) -> "Pipeline":
        """Build the pipeline a config describes: the one builder of dmap.

        Args:
            config: a mapping with one node per stage of :data:`dmap.registry.STAGES` (a component's
                config dataclass, a mapping of its settings with its ``name``, or a bare name) and
                optionally ``pipeline`` (:class:`PipelineSettings` or a mapping of its fields);
                other keys are ignored, so a composed ``reconstruct`` or ``evaluate`` config is one.
            registry: where the components come from (default: the process-wide registry).

        Raises:
            InputError: a stage without a node.
            UnknownComponentError, ConfigError, PluginError: as the registry reports them.
        """
        registry = registry or default_registry()
        missing = [s for s in STAGES if s not in config or config[s] is None]
        if missing:
            raise InputError(f"the pipeline config has no {', '.join(missing)}; give each stage a component "
                             "(dmap-plugins lists them)")
        stages = {stage: registry.create(stage, registry.config(stage, config[stage])) for stage in STAGES}
        return cls(stages, _settings(config.get("pipeline")))

    def run(self, run: RunContext | ImageInput, log: Callable[[str], None] | None = None) -> Reconstruction:
        """Reconstruct garment and body from one input.

        Args:
            run: the input in its run context (with a synthetic sample's ground truth, for the
                oracle stages); an ``ImageInput`` alone runs as ``RunContext(inp)``.
            log: optional callback receiving one line per finished stage.

        Returns:
            The reconstruction with all intermediate estimates and per-stage timings.
        """
        ctx = run if isinstance(run, RunContext) else RunContext(run)
        timings: dict[str, float] = {}
        timed = stage_timer(timings, log)
        st = self.stages
        framing, normals, body = self.front_end(ctx, timed)
        framed, seg = framing.input, framing.segmentation
        category = framed.category or seg.category  # Observations.category
        normals = timed("back_normal_model", lambda: st["back_normal_model"].predict(normals, body, category, ctx))
        mapping = timed("mapping_model", lambda: st["mapping_model"].predict(normals, body, category, ctx))
        partial = timed("back_projection", lambda: self.back_project(body.camera or framed.camera, mapping))
        obs = Observations(framing, normals, body, mapping, partial)
        prior = timed("garment_prior", lambda: st["garment_prior"].fit(obs, ctx))
        body_refined = timed("body_refiner", lambda: st["body_refiner"].refine(obs, ctx))
        obs_refined = replace(obs, body=body_refined)
        garment = timed("garment_refiner", lambda: st["garment_refiner"].refine(prior, obs_refined, ctx))
        _check_finite_vertices(garment.posed.mesh.vertices)
        return Reconstruction(obs, prior, garment.posed, garment.rest, body_refined, timings)

    def front_end(self, run: RunContext, timed: Callable[[str, Callable[[], Any]], Any] | None = None) -> tuple:
        """The stages before the back normals: segmenter, framer, normal estimator, body estimator.

        Args:
            run: the input in its run context.
            timed: ``timed(stage name, thunk)`` runs each stage (``run`` passes its timer);
                ``None`` runs them untimed.

        Returns:
            ``(framing, front normals, body estimate)``.
        """
        timed = timed or (lambda name, fn: fn())
        st, inp = self.stages, run.input
        seg = timed("segmenter", lambda: st["segmenter"].segment(inp, run))
        framing = timed("framer", lambda: st["framer"].frame(inp, seg, run))
        framed, seg = framing.input, framing.segmentation
        normals = timed("normal_estimator", lambda: st["normal_estimator"].estimate(framed, seg, run))
        body = timed("body_estimator", lambda: st["body_estimator"].estimate(framed, seg, run))
        return framing, normals, body

    def back_project(self, camera: Any, mapping: Any) -> PartialUVMap:
        """Assemble U~ and M~ from the mapping output (paper Sec. 4.2)."""
        from dmap.geometry.backproject import assemble_partial_uv_map

        if camera is None:
            raise InputError("no camera: the body estimator must provide one for back-projection")
        import numpy as np

        mask_back = mapping.mask_back if self.settings.use_back_view else np.zeros_like(np.asarray(mapping.mask_back))
        positions, mask = assemble_partial_uv_map(
            camera,
            mapping.coords_front,
            mapping.depth_front,
            mapping.mask_front,
            mapping.coords_back,
            mapping.depth_back,
            mask_back,
            self.settings.uv_resolution,
            rule=self.settings.uv_cell_rule,
            sigma_cells=self.settings.uv_cell_sigma,
        )
        return PartialUVMap(positions, mask, ("front", "back") if self.settings.use_back_view else ("front",))


def _settings(node: Any) -> PipelineSettings:
    """``PipelineSettings`` from a settings instance, a mapping of its fields (an OmegaConf node is
    resolved) or ``None`` (the defaults)."""
    if node is None:
        return PipelineSettings()
    if isinstance(node, PipelineSettings):
        return node
    if type(node).__module__.startswith("omegaconf"):
        from omegaconf import OmegaConf

        node = OmegaConf.to_container(node, resolve=True)
    return PipelineSettings(**dict(node))


def _with_uv_resolution(settings: PipelineSettings, prior: Any) -> PipelineSettings:
    """``settings`` with the UV resolution the garment prior declares (``prior.uv_resolution``).

    Raises:
        ConfigError: ``settings.uv_resolution`` is set and differs from the prior's.
    """
    declared = getattr(prior, "uv_resolution", None)
    if declared is None:
        return settings if settings.uv_resolution else replace(settings, uv_resolution=DEFAULT_UV_RESOLUTION)
    if settings.uv_resolution not in (0, int(declared)):
        raise ConfigError(f"pipeline.uv_resolution={settings.uv_resolution} but the garment prior's weights are "
                          f"for R={int(declared)}; leave pipeline.uv_resolution unset or set it to {int(declared)}")
    return replace(settings, uv_resolution=int(declared))


def _check_finite_vertices(vertices: Any) -> None:
    import numpy as np

    arr = np.asarray(vertices)
    if arr.size == 0 or not math.isfinite(float(arr.sum())):
        from dmap.errors import NumericalError

        raise NumericalError(
            "the reconstructed garment has NaN or infinite vertices; lower the refiner's learning rate "
            "or disable refinement (experiment=no_refine)"
        )


def stage_timer(timings: dict[str, float], log: Callable[[str], None] | None) -> Callable[[str, Callable[[], Any]], Any]:
    """``timed(name, fn)``: runs ``fn``, records its seconds in ``timings[name]`` and logs a line."""

    def timed(name: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        out = fn()
        timings[name] = time.perf_counter() - t0
        if log is not None:
            log(f"{name}: {timings[name]:.2f} s")
        return out

    return timed
