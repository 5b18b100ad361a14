"""Drape a sewn garment on a posed anny body with newton's VBD cloth solver (warp CPU device).

The recipe (``DESIGN.md`` section 6, measured on these machines):

1. **Wrapped start** (:func:`wrap_garment`): instead of flat panels, every panel vertex starts on an
   ellipse fitted around the body slice at its height (per 2 cm; enclosing the slice grown by
   1.2 cm, or larger until its perimeter equals the garment's girth there), at its fraction of the
   panel's half-width along the front or back half of that ellipse, so side seams start closed.
   Trouser legs wrap each leg below the crotch; shirts roll the top over the shoulder seam (a
   quarter circle whose radius is the wrap's median depth at the seam, 4.8-8.9 cm, so the roll
   is not stretched) and wrap sleeves as cylinders about the shoulder-elbow axis, starting at the
   torso wrap's armpit (fabric beyond the armpit but below the under-arm seam line, i.e. a hem
   wider than the chest, is torso). Vertices closer than 6 mm to the body are pushed out to 8 mm.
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

import math
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from dmap._checks import check_array
from dmap.errors import InputError
from dmap.synth.body import PART_NAMES, Body, BodyModel, BodyShape, cache_dirs

__all__ = ["DrapeSettings", "DrapeResult", "drape", "wrap_garment", "wrap_panels", "quality"]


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
        clearance_min: vertices of the wrapped start closer than this to the body (m) ...
        clearance_push: ... are pushed out to this distance (m).
        wrap_ease: minimum growth (m) of a body slice's enclosing ellipse.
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
    clearance_min: float = 0.006
    clearance_push: float = 0.008
    wrap_ease: float = 0.012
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
# Wrapped initialisation
# --------------------------------------------------------------------------------------------------


def _part_mask(part_ids: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    return np.isin(part_ids, [PART_NAMES.index(n) + 1 for n in names])


def _ellipse_perimeter(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Ramanujan's approximation of the perimeter of ellipses with semi-axes a, b."""
    h = ((a - b) / (a + b)) ** 2
    return np.pi * (a + b) * (1.0 + 3.0 * h / (10.0 + np.sqrt(4.0 - 3.0 * h)))


def _half_arc_angles(a: float, b: float, fractions: np.ndarray, sign: float) -> np.ndarray:
    """Angles theta in [0, pi] (times ``sign``) at arc-length fractions of the half ellipse
    ``(a cos t, b sin t)``, t from 0 to pi."""
    t = np.linspace(0.0, np.pi, 129)
    ds = np.hypot(a * np.sin(t), b * np.cos(t))
    s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(t))])
    return sign * np.interp(np.clip(fractions, 0.0, 1.0) * s[-1], s, t)


class _Rows:
    """Per-height ellipses enclosing body slices (rows of ``step`` metres)."""

    def __init__(self, points: np.ndarray, lo: float, hi: float, step: float, ease: float) -> None:
        self.centres = np.arange(lo, hi + step, step)
        params = []
        for h in self.centres:
            sel = points[np.abs(points[:, 1] - h) < 0.5 * step + 0.005]
            if sel.shape[0] < 4:
                params.append(None)
                continue
            x, z = sel[:, 0], sel[:, 2]
            cx, cz = 0.5 * (x.min() + x.max()), 0.5 * (z.min() + z.max())
            a, b = 0.5 * (x.max() - x.min()) + ease, 0.5 * (z.max() - z.min()) + ease
            s = np.sqrt(((x - cx) / a) ** 2 + ((z - cz) / b) ** 2).max()
            s = max(s, 1.0)
            # grow so the slice is at least `ease` inside the ellipse everywhere
            params.append((cx, cz, a * s + ease * (s > 1.0), b * s + ease * (s > 1.0)))
        valid = [i for i, p in enumerate(params) if p is not None]
        if not valid:
            raise InputError("the body has no vertices at the garment's heights")
        arr = np.array([params[i] for i in valid])
        # slices change abruptly (crotch, armpits): a running max of the semi-axes over +-2 rows
        # keeps every slice enclosed, then a 3-row mean smooths the centres and axes
        n = arr.shape[0]
        grown = arr.copy()
        for k in range(n):
            window = arr[max(0, k - 2): k + 3]
            grown[k, 2:] = window[:, 2:].max(axis=0)
        kernel = np.array([0.25, 0.5, 0.25])
        for c in range(4):
            padded = np.pad(grown[:, c], 1, mode="edge")
            smooth = np.convolve(padded, kernel, mode="valid")
            grown[:, c] = np.maximum(smooth, grown[:, c]) if c >= 2 else smooth
        self.valid_centres = self.centres[valid]
        self.table = grown  # (R, 4): cx, cz, a, b

    def at(self, heights: np.ndarray) -> np.ndarray:
        """``(N, 4)`` interpolated (cx, cz, a, b) at ``heights``."""
        return np.stack([np.interp(heights, self.valid_centres, self.table[:, k]) for k in range(4)], axis=1)


