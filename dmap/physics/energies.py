"""Differentiable cloth energies for the physics regulariser ``L_phys`` (paper Eq. 10).

``L_phys = L_strain + L_bend + L_gravity + L_collision`` measured against the rest-state garment,
following SNUG (Santesteban et al. 2022) and ArcSim (Narain et al. 2012). Every energy takes the
garment's current welded vertex positions ``x (V, 3)`` (metres, y up) and returns a 0-dim tensor in
joules, differentiable with respect to ``x`` in float32 or float64. One garment at a time.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from dmap.physics.material import Material
from dmap.physics.rest import RestState

__all__ = [
    "face_normals",
    "vertex_normals",
    "deformation_gradient",
    "green_strain",
    "dihedral_angles",
    "strain_energy",
    "bending_energy",
    "gravity_energy",
    "nearest_body_points",
    "collision_energy",
    "inertia_energy",
]

_DEFAULT = Material()


def _check_positions(x: torch.Tensor, rest: RestState | None = None, name: str = "x") -> None:
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must have shape (V, 3), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a float tensor, got {x.dtype}")
    if rest is not None and x.shape[0] != rest.num_vertices:
        raise ValueError(f"{name} has {x.shape[0]} vertices but the rest state has {rest.num_vertices}")


def _like(t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return t if (t.dtype == x.dtype and t.device == x.device) else t.to(device=x.device, dtype=x.dtype)


def face_normals(x: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Unit face normals ``(x1 - x0) x (x2 - x0) / |.|``.

    Args:
        x: ``(V, 3)`` vertex positions.
        faces: ``(F, 3)`` int64 faces.

    Returns:
        ``(F, 3)`` unit normals (counter-clockwise faces: outward).
    """
    tri = x[faces]
    n = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
    return n / n.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny ** 0.5)


