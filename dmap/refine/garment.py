"""The garment refinement (paper Sec. 4.3.3): displacement field, then free vertices.

:func:`refine_garment` aligns the prior's posed garment G with the observations by minimising
Eq. (postrefine), ``lambda_m L_mask + lambda_d L_depth + lambda_n L_normal + lambda_u L_uv +
lambda_p L_phys``: the image terms of :class:`dmap.refine.losses.ImageLosses` and the physics terms
of ``dmap.physics`` measured against the flat pattern of G_rest. The first phase optimises the
weights phi of the displacement field ``V + f_phi(V, V_rest)`` (:class:`DisplacementField`), the
second the vertex offsets directly; either may be switched off (the paper's Fig. 8d, 8e). The rest
garment is returned unchanged.

A phase that produces NaN or infinity, or moves a vertex further than ``max_step`` in one
iteration, stops with a one-line :class:`dmap.errors.NumericalError` whose ``last_good`` holds the
garment of the last finite iteration.
"""

from __future__ import annotations

import dataclasses
import time
import warnings
from typing import Any, Callable

import numpy as np
import torch

from dmap._torch import deterministic_algorithms
from dmap.errors import InputError, NumericalError
from dmap.physics import Material, PhysicsLoss, PhysicsWeights, RestState, strain_energy
from dmap.physics.quality import smallest_angles
from dmap.refine.field import DisplacementField
from dmap.refine.losses import ImageLosses
from dmap.refine.settings import GarmentRefinerSettings
from dmap.types import GarmentEstimate, GarmentMeshData, Observations, PosedGarment

__all__ = ["refine_garment", "pattern_rest_state"]

IMAGE_TERMS = ("mask", "coverage", "depth", "normal", "uv", "uv_map")
PHYSICS_TERMS = ("strain", "bending", "gravity", "collision")


def pattern_rest_state(mesh: GarmentMeshData, sliver_angle: float = 0.0, posed: np.ndarray | None = None,
                       trust: float = 0.0, material: Material | None = None) -> tuple[RestState, RestState]:
    """The rest state of a garment's flat pattern, and the one of the strain term.

    Args:
        mesh: the rest garment G_rest (its pattern gives the rest shape: ``panel_uv`` times the
            category's scale, ``dmap.synth.patterns.CATEGORY_SCALE``).
        sliver_angle: degrees; faces whose smallest pattern angle is below it are left out of the
            strain term.
        posed: ``(V, 3)`` the garment the refinement starts from, with ``trust``: a face that it
            stretches or compresses by more than ``trust`` (an edge ``|l / l_rest - 1|``) keeps its
            triangle on ``posed`` as its rest shape in the strain term (the pattern does not
            describe it), unless ``posed`` collapses it (no area, or a smallest angle under
            ``sliver_angle``, at least 1 degree), which leaves it out of the strain term; ``None`` or ``trust <= 0``: every face keeps its pattern triangle.
        trust: see ``posed``.
        material: the fabric (SNUG's by default).

    Returns:
        ``(rest, strain_rest)``: the pattern's rest state (every face), and the strain term's.
    """
    from dmap.synth.patterns import CATEGORY_SCALE

    positions = np.asarray(mesh.panel_uv, np.float64) * CATEGORY_SCALE[mesh.category]
    faces = np.asarray(mesh.faces, np.int64)
    rest = RestState.from_panels(positions, faces, mesh.vertex_of_panel, material, num_vertices=len(mesh.vertices))
    tri = positions[faces]
    keep = torch.as_tensor(smallest_angles(tri) >= sliver_angle)
    rest_inv, face_area = rest.rest_inv.clone(), rest.face_area.clone()
    if posed is not None and trust > 0:
        welded = np.asarray(mesh.mesh_faces, np.int64)
        pattern_length = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)
        corners = np.asarray(posed, np.float64)[welded]
        posed_length = np.linalg.norm(corners[:, [1, 2, 0]] - corners, axis=2)
        untrusted = np.abs(posed_length / np.maximum(pattern_length, 1e-12) - 1.0).max(1) > trust
        # A face that the posed garment collapses (to a sliver: its smallest angle under sliver_angle,
        # or no area) has no usable rest shape of its own: no strain term.
        posed_area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
        collapsed = untrusted & ((posed_area <= 1e-12) | (smallest_angles(corners) < max(sliver_angle, 1.0)))
        keep &= torch.as_tensor(~collapsed)
        untrusted &= ~collapsed
        if untrusted.any():
            with warnings.catch_warnings():  # only its triangles are used, not its edges' bending
                warnings.simplefilter("ignore", UserWarning)
                own = RestState.from_mesh(posed, welded[untrusted], material, rest_angle="flat")
            rest_inv[torch.as_tensor(untrusted)] = own.rest_inv.to(rest_inv)
            face_area[torch.as_tensor(untrusted)] = own.face_area.to(face_area)
    strain_rest = dataclasses.replace(rest, faces=rest.faces[keep], rest_inv=rest_inv[keep], face_area=face_area[keep])
    return rest, strain_rest


