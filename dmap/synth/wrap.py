"""The wrapped start of a drape: a sewn garment placed around a (rest-pose) body before simulation.

From a flat start the seams close so violently that the cloth solver does not converge and hems
bunch up (``DESIGN.md`` section 6), so every panel vertex starts on the body instead:

* every panel vertex starts on an ellipse fitted around the body slice at its height (per 2 cm;
  enclosing the slice grown by :attr:`WrapSettings.ease`, or larger until its perimeter equals the
  garment's girth there), at its fraction of the panel's half-width along the front or back half
  of that ellipse, so side seams start closed;
* trouser legs wrap each leg below the crotch;
* shirts roll the top over the shoulder seam (a quarter circle whose radius is the wrap's median
  depth at the seam, 4.8-8.9 cm, so the roll is not stretched) and wrap sleeves as cylinders about
  the shoulder-elbow axis, starting at the torso wrap's armpit (fabric beyond the armpit but below
  the under-arm seam line, i.e. a hem wider than the chest, is torso);
* vertices closer than :attr:`WrapSettings.clearance_min` to the body are pushed out to
  :attr:`WrapSettings.clearance_push`.

The simulation that starts from here is :mod:`dmap.synth.drape`. Pure NumPy (and trimesh for the
clearance), no warp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from dmap.body import Body, part_mask
from dmap.errors import InputError

__all__ = ["WrapSettings", "wrap_garment", "wrap_panels", "push_out"]


@dataclass(frozen=True)
class WrapSettings:
    """How the garment is placed around the body (defaults: the measured recipe, ``DESIGN.md`` 6).

    Attributes:
        ease: minimum growth (m) of a body slice's enclosing ellipse.
        clearance_min: vertices of the wrapped start closer than this to the body (m) ...
        clearance_push: ... are pushed out to this distance (m).
    """

    ease: float = 0.012
    clearance_min: float = 0.006
    clearance_push: float = 0.008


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


def wrap_garment(garment: Any, body: Body, settings: WrapSettings | None = None,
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
    settings = settings or WrapSettings()
    out = wrap_panels(garment, body, settings, anchor_height)
    vop = np.asarray(garment.vertex_of_panel)
    nv = int(garment.num_vertices)
    mesh = np.zeros((nv, 3))
    np.add.at(mesh, vop, out)
    mesh /= np.bincount(vop, minlength=nv)[:, None]
    return push_out(mesh, body, settings.clearance_min, settings.clearance_push).astype(np.float32)


def wrap_panels(garment: Any, body: Body, settings: WrapSettings | None = None,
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

    settings = settings or WrapSettings()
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
    lower_body = part_mask(pid, ("upper_torso", "lower_torso", "upper_leg_left", "upper_leg_right",
                                  "lower_leg_left", "lower_leg_right"))
    out = np.zeros((pos2.shape[0], 3))
    done = np.zeros(pos2.shape[0], dtype=bool)

    if category in ("skirt", "trousers"):
        rows_all = _Rows(bv[lower_body & (bv[:, 1] > crotch - 0.03 if crotch is not None else lower_body)],
                         h.min() - step, h.max() + step, step, settings.ease)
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
                leg_pts = bv[part_mask(pid, parts)]
                rows_leg = _Rows(leg_pts, h.min() - step, h.max() + step, step, settings.ease)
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
                anchor_m: float, label_vertices: Any, settings: WrapSettings) -> tuple[np.ndarray, np.ndarray]:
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
    torso_pts = bv[part_mask(pid, ("upper_torso", "lower_torso"))]
    rows = _Rows(torso_pts, h.min() - 0.3, h.max() + step, step, settings.ease)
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
            arm_pts = bv[part_mask(pid, (f"upper_arm_{tag}", f"lower_arm_{tag}"))] - shoulder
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
            radius = np.maximum(2.0 * width / (2.0 * np.pi), r_body + settings.ease)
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


def push_out(points: np.ndarray, body: Body, min_dist: float, push_to: float) -> np.ndarray:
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
