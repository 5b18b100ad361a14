"""Cloth material parameters (the SNUG material).

The defaults are the fabric used by SNUG (Santesteban et al. 2022) and by the authors' refinement code:
a 4.7e-4 m thick fabric of bulk density 426 kg/m^3 (area density 0.2002 kg/m^2), Young's modulus
7e4 Pa and Poisson ratio 0.485. The Lamé parameters are the *plane-stress* ones of a thin sheet,

    mu     = E / (2 (1 + nu))          = 23,569 Pa
    lambda = E nu / (1 - nu^2)          = 44,392 Pa

(the 3D formula ``E nu / ((1 + nu)(1 - 2 nu))`` would give 762,065 Pa, far too stiff for a membrane).
The bending coefficient 3.96e-5 N m is SNUG's: the plate rigidity ``E t^3 / (12 (1 - nu^2))``
= 7.92e-7 N m times their bending multiplier 50.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Material", "GRAVITY"]

#: Standard gravity in m/s^2; the world is y up (docs/conventions.md), so gravity points along -y.
GRAVITY: float = 9.81


@dataclass(frozen=True)
class Material:
    """Fabric and contact parameters used by the physics energies.

    Attributes:
        density: bulk density of the fabric in kg/m^3.
        thickness: fabric thickness ``t`` in m.
        young_modulus: Young's modulus ``E`` in Pa.
        poisson_ratio: Poisson ratio ``nu``, in [0, 0.5).
        bending_coefficient: bending stiffness ``k_b`` in N m (J), see
            :func:`dmap.physics.bending_energy`.
        collision_stiffness: ``k`` of the cubic collision penalty in J/m^3. Not a SNUG number: 250
            balances gravity on a ~3k-vertex garment with ~1 mm of the 2 mm margin used up.
        collision_eps: collision margin ``eps`` in m (2 mm).
        gravity: gravitational acceleration ``g`` in m/s^2 (acts along -y).
    """

    density: float = 426.0
    thickness: float = 4.7e-4
    young_modulus: float = 7.0e4
    poisson_ratio: float = 0.485
    bending_coefficient: float = 3.96e-5
    collision_stiffness: float = 250.0
    collision_eps: float = 2.0e-3
    gravity: float = GRAVITY

    def __post_init__(self) -> None:
        for name in ("density", "thickness", "young_modulus"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"Material.{name} must be a positive finite number, got {value!r}")
        for name in ("bending_coefficient", "collision_stiffness", "collision_eps", "gravity"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"Material.{name} must be a non-negative finite number, got {value!r}")
        if not 0.0 <= self.poisson_ratio < 0.5:
            raise ValueError(f"Material.poisson_ratio must lie in [0, 0.5), got {self.poisson_ratio!r}")

    @property
    def area_density(self) -> float:
        """Mass per unit area ``density * thickness`` in kg/m^2 (0.2002 for SNUG)."""
        return self.density * self.thickness

    @property
    def lame_mu(self) -> float:
        """Shear modulus ``mu = E / (2 (1 + nu))`` in Pa (23,569 for SNUG)."""
        return self.young_modulus / (2.0 * (1.0 + self.poisson_ratio))

    @property
    def lame_lambda(self) -> float:
        """Plane-stress Lamé ``lambda = E nu / (1 - nu^2)`` in Pa (44,392 for SNUG)."""
        nu = self.poisson_ratio
        return self.young_modulus * nu / (1.0 - nu * nu)