def _row_extents(x: np.ndarray, h: np.ndarray, mask: np.ndarray, centres: np.ndarray,
                 step: float) -> tuple[np.ndarray, np.ndarray]:
    """Min and max of ``x[mask]`` per height row, interpolated to every vertex height ``h``."""
    lo, hi, cs = [], [], []
    for c in centres:
        sel = mask & (np.abs(h - c) < 0.5 * step + 1e-9)
        if sel.any():
            lo.append(x[sel].min())
            hi.append(x[sel].max())
            cs.append(c)
    if not cs:
        return np.zeros_like(x), np.zeros_like(x)
    return np.interp(h, cs, lo), np.interp(h, cs, hi)


def _place_on_rows(x: np.ndarray, h: np.ndarray, side: np.ndarray, rows: _Rows, x_lo: np.ndarray,
                   x_hi: np.ndarray, girth: np.ndarray, mirror: bool = False) -> np.ndarray:
    """Place points on the front (side +1) or back (side -1) half of their row's ellipse.

    ``x_hi`` is the side that maps to theta = 0 (the +x side of the ellipse, or the -x side when
    ``mirror``), ``x_lo`` to theta = +-pi.
    """
    ell = rows.at(h)
    cx, cz, a, b = ell.T
    per = _ellipse_perimeter(a, b)
    grow = np.maximum(1.0, girth / np.maximum(per, 1e-6))
    a, b = a * grow, b * grow
    width = np.maximum(x_hi - x_lo, 1e-6)
    frac = np.clip((x_hi - x) / width, 0.0, 1.0)  # 0 at the x_hi side seam, 1 at the x_lo one
    out = np.zeros((x.shape[0], 3))
    for i in range(x.shape[0]):
        theta = _half_arc_angles(a[i], b[i], frac[i : i + 1], float(side[i]))[0]
        ux = a[i] * math.cos(theta)
        out[i] = (cx[i] - ux if mirror else cx[i] + ux, h[i], cz[i] + b[i] * math.sin(theta))
    return out


def _seam_x(garment: Any, label: str, h: np.ndarray, heights: np.ndarray) -> np.ndarray | None:
    """x of the front panel's seam ``label`` at each height (clamped at the seam's ends), or None."""
    key = f"front/{label}"
    if key not in garment.panel_boundary_labels:
        return None
    idx = np.asarray(garment.panel_boundary_labels[key])
    xs = np.asarray(garment.panel_positions_m, dtype=np.float64)[idx, 0]
    hs = heights[idx]
    order = np.argsort(hs)
    return np.interp(h, hs[order], xs[order])


