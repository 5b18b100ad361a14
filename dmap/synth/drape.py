"""Drape a sewn garment on a posed anny body with newton's VBD cloth solver (warp CPU device).

The recipe (``DESIGN.md`` section 6, measured on these machines):

1. **Wrapped start** (:func:`dmap.synth.wrap.wrap_garment`, settings :attr:`DrapeSettings.wrap`):
   the garment starts wrapped around the rest body, seams closed, not as flat panels.
2. **Rest shape from the 2D panels**: triangle rest poses and areas (hence masses) and bending rest
   lengths come from the flat panels, rest bending angles are 0.
3. **SNUG material**: 426 kg/m^3 x 4.7e-4 m, E = 7e4, Poisson 0.485 (Lame mu 23,569, lambda
   44,392 as the membrane's stiffness per unit area), bending 3.96e-5 turned into newton's
   per-edge dihedral stiffness.
4. **Contact**: particle radius 4 mm, body margin 5 mm, ke 1e5, kd 1e-2, friction 0.5, gap 1 cm.
   Skirts and trousers keep their waistband up with a clamp (y >= y0 - 1 cm, vy >= 0) after each
   substep, not a pin.
5. Settle ``settle_frames`` at 60 fps on the rest body, then follow the motion frame by frame up to
   ``frame_index``: the collider's points are interpolated per substep and its BVH refitted.

newton and warp are imported inside :func:`drape` (they start warp), so importing this module is
cheap. warp CPU kernels are single threaded: run one drape per core (one process each).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from dmap._checks import check_array
from dmap.body import Body, BodyModel, BodyShape
from dmap.errors import InputError
from dmap.synth.wrap import WrapSettings, push_out, wrap_garment

__all__ = ["DrapeSettings", "DrapeResult", "drape", "quality"]


@dataclass(frozen=True)
class DrapeSettings:
    """Simulation settings (defaults: the measured recipe of ``DESIGN.md`` section 6).

    Attributes:
        fps: frames per second of the motion.
        substeps: solver steps per frame.
        iterations: VBD iterations per step.
        settle_frames: frames simulated on the rest body before the motion starts.
        density: fabric density (kg/m^3).
        thickness: fabric thickness (m); density * thickness is the area density.
        youngs_modulus: E of the membrane (used with ``poisson`` for the Lame parameters).
        poisson: Poisson ratio.
        bending: bending coefficient (SNUG units, N m).
        bending_scale: multiplier of the bending stiffness (stiffer bending damps wrinkles).
        damping: membrane damping (newton ``tri_kd``) and bending damping.
        particle_radius: cloth particle radius (m).
        contact_margin: body collision margin (m).
        contact_ke: contact stiffness.
        contact_kd: contact damping.
        friction: contact friction coefficient.
        contact_gap: soft contact detection gap (m).
        waist_drop: how far (m) the waistband may slide below its start (skirts, trousers).
        wrap: how the garment is placed around the rest body before the simulation starts.
        collider: ``"same"`` uses the given body model as the collider, ``"low"`` the 1,229-vertex
            anny (the cloth solve dominates the cost either way).
    """

    fps: int = 60
    substeps: int = 8
    iterations: int = 6
    settle_frames: int = 35
    density: float = 426.0
    thickness: float = 4.7e-4
    youngs_modulus: float = 7.0e4
    poisson: float = 0.485
    bending: float = 3.96e-5
    bending_scale: float = 1.0
    damping: float = 1.0e-6
    particle_radius: float = 0.004
    contact_margin: float = 0.005
    contact_ke: float = 1.0e5
    contact_kd: float = 1.0e-2
    friction: float = 0.5
    contact_gap: float = 0.01
    waist_drop: float = 0.01
    wrap: WrapSettings = field(default_factory=WrapSettings)
    collider: str = "same"

    @property
    def lame(self) -> tuple[float, float]:
        """``(mu, lambda)`` of the plane-stress membrane."""
        e, nu = self.youngs_modulus, self.poisson
        return e / (2.0 * (1.0 + nu)), e * nu / (1.0 - nu * nu)

    @property
    def area_density(self) -> float:
        """kg/m^2 of the fabric (0.2002 for SNUG)."""
        return self.density * self.thickness


@dataclass(frozen=True)
class DrapeResult:
    """A draped garment and how the simulation went.

    Attributes:
        vertices: ``(V, 3)`` float32 mesh vertices (world frame) at ``frame_index``.
        frame_index: the motion frame the garment is draped at.
        frames_simulated: settle frames + motion frames actually simulated.
        seconds: wall time of the whole drape (setup, wrap and simulation).
        body: the posed :class:`~dmap.synth.body.Body` at ``frame_index`` (the model passed in).
        stats: quality numbers (see :func:`quality`) plus ``seconds_per_frame``,
            ``seconds_setup`` and ``waist_drop_m`` (skirts and trousers).
        initial_vertices: ``(V, 3)`` float32 wrapped start positions.
        rest_vertices: ``(V, 3)`` float32 garment settled on the rest body, before the motion
            starts (the rest garment that ISP's atlas learns).
    """

    vertices: np.ndarray
    frame_index: int
    frames_simulated: int
    seconds: float
    body: Body
    stats: Mapping[str, float] = field(default_factory=dict)
    initial_vertices: np.ndarray | None = None
    rest_vertices: np.ndarray | None = None

    def __post_init__(self) -> None:
        check_array("DrapeResult", "vertices", self.vertices, ("V", 3), "float")


# --------------------------------------------------------------------------------------------------
# Quality
# --------------------------------------------------------------------------------------------------


def quality(vertices: np.ndarray, garment: Any, body: Body) -> dict[str, float]:
    """Penetration and stretch of a draped garment.

    Args:
        vertices: ``(V, 3)`` garment mesh vertices.
        garment: its GarmentMesh (rest edge lengths from the panels).
        body: the body it is draped on.

    Returns:
        ``inside_fraction`` (garment vertices inside the body, trimesh ``contains`` with embree),
        ``stretch_max`` and ``stretch_mean`` (edge length / rest length - 1; positive is stretch),
        ``compress_max`` (largest relative shortening).
    """
    mesh = body.trimesh()
    inside = mesh.ray.contains_points(np.asarray(vertices, dtype=np.float64))
    edges, rest = _rest_edges(garment)
    length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    strain = length / np.maximum(rest, 1e-9) - 1.0
    return {
        "inside_fraction": float(inside.mean()),
        "stretch_max": float(strain.max()),
        "stretch_mean": float(np.abs(strain).mean()),
        "compress_max": float(-strain.min()),
    }


def _rest_edges(garment: Any) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(garment, "rest_edge_lengths"):
        return garment.rest_edge_lengths()
    p = np.asarray(garment.panel_positions_m, dtype=np.float64)
    faces = np.asarray(garment.faces)
    vop = np.asarray(garment.vertex_of_panel)
    pe = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    length = np.linalg.norm(p[pe[:, 0]] - p[pe[:, 1]], axis=1)
    me = np.sort(vop[pe], axis=1)
    edges, inv = np.unique(me, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return edges, np.bincount(inv, weights=length) / np.bincount(inv)


# --------------------------------------------------------------------------------------------------
# Simulation
# --------------------------------------------------------------------------------------------------


def _init_warp() -> Any:
    from dmap._warp import init_warp

    return init_warp()


def drape(garment: Any, body_model: BodyModel, shape: BodyShape, motion: Any, frame_index: int,
          settings: DrapeSettings | None = None, rng: np.random.Generator | None = None) -> DrapeResult:
    """Simulate a garment on a body that follows ``motion`` up to ``frame_index``.

    Args:
        garment: a :class:`dmap.synth.sewing.GarmentMesh`.
        body_model: the body model to drape on (its resolution is the returned body's).
        shape: the body's shape.
        motion: a :class:`dmap.synth.motion.Motion`; its frame 0 is the rest pose the garment is
            wrapped on and settled on.
        frame_index: motion frame to stop at (0 = settled on the rest pose).
        settings: :class:`DrapeSettings` (defaults: the measured recipe).
        rng: optional generator; a tiny (0.1 mm) jitter of the start breaks exact symmetry.

    Returns:
        :class:`DrapeResult` with the garment at ``frame_index`` and quality stats.
    """
    t_start = time.perf_counter()
    settings = settings or DrapeSettings()
    if frame_index < 0:
        raise InputError(f"frame_index must be >= 0, got {frame_index}")
    wp = _init_warp()
    import newton

    collider_model = body_model if settings.collider == "same" else BodyModel(settings.collider)
    rest_body = body_model.forward(shape, motion.pose(0))
    start = wrap_garment(garment, rest_body, settings.wrap).astype(np.float64)
    if rng is not None:
        start = start + rng.normal(0.0, 1e-4, start.shape)
    collider_rest = collider_model.vertices(shape, motion.pose(0)).astype(np.float64)
    if collider_model is not body_model:
        start = push_out(start, collider_model.forward(shape, motion.pose(0)), settings.wrap.clearance_min,
                         settings.wrap.clearance_push)

    faces = np.asarray(garment.mesh_faces, dtype=np.int64)
    panel_faces = np.asarray(garment.faces, dtype=np.int64)
    pos2 = np.asarray(garment.panel_positions_m, dtype=np.float64)
    mu, lam = settings.lame
    edges_rest, lengths_rest = _rest_edges(garment)
    rest_len = {(int(a), int(b)): float(l) for (a, b), l in zip(edges_rest, lengths_rest)}
    areas2 = _panel_areas(pos2, panel_faces)
    mean_edge = float(lengths_rest.mean())
    # discrete-shell bending 3 k |e|^2 / (A1 + A2) (dtheta)^2 ~ newton's 0.5 ke |e| (dtheta)^2
    edge_ke = settings.bending_scale * 6.0 * settings.bending * mean_edge / (2.0 * float(areas2.mean()))

    builder = newton.ModelBuilder(up_axis=newton.Axis.Y, gravity=(0.0, -9.81, 0.0))
    builder.add_cloth_mesh(
        pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=wp.vec3(0.0, 0.0, 0.0),
        vertices=[wp.vec3(*p) for p in start], indices=faces.reshape(-1).tolist(),
        density=settings.area_density, tri_ke=mu, tri_ka=lam, tri_kd=settings.damping,
        edge_ke=edge_ke, edge_kd=settings.damping, particle_radius=settings.particle_radius,
    )
    tri = np.asarray(builder.tri_indices, dtype=np.int64).reshape(-1, 3)
    if tri.shape[0] != faces.shape[0] or not np.array_equal(tri, faces):
        raise InputError("newton dropped degenerate triangles of the wrapped garment")
    # rest shape from the 2D panels
    p0, p1, p2 = pos2[panel_faces[:, 0]], pos2[panel_faces[:, 1]], pos2[panel_faces[:, 2]]
    dm = np.stack([p1 - p0, p2 - p0], axis=2)  # (F, 2, 2) columns
    builder.tri_poses = np.linalg.inv(dm).tolist()
    builder.tri_areas = areas2.tolist()
    mass = np.zeros(start.shape[0])
    for k in range(3):
        np.add.at(mass, faces[:, k], settings.area_density * areas2 / 3.0)
    builder.particle_mass = mass.tolist()
    eidx = np.asarray(builder.edge_indices, dtype=np.int64).reshape(-1, 4)
    builder.edge_rest_angle = [0.0] * eidx.shape[0]
    builder.edge_rest_length = [rest_len.get((min(a, b), max(a, b)), 0.0) for a, b in eidx[:, 2:]]
    builder.color(include_bending=True)

    body_faces = collider_model.faces
    body_mesh = newton.Mesh(collider_rest.astype(np.float32), body_faces.reshape(-1), compute_inertia=False)
    cfg = newton.ModelBuilder.ShapeConfig(margin=settings.contact_margin, mu=settings.friction,
                                          ke=settings.contact_ke, kd=settings.contact_kd)
    builder.add_shape_mesh(body=-1, mesh=body_mesh, cfg=cfg)
    model = builder.finalize(device="cpu")
    model.soft_contact_ke = settings.contact_ke
    model.soft_contact_kd = settings.contact_kd
    model.soft_contact_mu = settings.friction
    # the collider moves: give its broad-phase box room for any pose
    lo = collider_rest.min(0) - 1.0
    hi = collider_rest.max(0) + 1.0
    model.shape_collision_aabb_lower.assign(np.array([lo], dtype=np.float32))
    model.shape_collision_aabb_upper.assign(np.array([hi], dtype=np.float32))
    model.shape_collision_radius.assign(np.array([float(np.linalg.norm(hi - lo))], dtype=np.float32))

    pipeline = newton.CollisionPipeline(model, soft_contact_gap=settings.contact_gap)
    solver = newton.solvers.SolverVBD(model, iterations=settings.iterations, collision_pipeline=pipeline)
    state0, state1 = model.state(), model.state()
    control = model.control()
    wmesh = body_mesh.mesh

    waist = np.zeros(0, dtype=np.int64)
    if garment.category in ("skirt", "trousers"):
        waist = _boundary_mesh_vertices(garment, "waist")
    y0 = start[waist, 1].astype(np.float32) - settings.waist_drop

    dt = 1.0 / settings.fps / settings.substeps
    t_setup = time.perf_counter() - t_start
    t_sim = time.perf_counter()
    prev = collider_rest
    total_frames = settings.settle_frames + frame_index
    rest_vertices = start.astype(np.float32)
    for frame in range(total_frames):
        motion_frame = max(0, frame - settings.settle_frames + 1)
        target = prev if frame < settings.settle_frames else collider_model.vertices(
            shape, motion.pose(motion_frame)).astype(np.float64)
        velocity = ((target - prev) * settings.fps).astype(np.float32)
        for sub in range(settings.substeps):
            if frame >= settings.settle_frames:
                w = (sub + 1) / settings.substeps
                wmesh.points.assign((prev + w * (target - prev)).astype(np.float32))
                wmesh.velocities.assign(velocity)
                wmesh.refit()
            state0.clear_forces()
            solver.step(state0, state1, control, None, dt)
            state0, state1 = state1, state0
            if waist.size:
                q = state0.particle_q.numpy()
                qd = state0.particle_qd.numpy()
                q[waist, 1] = np.maximum(q[waist, 1], y0)
                qd[waist, 1] = np.maximum(qd[waist, 1], 0.0)
                state0.particle_q.assign(q)
                state0.particle_qd.assign(qd)
        prev = target
        if frame == settings.settle_frames - 1:
            rest_vertices = state0.particle_q.numpy().astype(np.float32)
    t_sim = time.perf_counter() - t_sim

    vertices = state0.particle_q.numpy().astype(np.float32)
    if not np.isfinite(vertices).all():
        raise InputError("the cloth simulation diverged (non-finite positions)")
    final_body = body_model.forward(shape, motion.pose(frame_index))
    stats = dict(quality(vertices, garment, final_body))
    stats["seconds_setup"] = t_setup
    stats["seconds_per_frame"] = t_sim / max(total_frames, 1)
    if waist.size:
        stats["waist_drop_m"] = float((start[waist, 1] - vertices[waist, 1]).mean())
    return DrapeResult(vertices=vertices, frame_index=frame_index, frames_simulated=total_frames,
                       seconds=time.perf_counter() - t_start, body=final_body, stats=stats,
                       initial_vertices=start.astype(np.float32), rest_vertices=rest_vertices)


def _panel_areas(pos2: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = pos2[faces[:, 0]], pos2[faces[:, 1]], pos2[faces[:, 2]]
    return 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def _boundary_mesh_vertices(garment: Any, label: str) -> np.ndarray:
    if hasattr(garment, "boundary_vertices"):
        return garment.boundary_vertices(label)
    keys = [k for k in garment.panel_boundary_labels if k.split("/", 1)[1] == label
            or k.split("/", 1)[1].startswith(label + "_")]
    if not keys:
        return np.zeros(0, dtype=np.int64)
    vop = np.asarray(garment.vertex_of_panel)
    return np.unique(vop[np.concatenate([garment.panel_boundary_labels[k] for k in keys])])
