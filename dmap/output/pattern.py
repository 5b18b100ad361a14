"""The recovered sewing pattern of a rest garment: panel outlines, seams, ``pattern.json`` and ``pattern.svg``.

The pattern is read off G_rest alone (``dmap.types.GarmentMeshData``, conventions.md "Meshes"):

* a panel's **outlines** are the boundary loops of its UV triangulation (edges used by one face),
  oriented counter-clockwise in pattern space (``u`` right, ``v`` up; the back panel drawn as seen
  from the front, as everywhere);
* a boundary edge is **sewn** when the two panels share it in 3D: both of its panel vertices are
  welded to the two mesh vertices of a boundary edge of the other panel. Unwelded gaps of at most
  :data:`GAP_EDGES` edges inside a seam (the ISP mesher leaves them where the two sides have
  different vertex counts) count as sewn, and a seam is split where its outline turns by more than
  :data:`CORNER_DEG` (the crotch point of trousers, the armpit of a shirt) unless a piece would be
  shorter than :data:`MIN_PIECE` of it;
* **seam labels**: G_rest does not carry the ISP's boundary labels (``dmap.isp.meshing`` drops them
  with ``to_mesh_data``), so each sewn front/back pair is named from its geometry in the vocabulary
  of ``dmap.synth.patterns``: ``left``/``right`` by the sign of ``u`` (``u`` grows with the person's
  left), ``side`` for a vertical seam and every seam of a skirt or trousers (``inseam`` for a
  trouser seam that reaches the centre line), ``shoulder`` for the highest horizontal seam of a
  shirt's side and ``sleeve`` below it;
* outlines enclosing less than :data:`MIN_OUTLINE` of their panel's area are left out;
* **scale**: metres of fabric per UV unit are the category's (``dmap.synth.patterns.CATEGORY_SCALE``,
  conventions.md "Sewing patterns"); the median ratio of G_rest's 3D edge lengths to its UV edge
  lengths is reported beside it (``measured_scale_m_per_uv``; the two agree for a garment sewn from
  its pattern without strain).
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple
from xml.sax.saxutils import escape

import numpy as np

from dmap.types import GarmentMeshData

__all__ = [
    "CORNER_DEG",
    "GAP_EDGES",
    "MIN_OUTLINE",
    "MIN_PIECE",
    "Panel",
    "Pattern",
    "Seam",
    "Segment",
    "extract_pattern",
    "grain_line",
    "panel_offsets",
    "pattern_json",
    "pattern_svg",
    "seam_colour",
    "segment_points",
    "signed_area",
    "write_pattern",
]

CORNER_DEG = 50.0
"""A seam is split where its outline turns by more than this (degrees, chords over 3 edges)."""

MIN_PIECE = 0.15
"""A corner does not split a seam where one of its pieces would be shorter than this part of it."""

MIN_OUTLINE = 0.01
"""Outlines enclosing less than this part of their panel's area (specks and pinholes of the ISP
mesher) are left out."""

GAP_EDGES = 2
"""Unwelded runs of at most this many boundary edges between two sewn edges count as sewn."""

PANEL_NAMES = ("front", "back")
_PALETTE = ("#d62728", "#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#e377c2", "#8c564b",
            "#bcbd22", "#7f7f7f")


@dataclass(frozen=True)
class Segment:
    """A run of one outline: sewn (``label`` is the seam's) or open (``label`` is ``None``).

    Attributes:
        start: index of its first point in the outline.
        count: number of edges; the points are ``start, start + 1, ..., start + count`` modulo the
            outline's length (the outline is closed).
        label: the seam label, or ``None`` for an open edge (hem, waist, neckline, ...).
    """

    start: int
    count: int
    label: str | None = None


@dataclass(frozen=True)
class Panel:
    """One panel of the pattern.

    Attributes:
        name: ``"front"`` or ``"back"``.
        side: +1 front, -1 back.
        outlines: closed polylines in UV, ``(K, 2)`` each, counter-clockwise for an outer outline.
        segments: the segments of each outline, covering it in order.
        area_uv: area of the panel's UV triangles (UV units squared).
        area_rest_m2: area of the same triangles in G_rest (square metres).
    """

    name: str
    side: int
    outlines: tuple[np.ndarray, ...]
    segments: tuple[tuple[Segment, ...], ...]
    area_uv: float
    area_rest_m2: float


@dataclass(frozen=True)
class Seam:
    """A seam: one segment of the front panel sewn to one of the back panel.

    Attributes:
        label: e.g. ``seam_side_left``.
        front: ``(outline, segment)`` indices in the front panel, or ``None``.
        back: ``(outline, segment)`` indices in the back panel, or ``None``.
    """

    label: str
    front: tuple[int, int] | None
    back: tuple[int, int] | None


@dataclass(frozen=True)
class Pattern:
    """The sewing pattern of a rest garment (module docstring).

    Attributes:
        category: garment category.
        scale: metres of fabric per UV unit (the category's).
        measured_scale: median of G_rest's 3D edge length over UV edge length.
        panels: front, then back.
        seams: the sewn pairs.
    """

    category: str
    scale: float
    measured_scale: float
    panels: tuple[Panel, Panel]
    seams: tuple[Seam, ...]

    def to_cm(self, uv: np.ndarray) -> np.ndarray:
        """Pattern points in centimetres of fabric (``x`` right, ``y`` up, origin at UV (0, 0))."""
        return np.asarray(uv, np.float64) * self.scale * 100.0


def _boundary_loops(faces: np.ndarray) -> list[list[int]]:
    """Closed boundary loops of a triangle mesh, following its faces' orientation."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    present = {(int(a), int(b)) for a, b in directed}
    nxt: dict[int, list[int]] = {}
    for a, b in present:
        if (b, a) not in present:
            nxt.setdefault(a, []).append(b)
    loops = []
    while nxt:
        start = min(nxt)
        loop, cur = [start], start
        while True:
            outs = nxt.get(cur)
            if not outs:
                break
            b = outs.pop()
            if not outs:
                del nxt[cur]
            if b == start:
                break
            loop.append(b)
            cur = b
        if len(loop) >= 3:
            loops.append(loop)
    return loops


def signed_area(points: np.ndarray) -> float:
    """Signed area of a closed polygon ``(K, 2)``: positive when it is counter-clockwise."""
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _fill_gaps(sewn: np.ndarray) -> np.ndarray:
    """Close runs of at most :data:`GAP_EDGES` unsewn edges between sewn ones (cyclically)."""
    n = len(sewn)
    if sewn.all() or not sewn.any():
        return sewn
    out = sewn.copy()
    first = int(np.flatnonzero(sewn)[0])
    i = 0
    while i < n:
        k = (first + i) % n
        if not sewn[k]:
            j = i
            while j < n and not sewn[(first + j) % n]:
                j += 1
            if j - i <= GAP_EDGES:
                out[[(first + m) % n for m in range(i, j)]] = True
            i = j
        else:
            i += 1
    return out


def _corners(points: np.ndarray, run: list[int], reach: int = 3) -> list[int]:
    """Positions in ``run`` (edge indices along a loop) where the outline turns by > CORNER_DEG."""
    n = len(points)
    cuts = []
    for pos in range(reach, len(run) - reach + 1):
        p = points[run[pos] % n]
        before, after = points[run[pos - reach] % n], points[(run[pos + reach - 1] + 1) % n]
        d1, d2 = p - before, after - p
        norm = np.linalg.norm(d1) * np.linalg.norm(d2)
        if norm <= 0:
            continue
        turn = math.degrees(math.acos(float(np.clip(np.dot(d1, d2) / norm, -1.0, 1.0))))
        if turn > CORNER_DEG:
            cuts.append((pos, turn))
    chosen: list[int] = []
    for pos, turn in sorted(cuts, key=lambda c: -c[1]):  # the sharpest of neighbouring candidates
        if all(abs(pos - c) > reach for c in chosen):
            chosen.append(pos)
    return sorted(chosen)


def _merge_short(cuts: list[int]) -> list[int]:
    """Drop cuts of a run (``[0, ..., length]``) that leave a piece shorter than :data:`MIN_PIECE`
    of the run, the shortest piece first, joining it to its shorter neighbour."""
    cuts = list(cuts)
    while len(cuts) > 2:
        sizes = np.diff(cuts)
        k = int(np.argmin(sizes))
        if sizes[k] >= MIN_PIECE * cuts[-1]:
            break
        if k == 0 or (k < len(sizes) - 1 and sizes[k - 1] > sizes[k + 1]):
            del cuts[k + 1]
        else:
            del cuts[k]
    return cuts


def _segments(sewn: np.ndarray, points: np.ndarray) -> list[tuple[int, int, bool]]:
    """``(start, count, sewn)`` runs of one loop's edges, sewn runs split at corners."""
    n = len(sewn)
    if sewn.all() or not sewn.any():
        return [(0, n, bool(sewn[0]))]
    start = int(np.flatnonzero(sewn != np.roll(sewn, 1))[0])  # the loop starts where a run starts
    runs: list[tuple[int, int, bool]] = []
    i = 0
    while i < n:
        j = i
        while j < n and sewn[(start + j) % n] == sewn[(start + i) % n]:
            j += 1
        flag = bool(sewn[(start + i) % n])
        if flag:
            edges = list(range(start + i, start + j))
            cuts = _merge_short([0, *_corners(points, edges), len(edges)])
            runs += [((start + i + a) % n, b - a, True) for a, b in zip(cuts[:-1], cuts[1:])]
        else:
            runs.append(((start + i) % n, j - i, False))
        i = j
    return runs


def _name_seams(pieces: list[np.ndarray], category: str) -> list[str]:
    """Labels for sewn front pieces (UV polylines), from their geometry (module docstring)."""
    names = []
    horizontal: dict[str, list[tuple[float, int]]] = {"left": [], "right": []}
    for k, pts in enumerate(pieces):
        side = "left" if float(pts[:, 0].mean()) >= 0 else "right"
        du, dv = np.abs(pts[-1] - pts[0])
        if dv >= du or category in ("skirt", "trousers"):
            inner = category == "trousers" and float(np.abs(pts[:, 0]).min()) < 0.1
            names.append(f"seam_{'inseam' if inner else 'side'}_{side}")
        else:
            names.append("")
            horizontal[side].append((float(pts[:, 1].mean()), k))
    for side, items in horizontal.items():
        for rank, (_, k) in enumerate(sorted(items, reverse=True)):
            names[k] = f"seam_{'shoulder' if rank == 0 else 'sleeve'}_{side}"
    seen: dict[str, int] = {}
    for k, name in enumerate(names):
        seen[name] = seen.get(name, 0) + 1
        if seen[name] > 1:
            names[k] = f"{name}_{seen[name]}"
    return names


class _Piece(NamedTuple):
    """A sewn segment while the pattern is assembled."""

    panel: int
    outline: int
    segment: int
    vertices: frozenset[int]  # its welded (mesh) vertices
    uv: np.ndarray  # its points


def _pair_seams(pieces: list[_Piece], category: str) -> list[tuple[str, _Piece | None, _Piece | None]]:
    """``(label, front piece, back piece)``: each front piece with the back piece that shares most of
    its welded vertices (at least two), named from the front piece; unpaired back pieces last."""
    front = [pc for pc in pieces if pc.panel == 0]
    back = [pc for pc in pieces if pc.panel == 1]
    seams: list[tuple[str, _Piece | None, _Piece | None]] = []
    used: set[int] = set()
    for pc, label in zip(front, _name_seams([pc.uv for pc in front], category)):
        count, j = max(((len(pc.vertices & b.vertices), j) for j, b in enumerate(back) if j not in used),
                       default=(0, -1))
        if count >= 2:
            used.add(j)
        seams.append((label, pc, back[j] if count >= 2 else None))
    leftovers = [b for j, b in enumerate(back) if j not in used]
    seams += [(f"{label}_back_only", None, b)
              for b, label in zip(leftovers, _name_seams([b.uv for b in leftovers], category))]
    return seams


def extract_pattern(mesh: GarmentMeshData) -> Pattern:
    """The sewing pattern of a rest garment (module docstring).

    Args:
        mesh: G_rest.

    Returns:
        The :class:`Pattern`.

    Raises:
        InputError: a panel of ``mesh`` has no faces.
    """
    from dmap.errors import InputError
    from dmap.synth.patterns import CATEGORY_SCALE

    uv = np.asarray(mesh.panel_uv, np.float64)
    side = np.asarray(mesh.panel_side)
    faces = np.asarray(mesh.faces, np.int64)
    vop = np.asarray(mesh.vertex_of_panel, np.int64)
    xyz = np.asarray(mesh.vertices, np.float64)
    face_side = side[faces[:, 0]]
    per_panel = []
    for name, s in zip(PANEL_NAMES, (1, -1)):
        f = faces[face_side == s]
        if len(f) == 0:
            raise InputError(f"the rest garment's {name} panel has no faces; no pattern can be drawn")
        per_panel.append(f)
    # boundary edges of each panel as welded (3D) edges
    loops_of = [[np.array(loop) for loop in _boundary_loops(f)] for f in per_panel]

    def edge_keys(loop: np.ndarray) -> list[tuple[int, int]]:
        a, b = vop[loop], vop[np.roll(loop, -1)]
        return [(int(min(x, y)), int(max(x, y))) for x, y in zip(a, b)]

    keys = [[edge_keys(loop) for loop in loops] for loops in loops_of]
    boundary3d = [{k for ks in panel for k in ks} for panel in keys]
    shared = boundary3d[0] & boundary3d[1]

    outlines: list[list[np.ndarray]] = [[], []]
    runs_of: list[list[list[tuple[int, int, bool]]]] = [[], []]
    pieces: list[_Piece] = []
    for p in range(2):
        kept = [(loop, ks) for loop, ks in zip(loops_of[p], keys[p])
                if abs(signed_area(uv[loop])) >= MIN_OUTLINE * max(abs(signed_area(uv[q])) for q in loops_of[p])]
        for o, (loop, ks) in enumerate(kept):
            pts = uv[loop]
            sewn = np.array([k in shared for k in ks])
            if p == 1:  # back faces are clockwise in UV; outer outlines counter-clockwise, holes clockwise
                loop, pts, sewn = loop[::-1], pts[::-1], np.roll(sewn[::-1], -1)  # edge i joins points i, i + 1
            runs = _segments(_fill_gaps(sewn), pts)
            outlines[p].append(pts)
            runs_of[p].append(runs)
            for g, (a, c, flag) in enumerate(runs):
                if flag:
                    idx = loop[[(a + m) % len(loop) for m in range(c + 1)]]
                    pieces.append(_Piece(p, o, g, frozenset(vop[idx].tolist()), uv[idx]))
    seams = _pair_seams(pieces, mesh.category)
    label_of = {(pc.panel, pc.outline, pc.segment): label for label, f, b in seams for pc in (f, b) if pc}
    panels = []
    for p, (name, s) in enumerate(zip(PANEL_NAMES, (1, -1))):
        f = per_panel[p]
        e1, e2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
        w = xyz[vop[f]]
        segments = tuple(tuple(Segment(a, c, label_of.get((p, o, g))) for g, (a, c, _) in enumerate(runs))
                         for o, runs in enumerate(runs_of[p]))
        panels.append(Panel(
            name, s, tuple(outlines[p]), segments,
            area_uv=0.5 * float(np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()),
            area_rest_m2=0.5 * float(np.linalg.norm(np.cross(w[:, 1] - w[:, 0], w[:, 2] - w[:, 0]), axis=1).sum())))

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    l_uv = np.linalg.norm(uv[e[:, 0]] - uv[e[:, 1]], axis=1)
    l_3d = np.linalg.norm(xyz[vop[e[:, 0]]] - xyz[vop[e[:, 1]]], axis=1)
    ok = l_uv > 1e-9
    measured = float(np.median(l_3d[ok] / l_uv[ok])) if ok.any() else float("nan")
    return Pattern(
        category=mesh.category,
        scale=float(CATEGORY_SCALE[mesh.category]),
        measured_scale=measured,
        panels=(panels[0], panels[1]),
        seams=tuple(Seam(label, None if f is None else (f.outline, f.segment),
                         None if b is None else (b.outline, b.segment)) for label, f, b in seams),
    )


def segment_points(outline: np.ndarray, seg: Segment) -> np.ndarray:
    """The ``seg.count + 1`` points of a segment of a closed ``outline``."""
    n = len(outline)
    return outline[[(seg.start + m) % n for m in range(seg.count + 1)]]


def _polyline_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def grain_line(pattern: Pattern, panel: Panel) -> np.ndarray:
    """``(2, 2)`` end points (cm) of the panel's grain line: vertical (along ``v``, the garment's
    length) over the middle 60% of its height, halfway between the panel's centre line and its
    right edge (the centre line may be an opening or the crotch)."""
    pts = pattern.to_cm(np.concatenate(panel.outlines))
    lo, hi = pts[:, 1].min(), pts[:, 1].max()
    mid, half = 0.5 * (lo + hi), 0.3 * (hi - lo)
    x = float(0.25 * pts[:, 0].min() + 0.75 * pts[:, 0].max())
    return np.array([[x, mid - half], [x, mid + half]])


def pattern_json(pattern: Pattern) -> dict[str, Any]:
    """The pattern as a JSON-ready dict (the layout is described in ``docs/outputs.md``)."""

    def r(a: np.ndarray, digits: int) -> list:
        return np.round(np.asarray(a, np.float64), digits).tolist()

    panels = []
    for panel in pattern.panels:
        outlines = []
        for outline, segs in zip(panel.outlines, panel.segments):
            outlines.append({
                "uv": r(outline, 5),
                "cm": r(pattern.to_cm(outline), 3),
                "segments": [{"start": s.start, "count": s.count, "kind": "open" if s.label is None else "seam",
                              "label": s.label,
                              "length_cm": round(_polyline_length(pattern.to_cm(segment_points(outline, s))), 3)}
                             for s in segs],
            })
        panels.append({"name": panel.name, "side": panel.side, "outlines": outlines,
                       "area_cm2": round(panel.area_uv * (pattern.scale * 100.0) ** 2, 2),
                       "rest_area_cm2": round(panel.area_rest_m2 * 1e4, 2),
                       "grain_line_cm": r(grain_line(pattern, panel), 3)})
    seams = [{"label": s.label,
              "front": None if s.front is None else {"outline": s.front[0], "segment": s.front[1]},
              "back": None if s.back is None else {"outline": s.back[0], "segment": s.back[1]}}
             for s in pattern.seams]
    return {"category": pattern.category, "units": "cm",
            "scale_m_per_uv": pattern.scale, "measured_scale_m_per_uv": round(pattern.measured_scale, 5),
            "panels": panels, "seams": seams}


def seam_colour(labels: list[str], label: str) -> str:
    """The colour (``#rrggbb``) of ``label`` among the sorted distinct ``labels``."""
    return _PALETTE[sorted(set(labels)).index(label) % len(_PALETTE)]


def panel_offsets(pattern: Pattern, gap_cm: float = 10.0) -> tuple[list[float], tuple[float, float, float, float]]:
    """x offsets (cm) that put the panels side by side, front first, and the bounds
    ``(x0, y0, x1, y1)`` of the laid-out pattern in cm."""
    offsets, x = [], 0.0
    lows, highs = [], []
    for panel in pattern.panels:
        pts = pattern.to_cm(np.concatenate(panel.outlines))
        offsets.append(x - pts[:, 0].min())
        x += pts[:, 0].max() - pts[:, 0].min() + gap_cm
        lows.append(pts[:, 1].min())
        highs.append(pts[:, 1].max())
    return offsets, (0.0, min(lows), x - gap_cm, max(highs))


def pattern_svg(pattern: Pattern) -> str:
    """The pattern as SVG at real size (1 user unit = 1 cm): panels side by side (front left), outlines
    in black, seams coloured by label and named along them, a grain line per panel, and a legend."""
    margin, legend_h = 4.0, 4.0 + 2.5 * max(len(pattern.seams), 1)
    offsets, (x0, y0, x1, y1) = panel_offsets(pattern)
    width, height = x1 - x0 + 2 * margin, y1 - y0 + 2 * margin + legend_h
    labels = [s.label for s in pattern.seams]

    def xy(pts: np.ndarray, dx: float) -> str:
        return " ".join(f"{x + dx - x0 + margin:.2f},{y1 - y + margin:.2f}" for x, y in pts)

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.2f}cm" height="{height:.2f}cm" '
           f'viewBox="0 0 {width:.2f} {height:.2f}">',
           f"<title>{escape(pattern.category)} sewing pattern, 1 unit = 1 cm</title>",
           '<defs><marker id="arrow" viewBox="0 0 10 10" refX="5" refY="5" markerWidth="4" markerHeight="4" '
           'orient="auto-start-reverse"><path d="M 0 0 L 10 5 L 0 10 z" fill="#444"/></marker></defs>']
    for panel, dx in zip(pattern.panels, offsets):
        out.append(f'<g id="panel-{panel.name}" class="panel">')
        for o, (outline, segs) in enumerate(zip(panel.outlines, panel.segments)):
            fill = "#f4efe6" if signed_area(outline) > 0 else "#ffffff"  # a hole is clockwise
            out.append(f'<polygon class="outline" data-outline="{o}" points="{xy(pattern.to_cm(outline), dx)}" '
                       f'fill="{fill}" stroke="#000" stroke-width="0.15"/>')
            for s in segs:
                if s.label is None:
                    continue
                pts = pattern.to_cm(segment_points(outline, s))
                colour = seam_colour(labels, s.label)
                out.append(f'<polyline class="seam" data-label="{escape(s.label)}" points="{xy(pts, dx)}" '
                           f'fill="none" stroke="{colour}" stroke-width="0.6"/>')
                mid = pts[len(pts) // 2]
                out.append(f'<text class="seam-label" x="{mid[0] + dx - x0 + margin:.2f}" '
                           f'y="{y1 - mid[1] + margin:.2f}" font-size="1.6" fill="{colour}" '
                           f'text-anchor="middle">{escape(s.label)}</text>')
        g = grain_line(pattern, panel)
        out.append(f'<polyline class="grain-line" points="{xy(g, dx)}" stroke="#444" stroke-width="0.2" '
                   'marker-start="url(#arrow)" marker-end="url(#arrow)"/>')
        centre = g.mean(0)
        out.append(f'<text class="panel-name" x="{centre[0] + dx - x0 + margin + 1:.2f}" '
                   f'y="{y1 - centre[1] + margin:.2f}" font-size="2.5">{panel.name} '
                   f'({panel.area_uv * (pattern.scale * 100) ** 2:.0f} cm²)</text>')
        out.append("</g>")
    ly = y1 - y0 + 2 * margin + 2.0
    out.append('<g id="legend" class="legend">')
    out.append(f'<text x="{margin:.2f}" y="{ly:.2f}" font-size="1.8">seams (scale {pattern.scale:g} m per UV unit; '
               f'grain line along the garment length)</text>')
    for k, label in enumerate(sorted(set(labels))):
        y = ly + 2.5 * (k + 1)
        colour = seam_colour(labels, label)
        out.append(f'<line x1="{margin:.2f}" y1="{y - 0.5:.2f}" x2="{margin + 4:.2f}" y2="{y - 0.5:.2f}" '
                   f'stroke="{colour}" stroke-width="0.6"/>')
        out.append(f'<text x="{margin + 5:.2f}" y="{y:.2f}" font-size="1.8">{escape(label)}</text>')
    out += ["</g>", "</svg>"]
    return "\n".join(out) + "\n"


_NUMBER_LIST = re.compile(r"\[\s*([-+0-9.eE]+(?:\s*,\s*[-+0-9.eE]+)*)\s*\]")
"""A JSON list of numbers only (written on one line)."""


def write_pattern(pattern: Pattern, folder: Path) -> None:
    """Write ``pattern.json`` and ``pattern.svg`` into ``folder``."""
    text = json.dumps(pattern_json(pattern), indent=1)
    text = _NUMBER_LIST.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text)
    (folder / "pattern.json").write_text(text + "\n")
    (folder / "pattern.svg").write_text(pattern_svg(pattern), encoding="utf-8")