def _extents(garment: Any, x: np.ndarray, h: np.ndarray, mask: np.ndarray, centres: np.ndarray, step: float,
             hi_label: str, lo_label: str) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex (x_lo, x_hi) of the panel row: from the two seams if the garment has them, else
    from the row's vertices."""
    hi = _seam_x(garment, hi_label, h, h)
    lo = _seam_x(garment, lo_label, h, h)
    if hi is None or lo is None:
        return _row_extents(x, h, mask, centres, step)
    return np.minimum(lo, x), np.maximum(hi, x)


def _vertical_map(y: np.ndarray, girth: np.ndarray, rows: _Rows, anchor_h: float, anchor_y: float,
                  step: float = 0.02, max_slope: float = 0.7) -> tuple[np.ndarray, np.ndarray]:
    """World heights and wrap girths of panel heights ``y``, hanging down from the anchor line.

    Where the garment widens faster than a cone of slope ``max_slope`` (flared hems), the wrap
    girth is capped (the fabric starts gathered, which is harmless) and the height drop per row
    shrinks to ``sqrt(dy^2 - dr^2)`` so that no vertical edge starts stretched.

    Returns:
        ``(h, girth)`` per vertex.
    """
    order = np.argsort(y)
    ys, gs = y[order], girth[order]
    grid = np.arange(anchor_y, ys[0] - step, -step)  # anchor downwards
    g_grid = np.interp(grid, ys, gs)
    h_grid = np.empty_like(grid)
    r_grid = np.empty_like(grid)
    h_grid[0] = anchor_h

    def body_radius(hh: float) -> float:
        cx, cz, a, b = rows.at(np.array([hh]))[0]
        return float(_ellipse_perimeter(np.array(a), np.array(b))) / (2.0 * np.pi)

    r_grid[0] = max(body_radius(anchor_h), g_grid[0] / (2.0 * np.pi))
    for k in range(1, grid.shape[0]):
        dy = grid[k - 1] - grid[k]
        target = max(body_radius(h_grid[k - 1] - dy), g_grid[k] / (2.0 * np.pi))
        dr = float(np.clip(target - r_grid[k - 1], -max_slope * dy, max_slope * dy))
        r_grid[k] = r_grid[k - 1] + dr
        h_grid[k] = h_grid[k - 1] - math.sqrt(max(dy * dy - dr * dr, 0.0))
    h = np.where(y >= anchor_y, anchor_h + (y - anchor_y), np.interp(y, grid[::-1], h_grid[::-1]))
    g = np.where(y >= anchor_y, girth, np.interp(y, grid[::-1], 2.0 * np.pi * r_grid[::-1]))
    return h, np.minimum(g, girth)