class _Objective:
    """Eq. (postrefine) as one callable: image terms plus physics, weighted by the settings."""

    def __init__(self, garment: GarmentEstimate, observations: Observations, settings: GarmentRefinerSettings) -> None:
        mesh = garment.posed.mesh
        self.weights = settings.weights
        self.images = ImageLosses(observations, mesh, settings.visibility_tolerance)
        rest, self.strain_rest = pattern_rest_state(garment.rest.mesh, settings.sliver_angle, mesh.vertices,
                                                      settings.strain_trust)
        self.material = Material()
        w = settings.weights
        body = observations.body
        self.physics = PhysicsLoss(rest, self.material, torch.as_tensor(body.vertices, dtype=torch.float32),
                                   body_faces=torch.as_tensor(body.faces, dtype=torch.int64),
                                   weights=PhysicsWeights(0.0, w.bending, w.gravity, w.collision))

    def __call__(self, x: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        terms = self.images(x)
        physics = self.physics(x)
        terms.update({key: physics[key] for key in ("bending", "gravity", "collision")})
        terms["strain"] = strain_energy(x, self.strain_rest, self.material)
        total = sum(getattr(self.weights, key) * terms[key] for key in IMAGE_TERMS + PHYSICS_TERMS)
        return total, terms


def _posed(garment: GarmentEstimate, vertices: np.ndarray, diagnostics: dict[str, Any]) -> GarmentEstimate:
    mesh = dataclasses.replace(garment.posed.mesh, vertices=np.asarray(vertices, np.float32))
    return GarmentEstimate(garment.rest, PosedGarment(mesh), diagnostics)


def _run_phase(name: str, key: str, parameters: list[torch.Tensor], positions: Callable[[], torch.Tensor],
               iterations: int, lr: float, objective: _Objective, settings: GarmentRefinerSettings,
               garment: GarmentEstimate, diagnostics: dict[str, Any]) -> np.ndarray:
    """Adam on ``parameters`` for ``iterations`` steps; returns the final vertices."""
    from tqdm.auto import tqdm

    optimiser = torch.optim.Adam(parameters, lr=lr)
    with torch.no_grad():
        good = positions().detach().numpy().copy()
    history = []
    bar = tqdm(range(iterations), desc=f"garment refiner: {name}", disable=not settings.progress, leave=False)
    for it in bar:
        if it % settings.visibility_every == 0:
            objective.images.update(good)
        optimiser.zero_grad()
        x = positions()
        total, terms = objective(x)
        value = float(total.detach())
        jump = float(np.abs(x.detach().numpy() - good).max())
        if not np.isfinite(value) or not torch.isfinite(x).all() or jump > settings.max_step:
            bad = next((k for k, t in terms.items() if not torch.isfinite(t).all()), None)
            what = f"{bad} is {float(terms[bad].detach())}" if bad else \
                f"a vertex jumped {jump:.3g} m" if np.isfinite(jump) else "the vertices are not finite"
            error = NumericalError(f"garment_refiner: the {name} phase diverged at iteration {it} ({what}); "
                                   f"lower garment_refiner.{key}.lr (now {lr:g})")
            error.last_good = _posed(garment, good, diagnostics)  # type: ignore[attr-defined]
            raise error
        good = x.detach().numpy().copy()
        total.backward()
        optimiser.step()
        history.append(value)
        if it % settings.visibility_every == 0:
            bar.set_postfix(loss=f"{value:.4g}")
    with torch.no_grad():
        x = positions()
        final = x.numpy().copy()
        total, terms = objective(x)
    if not np.isfinite(final).all() or not torch.isfinite(total):
        error = NumericalError(f"garment_refiner: the {name} phase diverged at its last step; "
                               f"lower garment_refiner.{key}.lr (now {lr:g})")
        error.last_good = _posed(garment, good, diagnostics)  # type: ignore[attr-defined]
        raise error
    diagnostics["losses"][name] = {k: float(t) for k, t in terms.items()} | {"total": float(total)}
    diagnostics["history"][name] = history
    return final


def refine_garment(garment: GarmentEstimate, observations: Observations,
                   settings: GarmentRefinerSettings | None = None) -> GarmentEstimate:
    """Align the posed garment with the observations (paper Sec. 4.3.3).

    Args:
        garment: the prior's garment: G (``posed``) and G_rest (``rest``, same topology).
        observations: what the garment is aligned with (masks, D^g, N, C, U~ and M~ of the views in
            ``partial_uv.views``, the body, the camera).
        settings: the refinement's settings (defaults: :class:`GarmentRefinerSettings`).

    Returns:
        The refined garment: ``posed`` with the new vertices (no UV map: they left it), ``rest``
        unchanged, ``diagnostics`` with ``timings`` (seconds per phase), ``losses`` (the terms
        before and after each phase), ``history`` (the objective per iteration) and ``visibility``
        (points seen and garment pixels uncovered per view, at the end).

    Raises:
        InputError: G and G_rest differ in their vertex count, or there is no camera.
        NumericalError: a phase diverged (``error.last_good`` holds the last finite garment).
    """
    with deterministic_algorithms():  # two runs give the same garment, whatever the thread count
        return _refine_garment(garment, observations, settings or GarmentRefinerSettings())


def _refine_garment(garment: GarmentEstimate, observations: Observations,
                    settings: GarmentRefinerSettings) -> GarmentEstimate:
    posed = garment.posed.mesh
    if len(posed.vertices) != len(garment.rest.mesh.vertices):
        raise InputError(f"garment_refiner: G has {len(posed.vertices)} vertices but G_rest has "
                         f"{len(garment.rest.mesh.vertices)}; the refiner needs both garments in one topology")
    start = time.perf_counter()
    objective = _Objective(garment, observations, settings)
    v0 = torch.as_tensor(np.asarray(posed.vertices), dtype=torch.float32)
    diagnostics: dict[str, Any] = {"timings": {"setup": time.perf_counter() - start}, "losses": {}, "history": {}}
    with torch.no_grad():
        total, terms = objective(v0)
    diagnostics["losses"]["start"] = {k: float(t) for k, t in terms.items()} | {"total": float(total)}
    x = v0
    if settings.ndf.enabled and settings.ndf.iterations > 0:
        begin = time.perf_counter()
        cfg = settings.ndf
        rest = torch.as_tensor(np.asarray(garment.rest.mesh.vertices), dtype=torch.float32)
        field = DisplacementField(v0, rest, cfg.hidden, cfg.layers, cfg.frequencies, cfg.scale, settings.seed)
        x = torch.as_tensor(_run_phase("displacement field", "ndf", list(field.parameters()), lambda: v0 + field(),
                                       cfg.iterations, cfg.lr, objective, settings, garment, diagnostics))
        diagnostics["timings"]["ndf"] = time.perf_counter() - begin
    if settings.vertices.enabled and settings.vertices.iterations > 0:
        begin = time.perf_counter()
        base = x.detach().clone()
        offset = torch.zeros_like(base, requires_grad=True)
        x = torch.as_tensor(_run_phase("vertices", "vertices", [offset], lambda: base + offset,
                                       settings.vertices.iterations, settings.vertices.lr, objective, settings,
                                       _posed(garment, base.numpy(), diagnostics), diagnostics))
        diagnostics["timings"]["vertices"] = time.perf_counter() - begin
    diagnostics["visibility"] = objective.images.update(x.numpy().astype(np.float32))
    diagnostics["timings"]["total"] = time.perf_counter() - start
    return _posed(garment, x.numpy(), diagnostics)
