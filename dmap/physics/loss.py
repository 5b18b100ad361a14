"""``L_phys`` as a module: the weighted sum of the cloth energies (paper Eq. 10)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from dmap.physics.energies import (
    bending_energy,
    collision_energy,
    gravity_energy,
    strain_energy,
    vertex_normals,
)
from dmap.physics.material import Material
from dmap.physics.rest import RestState

__all__ = ["PhysicsWeights", "PhysicsLoss"]


@dataclass(frozen=True)
class PhysicsWeights:
    """Weights of the terms of ``L_phys``; the paper sums them unweighted (all 1)."""

    strain: float = 1.0
    bending: float = 1.0
    gravity: float = 1.0
    collision: float = 1.0


class PhysicsLoss(nn.Module):
    """Physics regulariser ``L_phys = w_s L_strain + w_b L_bend + w_g L_gravity + w_c L_collision``.

    The body is fixed between calls (its ``cKDTree`` is built once by :meth:`set_body`); without a
    body the collision term is 0.

    Args:
        rest: rest state of the garment (from the recovered rest-state garment ``G_bar``).
        material: fabric and contact parameters (SNUG default).
        body_vertices: optional ``(B, 3)`` body vertices in m.
        body_normals: optional ``(B, 3)`` unit outward body normals; computed from ``body_faces`` if
            omitted.
        body_faces: optional ``(G, 3)`` body faces, used only to compute normals.
        weights: term weights.
        bending_weighting: ``"snug"`` or ``"discrete_shells"`` (see :func:`bending_energy`).

    Example:
        >>> loss = PhysicsLoss(rest, body_vertices=body_v, body_faces=body_f)
        >>> terms = loss(x)          # dict of 0-dim tensors
        >>> terms["total"].backward()
    """

    def __init__(
        self,
        rest: RestState,
        material: Material | None = None,
        body_vertices: torch.Tensor | None = None,
        body_normals: torch.Tensor | None = None,
        body_faces: torch.Tensor | None = None,
        weights: PhysicsWeights | None = None,
        bending_weighting: str = "snug",
    ) -> None:
        super().__init__()
        self.rest = rest
        self.material = material or Material()
        self.weights = weights or PhysicsWeights()
        self.bending_weighting = bending_weighting
        self._body_vertices: torch.Tensor | None = None
        self._body_normals: torch.Tensor | None = None
        self._tree: cKDTree | None = None
        if body_vertices is not None:
            self.set_body(body_vertices, body_normals, body_faces)

    def set_body(
        self,
        body_vertices: torch.Tensor,
        body_normals: torch.Tensor | None = None,
        body_faces: torch.Tensor | None = None,
    ) -> None:
        """Set (or replace) the collider body.

        Args:
            body_vertices: ``(B, 3)`` body vertices in m.
            body_normals: ``(B, 3)`` unit outward normals, or ``None`` to compute them from ``body_faces``.
            body_faces: ``(G, 3)`` body faces (needed when ``body_normals`` is ``None``).
        """
        body_vertices = torch.as_tensor(body_vertices)
        if body_vertices.ndim != 2 or body_vertices.shape[1] != 3 or body_vertices.shape[0] == 0:
            raise ValueError(f"body_vertices must have shape (B, 3) with B > 0, got {tuple(body_vertices.shape)}")
        if body_normals is None:
            if body_faces is None:
                raise ValueError("give body_normals or body_faces")
            body_normals = vertex_normals(body_vertices.detach(), torch.as_tensor(body_faces, dtype=torch.int64))
        body_normals = torch.as_tensor(body_normals)
        if body_normals.shape != body_vertices.shape:
            raise ValueError(
                f"body_normals must have shape {tuple(body_vertices.shape)}, got {tuple(body_normals.shape)}"
            )
        self._body_vertices = body_vertices
        self._body_normals = body_normals
        self._tree = cKDTree(body_vertices.detach().cpu().numpy().astype(np.float64))

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """Evaluate every term.

        Args:
            x: ``(V, 3)`` current garment vertex positions in m.

        Returns:
            ``{"strain", "bending", "gravity", "collision", "total"}``: unweighted energies in J and
            the weighted ``total``, all 0-dim tensors.
        """
        m = self.material
        terms = {
            "strain": strain_energy(x, self.rest, m),
            "bending": bending_energy(x, self.rest, m, weighting=self.bending_weighting),
            "gravity": gravity_energy(x, self.rest, m),
        }
        if self._body_vertices is None:
            terms["collision"] = x.new_zeros(())
        else:
            terms["collision"] = collision_energy(
                x, self._body_vertices, self._body_normals, m.collision_eps, m.collision_stiffness, self._tree
            )
        w = self.weights
        terms["total"] = (
            w.strain * terms["strain"]
            + w.bending * terms["bending"]
            + w.gravity * terms["gravity"]
            + w.collision * terms["collision"]
        )
        return terms
