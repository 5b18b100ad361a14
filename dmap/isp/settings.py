"""Settings of the Eq. (z) latent fit (``dmap.isp.fit``), importable without torch.

The ``disp`` plugin config nests them (``garment_prior.latent_fit``); the measurements behind the
defaults are in the docstring of :mod:`dmap.isp.fit`.
"""

from __future__ import annotations

from dataclasses import dataclass

from dmap._settings import Choice, as_choice, check_range

__all__ = ["LatentInit", "LatentFitConfig"]


class LatentInit(Choice):
    """Start of the latent fit: the category's mean training latent, or the best training latent
    (or mean) by mask IoU with ``M~`` or by the Eq. (z) objective."""

    mean = "mean"
    iou = "iou"
    objective = "objective"


@dataclass
class LatentFitConfig:
    """Settings of the Eq. (z) latent fit.

    Attributes:
        lambda_area: weight of the area term (relative to the hinge, both per cell).
        lambda_z: weight of ``||z||_2``.
        iterations: Adam iterations.
        lr: Adam learning rate.
        init: ``mean``, ``iou`` or ``objective`` (see the module docstring of ``dmap.isp.fit``).
        hinge_margin: ``m``, in SDF units (UV units, a cell is ``2 / R``): the hinge pushes observed
            cell centres to ``s <= -m``, so ``m`` of half a cell lets the panel reach the outer edge of
            its observed cells instead of their centres (0 = the paper's hinge).
    """

    lambda_area: float = 0.005
    lambda_z: float = 1e-3
    iterations: int = 50
    lr: float = 3e-2
    init: LatentInit = LatentInit.mean
    hinge_margin: float = 0.0

    def __post_init__(self) -> None:
        self.init = as_choice(LatentInit, self.init, "latent_fit.init")
        check_range("latent_fit.iterations", self.iterations, 0)
        for key in ("lambda_area", "lambda_z", "lr", "hinge_margin"):
            check_range(f"latent_fit.{key}", getattr(self, key), 0.0)