def _interp_curve(x_query: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    order = np.argsort(xs)
    return np.interp(x_query, xs[order], ys[order])


def wrap_garment(garment: Any, body: Body, settings: DrapeSettings | None = None,
                 anchor_height: float | None = None) -> np.ndarray:
    """Initial mesh-vertex positions with the garment wrapped around a (rest-pose) body.

    The panel vertices of :func:`wrap_panels` are welded (a seam point takes the mean of its two
    panel vertices, which start at the same place) and any vertex inside the body or closer than
    ``settings.clearance_min`` is pushed out to ``settings.clearance_push``.

    Args:
        garment: a :class:`dmap.synth.sewing.GarmentMesh` (or an object with its fields).
        body: the body to wrap around (usually the rest pose).
        settings: supplies ``wrap_ease``, ``clearance_min`` and ``clearance_push``.
        anchor_height: see :func:`wrap_panels`.

    Returns:
        ``(V, 3)`` float32 mesh-vertex positions (V = ``garment.num_vertices``).
    """
    settings = settings or DrapeSettings()
    out = wrap_panels(garment, body, settings, anchor_height)
    vop = np.asarray(garment.vertex_of_panel)
    nv = int(garment.num_vertices)
    mesh = np.zeros((nv, 3))
    np.add.at(mesh, vop, out)
    mesh /= np.bincount(vop, minlength=nv)[:, None]
    return _push_out(mesh, body, settings.clearance_min, settings.clearance_push).astype(np.float32)


def wrap_panels(garment: Any, body: Body, settings: DrapeSettings | None = None,
                anchor_height: float | None = None) -> np.ndarray:
    """Wrapped start positions of the *panel* vertices (before welding), see the module docstring.

    Args:
        garment: a :class:`dmap.synth.sewing.GarmentMesh` (or an object with its fields).
        body: the body to wrap around (usually the rest pose).
        settings: supplies ``wrap_ease``, ``clearance_min`` and ``clearance_push``.
        anchor_height: world height of the category's anchor line (``CATEGORY_TOP_V``: the waist
            at the side seams for skirts and trousers, the neck side point for shirts); default
            from :func:`dmap.synth.body.measurements` of ``body``.

    Returns:
        ``(P, 3)`` float64 positions of the panel vertices; the two panel vertices of a seam point
        land (nearly) on the same spot.
    """
    from dmap.synth.body import measurements
    from dmap.synth.patterns import CATEGORY_TOP_V

    settings = settings or DrapeSettings()
    category = garment.category
    pos2 = np.asarray(garment.panel_positions_m, dtype=np.float64)
    side = np.asarray(garment.panel_side).astype(np.float64)
    scale = float(getattr(garment, "scale", 1.0))
    anchor_m = CATEGORY_TOP_V[category] * scale
    if anchor_height is None:
        meas = measurements(body)
        get = (lambda k: getattr(meas, k)) if not isinstance(meas, dict) else meas.__getitem__
        anchor_height = get("waist_height") if category in ("skirt", "trousers") else get("neck_height")
        crotch = get("crotch_height")
    else:
        crotch = None
    x, y = pos2[:, 0], pos2[:, 1]
    h = anchor_height + (y - anchor_m)
    step = 0.02
    labels = garment.panel_boundary_labels

    def label_vertices(name: str) -> np.ndarray:
        keys = [k for k in labels if k.split("/", 1)[1] == name or k.split("/", 1)[1].startswith(name + "_")]
        return np.unique(np.concatenate([labels[k] for k in keys])) if keys else np.zeros(0, np.int64)

    bv = body.vertices.astype(np.float64)
    pid = body.part_ids
    lower_body = _part_mask(pid, ("upper_torso", "lower_torso", "upper_leg_left", "upper_leg_right",
                                  "lower_leg_left", "lower_leg_right"))
    out = np.zeros((pos2.shape[0], 3))
    done = np.zeros(pos2.shape[0], dtype=bool)

    if category in ("skirt", "trousers"):
        rows_all = _Rows(bv[lower_body & (bv[:, 1] > crotch - 0.03 if crotch is not None else lower_body)],
                         h.min() - step, h.max() + step, step, settings.wrap_ease)
        legs = None
        if category == "trousers":
            inseam = label_vertices("seam_inseam")
            crotch_h = h[inseam].max() if inseam.size else -np.inf
            split = h < crotch_h - 1e-6
            legs = split
        else:
            split = np.zeros_like(h, dtype=bool)
        one = ~split
        ext = {sd: _extents(garment, x, y, side == sd, rows_all.centres - anchor_height + anchor_m, step,
                            "seam_side_left", "seam_side_right") for sd in (1.0, -1.0)}
        girth = (ext[1.0][1] - ext[1.0][0]) + (ext[-1.0][1] - ext[-1.0][0])
        h_one, g_one = _vertical_map(y[one], girth[one], rows_all, anchor_height, anchor_m)
        h[one] = h_one
        wrap_girth = girth.copy()
        wrap_girth[one] = g_one
        for sd in (1.0, -1.0):
            m = one & (side == sd)
            lo, hi = ext[sd]
            out[m] = _place_on_rows(x[m], h[m], side[m], rows_all, lo[m], hi[m], wrap_girth[m])
        done |= one
        if split.any():  # trouser legs hang straight below the crotch point
            y_c = y[split].max()
            h_c = float(np.interp(y_c, np.sort(y[one]), h[one][np.argsort(y[one])]))
            h[split] = h_c + (y[split] - y_c)
        if legs is not None and legs.any():
            for leg_sign, parts in ((1.0, ("upper_leg_left", "lower_leg_left", "foot_left")),
                                    (-1.0, ("upper_leg_right", "lower_leg_right", "foot_right"))):
                leg_pts = bv[_part_mask(pid, parts)]
                rows_leg = _Rows(leg_pts, h.min() - step, h.max() + step, step, settings.wrap_ease)
                mleg = legs & (np.sign(x) == leg_sign)
                ext = {}
                tag = "left" if leg_sign > 0 else "right"
                outer, inner = f"seam_side_{tag}", f"seam_inseam_{tag}"
                for s in (1.0, -1.0):
                    ext[s] = _extents(garment, x, h, mleg & (side == s), rows_leg.centres, step,
                                      outer if leg_sign > 0 else inner, inner if leg_sign > 0 else outer)
                girth = (ext[1.0][1] - ext[1.0][0]) + (ext[-1.0][1] - ext[-1.0][0])
                for s in (1.0, -1.0):
                    m = mleg & (side == s)
                    lo, hi = ext[s]
                    if leg_sign > 0:  # outer side (theta 0) is +x
                        out[m] = _place_on_rows(x[m], h[m], side[m], rows_leg, lo[m], hi[m], girth[m])
                    else:  # outer side is -x: mirror
                        out[m] = _place_on_rows(-x[m], h[m], side[m], rows_leg, -hi[m], -lo[m], girth[m],
                                                mirror=True)
                done |= mleg
    else:
        out, done = _wrap_shirt(garment, body, x, y, h, side, anchor_m, label_vertices, settings)

    if not done.all():
        raise InputError(f"wrap_garment could not place {int((~done).sum())} vertices of the {category}")
    return out


def _wrap_shirt(garment: Any, body: Body, x: np.ndarray, y: np.ndarray, h: np.ndarray, side: np.ndarray,
                anchor_m: float, label_vertices: Any, settings: DrapeSettings) -> tuple[np.ndarray, np.ndarray]:
    """Shirt wrap: torso on ellipses with the shoulder roll, sleeves on cylinders."""
    bv = body.vertices.astype(np.float64)
    pid = body.part_ids
    step = 0.02
    roll_min, roll_max = 0.075, 0.14  # length of fabric rolled over the shoulder (adapted below)
    r_up = roll_min * 2.0 / np.pi  # vertical rise of the roll (4.8 cm)
    out = np.zeros((x.shape[0], 3))
    done = np.zeros(x.shape[0], dtype=bool)
    shoulder_seam = label_vertices("seam_shoulder")
    sleeve_seam = label_vertices("seam_sleeve")
    if sleeve_seam.size:
        x_arm = np.abs(x[sleeve_seam]).min()  # armpit: innermost point of the under-arm seams
    else:
        armhole = label_vertices("armhole")
        x_arm = np.abs(x[armhole]).max() if armhole.size else np.inf
    # The sleeves are what lies beyond the armpit *above* the under-arm seam line. A shirt whose hem
    # is wider than its chest also reaches past the armpit below the armpit: that fabric is torso
    # (wrapping it on the arm cylinder started the side seams stretched up into the armpit, and the
    # drape then hiked the whole hem by several cm).
    frames = {}
    torso = np.ones(x.shape[0], dtype=bool)
    if sleeve_seam.size:
        for arm_sign in (1.0, -1.0):
            ss = sleeve_seam[np.sign(x[sleeve_seam]) == arm_sign]
            sp = np.stack([x[ss], y[ss]], 1)
            d2 = sp[np.argmax(np.abs(sp[:, 0]))] - sp[np.argmin(np.abs(sp[:, 0]))]
            d2 /= max(np.linalg.norm(d2), 1e-9)
            n2 = np.array([-d2[1], d2[0]])
            if n2[1] < 0:
                n2 = -n2  # n2 points up, towards the shoulder seam
            root = sp[np.argmin(np.abs(sp[:, 0]))]
            frames[arm_sign] = (root, d2, n2)
            across = (np.stack([x, y], 1) - root) @ n2
            torso &= ~((np.sign(x) == arm_sign) & (np.abs(x) > x_arm + 1e-6) & (across > -1e-4))
    # shoulder seam height (panel y) as a function of x, per side of the body
    seam_y = _interp_curve(x, x[shoulder_seam], y[shoulder_seam]) if shoulder_seam.size else np.full_like(x, y.max())
    anchor_h = float(h[0] - y[0] + anchor_m)
    torso_pts = bv[_part_mask(pid, ("upper_torso", "lower_torso"))]
    rows = _Rows(torso_pts, h.min() - 0.3, h.max() + step, step, settings.wrap_ease)
    d_top = seam_y - y  # fabric distance below the shoulder seam
    at_seam = torso & (d_top < 0.01) & np.isin(np.arange(x.shape[0]), shoulder_seam)
    roll = roll_min
    for _pass in range(2):
        # Pass 1 rolls 7.5 cm; the roll then runs from the shoulder seam (z = cz) forward/back to
        # the ellipse and must cover that depth: a quarter ellipse with semi-axes (depth, r_up).
        # Pass 2 rolls as much fabric as that arc needs at the shoulder seam (90th percentile),
        # so the start is not stretched over the shoulders (stretch there pulls the hem up).
        y_flat = np.minimum(y, seam_y - roll)  # rolled vertices sit at the roll's base
        ext = {}
        for s in (1.0, -1.0):
            ext[s] = _extents(garment, x, y_flat, torso & (side == s), rows.centres - anchor_h + anchor_m, step,
                              "seam_side_left", "seam_side_right")
        girth = (ext[1.0][1] - ext[1.0][0]) + (ext[-1.0][1] - ext[-1.0][0])
        top_y = float((seam_y - roll)[torso].max())
        h_flat = np.zeros_like(h)
        wrap_girth = girth.copy()
        h_flat[torso], wrap_girth[torso] = _vertical_map(
            y_flat[torso], girth[torso], rows, anchor_h - r_up, top_y)
        depth = np.zeros_like(h)
        for s in (1.0, -1.0):
            m = torso & (side == s)
            lo, hi = ext[s]
            base = _place_on_rows(x[m], h_flat[m], side[m], rows, lo[m], hi[m], wrap_girth[m])
            dt = d_top[m]
            rolled = dt < roll
            phi = (1.0 - np.clip(dt / roll, 0.0, 1.0)) * 0.5 * np.pi
            ell = rows.at(h_flat[m])
            depth[m] = np.abs(base[:, 2] - ell[:, 1])  # horizontal distance to the seam line z = cz
            base[rolled, 1] += r_up * np.sin(phi[rolled])
            base[rolled, 2] -= s * depth[m][rolled] * (1.0 - np.cos(phi[rolled]))
            out[m] = base
        if _pass == 1 or not at_seam.any():
            break
        # a quarter circle over the shoulder: rise = horizontal run = the median depth at the seam
        radius = float(np.clip(np.median(depth[at_seam]), roll_min * 2.0 / np.pi, roll_max * 2.0 / np.pi))
        new_roll = 0.5 * np.pi * radius
        if new_roll <= roll + 1e-3:
            break
        r_up = radius
        roll = new_roll
    done |= torso
    sleeve = ~torso
    if sleeve.any():
        for arm_sign, tag in ((1.0, "left"), (-1.0, "right")):
            m = sleeve & (np.sign(x) == arm_sign)
            if not m.any():
                continue
            shoulder = body.keypoint(f"{tag}_shoulder").astype(np.float64)
            elbow = body.keypoint(f"{tag}_elbow").astype(np.float64)
            axis = elbow - shoulder
            axis /= np.linalg.norm(axis)
            # 2D sleeve frame: direction of the under-arm seam on this side, outward
            root, d2, n2 = frames[arm_sign]
            rel = np.stack([x[m], y[m]], 1) - root
            along = rel @ d2
            across = rel @ n2  # 0 at the under-arm seam, max at the shoulder seam
            width = np.maximum(np.interp(along, *_profile(along, across)), 1e-3)
            frac = np.clip(across / width, 0.0, 1.0)
            # cylinder frame: up = component of world y orthogonal to the arm axis, fwd = +z
            up = np.array([0.0, 1.0, 0.0]) - axis[1] * axis
            up /= np.linalg.norm(up)
            fwd = np.cross(axis, up) * arm_sign
            if fwd[2] < 0:
                fwd = -fwd
            arm_pts = bv[_part_mask(pid, (f"upper_arm_{tag}", f"lower_arm_{tag}"))] - shoulder
            t_arm = arm_pts @ axis
            r_arm = np.linalg.norm(arm_pts - t_arm[:, None] * axis, axis=1)
            # the sleeve starts at the armpit: its root ring goes through where the torso wrap put
            # the armpit (a wide torso ellipse puts it beyond the shoulder joint; a root at the
            # joint started the armhole seams stretched several-fold, pulling the body up)
            tv = np.where(torso)[0]
            k = tv[np.argmin(np.hypot(x[tv] - root[0], y[tv] - root[1]))]
            t = along + max(0.02, float((out[k] - shoulder) @ axis))
            r_body = np.array([r_arm[np.abs(t_arm - ti) < 0.02].max() if np.any(np.abs(t_arm - ti) < 0.02)
                               else r_arm.max() for ti in t])
            radius = np.maximum(2.0 * width / (2.0 * np.pi), r_body + settings.wrap_ease)
            ang = -0.5 * np.pi + np.pi * frac  # -pi/2 under the arm, +pi/2 on top
            ang = np.where(side[m] > 0, ang, np.pi - ang)  # front half via +fwd, back via -fwd
            out[m] = (shoulder + t[:, None] * axis + radius[:, None] *
                      (np.sin(ang)[:, None] * up + np.cos(ang)[:, None] * fwd))
            done |= m
    return out, done


def _profile(along: np.ndarray, across: np.ndarray, bins: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Max ``across`` as a function of ``along`` (the sleeve's half-girth profile)."""
    edges = np.linspace(along.min(), along.max() + 1e-9, bins + 1)
    idx = np.clip(np.digitize(along, edges) - 1, 0, bins - 1)
    cs, ws = [], []
    for k in range(bins):
        sel = idx == k
        if sel.any():
            cs.append(along[sel].mean())
            ws.append(across[sel].max())
    return np.array(cs), np.array(ws)


def _push_out(points: np.ndarray, body: Body, min_dist: float, push_to: float) -> np.ndarray:
    """Move points inside the body or closer than ``min_dist`` to it out to ``push_to``."""
    import trimesh

    mesh = body.trimesh()
    closest, dist, tri = trimesh.proximity.closest_point(mesh, points)
    inside = mesh.ray.contains_points(points)
    normal = mesh.face_normals[tri]
    bad = inside | (dist < min_dist)
    out = points.copy()
    out[bad] = closest[bad] + push_to * normal[bad]
    return out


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
    start = wrap_garment(garment, rest_body, settings).astype(np.float64)
    if rng is not None:
        start = start + rng.normal(0.0, 1e-4, start.shape)
    collider_rest = collider_model.vertices(shape, motion.pose(0)).astype(np.float64)
    if collider_model is not body_model:
        start = _push_out(start, collider_model.forward(shape, motion.pose(0)), settings.clearance_min,
                          settings.clearance_push)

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
