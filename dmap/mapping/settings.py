"""Inference settings of the image models (no torch import: plugin configs use them)."""

from __future__ import annotations

from dataclasses import dataclass, field

from dmap._settings import nested


@dataclass
class SamplingSettings:
    """How a diffusion image model is sampled (ignored by regression networks).

    Attributes:
        num_steps: DDIM steps.
        eta: DDIM stochasticity.
        seed: seed of the initial noise.
    """

    num_steps: int = 20
    eta: float = 0.0
    seed: int = 0


@dataclass
class NormalFusionSettings:
    """Settings of :func:`fuse_depth_with_normals` (``mapping_model.normal_fusion.*``).

    Attributes:
        enabled: refine the network's garment depths with the normals (the default: on 12 validation
            garments it lowers the whole method's CD on 11 and raises NC on all 12, docs/mapping.md);
            off: the network's D^g as the paper uses it (``experiment=paper`` turns it off).
        screen: weight of the network's depth against the normals' relief, per pixel, at the front
            (smaller: the normals decide over a longer distance, ``1 / sqrt(screen)`` pixels).
        min_nz: pixels whose normal faces the camera less than this (``n_z``) give no slope.
        max_jump: metres; a neighbour pair whose network depth step differs from the normals' by
            more than this is taken as an occlusion boundary and not linked.
        back: fuse the back view too (with the back-normal model's N_B), not only the front.
        back_screen: ``screen`` of the back view (larger: N_B is an estimate, N_F an observation).
    """

    enabled: bool = True
    screen: float = 0.02
    min_nz: float = 0.2
    max_jump: float = 0.03
    back: bool = True
    back_screen: float = 0.1

    def __post_init__(self) -> None:
        if not self.screen > 0 or not self.back_screen > 0 or not 0 < self.min_nz <= 1 or not self.max_jump > 0:
            raise ValueError(f"normal_fusion: screen ({self.screen}), back_screen ({self.back_screen}) and max_jump ({self.max_jump}) must be "
                             f"positive and min_nz ({self.min_nz}) in (0, 1]")


@dataclass
class MappingSettings:
    """Inference settings of the mapping model.

    Attributes:
        body_order: keep the predicted garment depth in front of the body (see the module docstring).
        body_gap: minimum distance (m) of the garment in front of the body where it is enforced.
        sampling: diffusion sampling settings.
        normal_fusion: refine the garment depths with the normal maps (``dmap.mapping.depth_fusion``;
            on by default, off in ``experiment=paper``: the paper's D^g).
        mirror_average: average the network's prediction with that of the scene mirrored left to
            right (``dmap.mapping.predict``; on by default, off in ``experiment=paper``).
    """

    body_order: bool = True
    body_gap: float = 0.0
    sampling: SamplingSettings = field(default_factory=SamplingSettings)
    normal_fusion: NormalFusionSettings = field(default_factory=NormalFusionSettings)
    mirror_average: bool = True

    def __post_init__(self) -> None:
        self.sampling = nested(SamplingSettings, self.sampling)
        self.normal_fusion = nested(NormalFusionSettings, self.normal_fusion)
