"""Differentiable cloth physics for garment refinement (paper Sec. 4.3, ``L_phys``).

Functional energies (:mod:`dmap.physics.energies`), the rest state they measure against
(:class:`RestState`), the SNUG material (:class:`Material`), the combined :class:`PhysicsLoss` module
and the :func:`drape_quality` and :func:`mesh_quality` reports.
"""

from dmap.physics.energies import (
    bending_energy,
    collision_energy,
    deformation_gradient,
    dihedral_angles,
    face_normals,
    gravity_energy,
    green_strain,
    inertia_energy,
    nearest_body_points,
    strain_energy,
    vertex_normals,
)
from dmap.physics.loss import PhysicsLoss, PhysicsWeights
from dmap.physics.material import GRAVITY, Material
from dmap.physics.quality import drape_quality, mesh_quality
from dmap.physics.rest import RestState

__all__ = [
    "GRAVITY",
    "Material",
    "PhysicsLoss",
    "PhysicsWeights",
    "RestState",
    "bending_energy",
    "collision_energy",
    "deformation_gradient",
    "dihedral_angles",
    "drape_quality",
    "face_normals",
    "gravity_energy",
    "green_strain",
    "inertia_energy",
    "mesh_quality",
    "nearest_body_points",
    "strain_energy",
    "vertex_normals",
]