def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted unit vertex normals (for the body in :func:`collision_energy`).

    Args:
        vertices: ``(V, 3)`` positions.
        faces: ``(F, 3)`` int64 faces, counter-clockwise seen from outside.

    Returns:
        ``(V, 3)`` unit outward normals (zero for vertices in no face).
    """
    _check_positions(vertices, name="vertices")
    tri = vertices[faces]
    area_normal = torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1)
    acc = torch.zeros_like(vertices).index_add_(0, faces.reshape(-1), area_normal.repeat_interleave(3, dim=0))
    return acc / acc.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(vertices.dtype).tiny ** 0.5)


def deformation_gradient(x: torch.Tensor, rest: RestState) -> torch.Tensor:
    """Per-face deformation gradient ``F = D_s D_m^-1`` from the rest 2D frame to 3D.

    Args:
        x: ``(V, 3)`` current positions.
        rest: the rest state (gives ``D_m^-1``, ``(F, 2, 2)``).

    Returns:
        ``(F, 3, 2)`` deformation gradients; ``D_s = [x1 - x0, x2 - x0]`` as columns.
    """
    _check_positions(x, rest)
    tri = x[rest.faces]
    ds = torch.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], dim=-1)  # (F, 3, 2)
    return ds @ _like(rest.rest_inv, x)


def green_strain(deformation: torch.Tensor) -> torch.Tensor:
    """Green-Lagrange strain ``E = (F^T F - I) / 2``.

    Args:
        deformation: ``(F, 3, 2)`` deformation gradients.

    Returns:
        ``(F, 2, 2)`` symmetric strain tensors.
    """
    if deformation.ndim != 3 or deformation.shape[1:] != (3, 2):
        raise ValueError(f"deformation must have shape (F, 3, 2), got {tuple(deformation.shape)}")
    eye = torch.eye(2, dtype=deformation.dtype, device=deformation.device)
    return 0.5 * (deformation.transpose(1, 2) @ deformation - eye)


def strain_energy(x: torch.Tensor, rest: RestState, material: Material = _DEFAULT) -> torch.Tensor:
    r"""St. Venant-Kirchhoff membrane energy ``L_strain`` (SNUG's ``stretching_energy``).

    .. math::
        W = \sum_f A_f \, t \, \big(\mu \,\mathrm{tr}(E_f^T E_f) + \tfrac{\lambda}{2}\,\mathrm{tr}(E_f)^2\big)

    with ``E_f`` the Green strain of face ``f`` (:func:`green_strain`), ``A_f`` its rest area, ``t``
    the thickness and ``mu``, ``lambda`` the plane-stress Lamé parameters. This is exactly SNUG's
    ``area * thickness * tr(S^T E)`` with ``S = mu E + lambda/2 tr(E) I``. A uniform in-plane stretch
    by ``s`` gives ``E = e I``, ``e = (s^2 - 1)/2`` and ``W = 2 (mu + lambda) e^2 t A_total``.

    Args:
        x: ``(V, 3)`` current positions in m.
        rest: rest state of the garment.
        material: supplies ``thickness``, ``lame_mu`` and ``lame_lambda``.

    Returns:
        0-dim energy in J.
    """
    strain = green_strain(deformation_gradient(x, rest))
    trace = strain[:, 0, 0] + strain[:, 1, 1]
    frob2 = (strain * strain).sum(dim=(1, 2))
    density = material.lame_mu * frob2 + 0.5 * material.lame_lambda * trace * trace
    return (material.thickness * _like(rest.face_area, x) * density).sum()


def dihedral_angles(x: torch.Tensor, rest: RestState) -> torch.Tensor:
    """Signed dihedral angle at every interior edge.

    ``theta = atan2(e_hat . (n0 x n1), n0 . n1)`` where ``n0``, ``n1`` are the unit normals of
    ``rest.edge_faces[:, 0]`` and ``[:, 1]`` and ``e_hat`` is the unit edge ``x_b - x_a`` for
    ``rest.edges = (a, b)``. ``theta = 0`` for a flat pair, ``theta > 0`` where the surface is convex
    seen from the side its normals point to (the outside of a sphere with outward normals).

    Args:
        x: ``(V, 3)`` current positions.
        rest: rest state (edge topology).

    Returns:
        ``(E,)`` angles in radians in ``(-pi, pi]``.
    """
    _check_positions(x, rest)
    normals = face_normals(x, rest.faces)
    n0 = normals[rest.edge_faces[:, 0]]
    n1 = normals[rest.edge_faces[:, 1]]
    e = x[rest.edges[:, 1]] - x[rest.edges[:, 0]]
    e = e / e.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny ** 0.5)
    sin = (e * torch.linalg.cross(n0, n1, dim=-1)).sum(dim=-1)
    cos = (n0 * n1).sum(dim=-1)
    return torch.atan2(sin, cos)


def bending_energy(
    x: torch.Tensor,
    rest: RestState,
    material: Material = _DEFAULT,
    rest_angle: torch.Tensor | None = None,
    weighting: str = "snug",
) -> torch.Tensor:
    r"""Dihedral-angle bending energy ``L_bend``.

    .. math::
        W = \sum_e \tfrac{k_b}{2}\, w_e\, (\theta_e - \bar\theta_e)^2

    with ``k_b = material.bending_coefficient`` and the per-edge weight

    * ``weighting="snug"`` (default): ``w_e = |e|^2 / (4 (A_1 + A_2))``, SNUG's ``bending_energy``
      (from ArcSim), which SNUG's ``k_b = 3.96e-5`` was calibrated with;
    * ``weighting="discrete_shells"``: ``w_e = 3 |e|^2 / (A_1 + A_2)``, i.e. ``|e| / h_e`` with
      ``h_e = (A_1 + A_2) / (3 |e|)`` (Grinspun et al. 2003), 12 times the SNUG weight.

    ``|e|`` is the *rest* edge length and ``A_1``, ``A_2`` the *rest* areas of the adjacent faces
    (SNUG uses the current edge length; with the rest length the energy is a pure function of the
    angles and cannot be lowered by shrinking edges).

    Args:
        x: ``(V, 3)`` current positions in m.
        rest: rest state of the garment.
        material: supplies ``bending_coefficient``.
        rest_angle: ``(E,)`` rest angles ``theta_bar``; defaults to ``rest.edge_rest_angle``
            (0 for a pattern built by :meth:`RestState.from_panels`).
        weighting: ``"snug"`` or ``"discrete_shells"``.

    Returns:
        0-dim energy in J.
    """
    if weighting not in ("snug", "discrete_shells"):
        raise ValueError(f"weighting must be 'snug' or 'discrete_shells', got {weighting!r}")
    theta = dihedral_angles(x, rest)
    if rest_angle is None:
        rest_angle = rest.edge_rest_angle
    if rest_angle.shape != theta.shape:
        raise ValueError(f"rest_angle must have shape ({theta.shape[0]},), got {tuple(rest_angle.shape)}")
    area = _like(rest.face_area, x)[rest.edge_faces].sum(dim=1)
    length = _like(rest.edge_rest_length, x)
    weight = length * length / area * (0.25 if weighting == "snug" else 3.0)
    delta = theta - _like(rest_angle, x)
    return 0.5 * material.bending_coefficient * (weight * delta * delta).sum()


def gravity_energy(x: torch.Tensor, rest: RestState, material: Material = _DEFAULT) -> torch.Tensor:
    """Gravitational potential ``L_gravity = sum_i m_i g y_i`` (y up, zero at y = 0).

    Args:
        x: ``(V, 3)`` current positions in m.
        rest: gives the lumped masses ``(V,)``.
        material: supplies ``gravity``.

    Returns:
        0-dim energy in J; its gradient is ``(0, m_i g, 0)`` at every vertex.
    """
    _check_positions(x, rest)
    return material.gravity * (_like(rest.vertex_mass, x) * x[:, 1]).sum()


def nearest_body_points(x: torch.Tensor, body_vertices: torch.Tensor, tree: cKDTree | None = None) -> torch.Tensor:
    """Index of the nearest body vertex to every garment vertex (not differentiable).

    Args:
        x: ``(V, 3)`` garment positions (detached for the query).
        body_vertices: ``(B, 3)`` body vertices.
        tree: a ``cKDTree`` over ``body_vertices`` to reuse across calls (built here if ``None``).

    Returns:
        ``(V,)`` int64 indices into ``body_vertices``.
    """
    if tree is None:
        tree = cKDTree(body_vertices.detach().cpu().numpy().astype(np.float64))
    elif tree.n != body_vertices.shape[0]:
        raise ValueError(f"tree holds {tree.n} points but body_vertices has {body_vertices.shape[0]}")
    _, idx = tree.query(x.detach().cpu().numpy().astype(np.float64), k=1)
    return torch.as_tensor(idx, dtype=torch.int64, device=x.device)


def collision_energy(
    x: torch.Tensor,
    body_vertices: torch.Tensor,
    body_normals: torch.Tensor,
    eps: float = _DEFAULT.collision_eps,
    k: float = _DEFAULT.collision_stiffness,
    tree: cKDTree | None = None,
) -> torch.Tensor:
    """Body-garment collision penalty ``L_collision = k sum_i relu(eps - n_b . (x_i - b))^3``.

    ``b`` and ``n_b`` are the nearest body vertex to ``x_i`` and its unit outward normal (SNUG's
    ``collision_penalty``). The nearest vertex is found with a ``cKDTree`` on detached positions; the
    penalty is then differentiable in ``x`` (and in the body, if it requires grad). It is zero once a
    vertex is ``eps`` outside the body's tangent plane and its gradient pushes along ``+n_b``.

    Args:
        x: ``(V, 3)`` garment positions in m.
        body_vertices: ``(B, 3)`` body vertices in m.
        body_normals: ``(B, 3)`` unit outward body vertex normals.
        eps: margin in m.
        k: stiffness in J/m^3.
        tree: optional prebuilt ``cKDTree`` over ``body_vertices``.

    Returns:
        0-dim penalty in J.
    """
    _check_positions(x)
    _check_positions(body_vertices, name="body_vertices")
    if body_normals.shape != body_vertices.shape:
        raise ValueError(
            f"body_normals must have the shape of body_vertices {tuple(body_vertices.shape)}, got "
            f"{tuple(body_normals.shape)}"
        )
    if body_vertices.shape[0] == 0:
        raise ValueError("body_vertices is empty")
    idx = nearest_body_points(x, body_vertices, tree)
    b = _like(body_vertices, x)[idx]
    n = _like(body_normals, x)[idx]
    distance = ((x - b) * n).sum(dim=-1)
    return k * torch.relu(eps - distance).pow(3).sum()


def inertia_energy(
    x: torch.Tensor,
    x_prev: torch.Tensor,
    v_prev: torch.Tensor,
    rest: RestState,
    time_step: float,
) -> torch.Tensor:
    """Inertial term of an implicit step, ``sum_i m_i |x_i - (x_prev_i + dt v_prev_i)|^2 / (2 dt^2)``.

    Args:
        x: ``(V, 3)`` positions at the new step.
        x_prev: ``(V, 3)`` positions at the previous step.
        v_prev: ``(V, 3)`` velocities at the previous step in m/s.
        rest: gives the lumped masses.
        time_step: ``dt`` in s (> 0).

    Returns:
        0-dim energy in J.
    """
    _check_positions(x, rest)
    _check_positions(x_prev, rest, "x_prev")
    _check_positions(v_prev, rest, "v_prev")
    if not time_step > 0:
        raise ValueError(f"time_step must be positive, got {time_step}")
    diff = x - (x_prev + time_step * v_prev)
    return (_like(rest.vertex_mass, x) * (diff * diff).sum(dim=-1)).sum() / (2.0 * time_step**2)
