"""Exact 2D signed distance and nearest-boundary labels of sewing-pattern panels.

These are the training targets of the Implicit Sewing Pattern (ISP) pattern network
``(s, l) = I(u, z)`` (paper Eq. (pattern)): ``s`` is the signed distance of a UV point ``u`` to the
panel boundary (negative inside, the paper's sign) and ``l`` the label of the nearest boundary edge.

A *panel* is a list of closed polygons in the UV square ``[-1, 1]^2`` (see ``docs/conventions.md``).
Polygon ``k`` is a ``(K, 2)`` float array of vertices (either orientation; the last vertex is *not*
a repeat of the first, although a repeat is tolerated) and, optionally, a ``(K,)`` integer array of
edge labels: label ``j`` belongs to the edge from vertex ``j`` to vertex ``(j + 1) % K``. Inside is
decided by the even-odd rule over all polygons of the panel, so disjoint pieces and holes both work.

Everything is computed with torch (CPU friendly, vectorised, chunked to bound memory); numpy inputs
give numpy outputs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

__all__ = [
    "PanelShape",
    "as_panel",
    "cell_centres",
    "grid_nodes",
    "panel_edges",
    "panels_from_pattern",
    "pattern_label_names",
    "polygon_sdf",
    "polygon_sdf_and_label",
    "rasterise_panel",
    "sample_boundary",
]

# Number of (point, edge) pairs processed at once; bounds peak memory to ~100 MB.
_CHUNK_PAIRS = 2_000_000


@dataclass(frozen=True)
class PanelShape:
    """One sewing-pattern panel as plain arrays.

    Attributes:
        polygons: closed polygons, each ``(K_k, 2) float`` in UV ``[-1, 1]^2``.
        labels: per-edge integer labels, each ``(K_k,) int64``; edge ``j`` runs from vertex ``j`` to
            vertex ``(j + 1) % K_k``. ``None`` means every edge has label 0.
    """

    polygons: tuple[np.ndarray, ...]
    labels: tuple[np.ndarray, ...] | None = None

    def __post_init__(self) -> None:
        polys = tuple(np.asarray(p, dtype=np.float64) for p in self.polygons)
        for k, p in enumerate(polys):
            if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
                raise ValueError(f"PanelShape: polygon {k} must be (K>=3, 2), got {p.shape}")
        object.__setattr__(self, "polygons", polys)
        if self.labels is not None:
            labs = tuple(np.asarray(lab, dtype=np.int64).reshape(-1) for lab in self.labels)
            if len(labs) != len(polys):
                raise ValueError(
                    f"PanelShape: {len(polys)} polygons but {len(labs)} label arrays")
            for k, (p, lab) in enumerate(zip(polys, labs)):
                if lab.shape[0] != p.shape[0]:
                    raise ValueError(
                        f"PanelShape: polygon {k} has {p.shape[0]} edges but {lab.shape[0]} labels")
            object.__setattr__(self, "labels", labs)


def panel_edges(panel: PanelShape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flattens a panel into its boundary edges.

    Args:
        panel: the panel.

    Returns:
        ``(a, b, labels)``: edge start points ``(E, 2) float64``, end points ``(E, 2) float64`` and
        labels ``(E,) int64``. Zero-length edges (a repeated closing vertex) are dropped.
    """
    starts, ends, labs = [], [], []
    for k, poly in enumerate(panel.polygons):
        starts.append(poly)
        ends.append(np.roll(poly, -1, axis=0))
        labs.append(panel.labels[k] if panel.labels is not None
                    else np.zeros(len(poly), dtype=np.int64))
    a = np.concatenate(starts)
    b = np.concatenate(ends)
    lab = np.concatenate(labs)
    keep = np.sum((b - a) ** 2, axis=1) > 1e-24
    return a[keep], b[keep], lab[keep]


def polygon_sdf_and_label(points, panel: PanelShape):
    """Signed distance to a panel's boundary and the label of the nearest boundary edge.

    Args:
        points: UV points ``(N, 2)``, numpy array or torch tensor.
        panel: the panel (closed polygons plus edge labels).

    Returns:
        ``(sdf, label)``: ``sdf (N,)`` float (negative inside, even-odd rule), ``label (N,) int64``
        the label of the nearest edge (ties at corners go to the lower edge index). Same array type
        as ``points`` (torch in float32/float64 as given; numpy in float64).
    """
    is_numpy = not isinstance(points, torch.Tensor)
    pts = torch.as_tensor(np.asarray(points, dtype=np.float64)) if is_numpy else points
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"polygon_sdf_and_label: points must be (N, 2), got {tuple(pts.shape)}")
    a_np, b_np, lab_np = panel_edges(panel)
    dtype = pts.dtype if pts.is_floating_point() else torch.float64
    pts = pts.to(dtype)
    a = torch.as_tensor(a_np, dtype=dtype, device=pts.device)
    b = torch.as_tensor(b_np, dtype=dtype, device=pts.device)
    lab = torch.as_tensor(lab_np, device=pts.device)
    e = b - a                                       # (E, 2)
    ee = (e * e).sum(-1)                            # (E,)
    n = pts.shape[0]
    sdf = torch.empty(n, dtype=dtype, device=pts.device)
    label = torch.empty(n, dtype=torch.int64, device=pts.device)
    chunk = max(1, _CHUNK_PAIRS // max(1, a.shape[0]))
    for s in range(0, n, chunk):
        p = pts[s:s + chunk]                        # (C, 2)
        d = p[:, None, :] - a[None]                 # (C, E, 2)
        t = ((d * e[None]).sum(-1) / ee[None]).clamp(0.0, 1.0)
        r = d - t[..., None] * e[None]
        dist2 = (r * r).sum(-1)                     # (C, E)
        dmin, idx = dist2.min(dim=1)
        # Even-odd crossing test along +u from each point.
        py = p[:, 1:2]
        straddle = (a[None, :, 1] > py) != (b[None, :, 1] > py)
        denom = torch.where(straddle, e[None, :, 1], torch.ones_like(e[None, :, 1]))
        x_cross = a[None, :, 0] + (py - a[None, :, 1]) * e[None, :, 0] / denom
        crossings = (straddle & (p[:, 0:1] < x_cross)).sum(dim=1)
        inside = (crossings % 2) == 1
        dist = dmin.sqrt()
        sdf[s:s + chunk] = torch.where(inside, -dist, dist)
        label[s:s + chunk] = lab[idx]
    if is_numpy:
        return sdf.numpy(), label.numpy()
    return sdf, label


def polygon_sdf(points, panel: PanelShape):
    """Signed distance to a panel's boundary (negative inside).

    Args:
        points: UV points ``(N, 2)``, numpy array or torch tensor.
        panel: the panel.

    Returns:
        ``(N,)`` signed distances, same array type as ``points``.
    """
    return polygon_sdf_and_label(points, panel)[0]


def cell_centres(resolution: int) -> np.ndarray:
    """Cell centres of an ``R x R`` UV map (conventions.md, UV position maps).

    Args:
        resolution: ``R``.

    Returns:
        ``(R, R, 2) float64`` with ``[i, j] = (u, v) = (-1 + (j + .5) 2/R, 1 - (i + .5) 2/R)``.
    """
    c = -1.0 + (np.arange(resolution) + 0.5) * 2.0 / resolution
    u, v = np.meshgrid(c, -c)
    return np.stack([u, v], axis=-1)


def grid_nodes(cells: int) -> np.ndarray:
    """Nodes of a regular grid of ``cells x cells`` squares covering ``[-1, 1]^2``.

    Args:
        cells: number of cells per side ``G``; the node spacing is ``2 / G``.

    Returns:
        ``(G + 1, G + 1, 2) float64`` with ``[i, j] = (-1 + 2 j / G, 1 - 2 i / G)`` (row 0 on top).
    """
    c = -1.0 + np.arange(cells + 1) * 2.0 / cells
    u, v = np.meshgrid(c, -c)
    return np.stack([u, v], axis=-1)


def rasterise_panel(panel: PanelShape, resolution: int) -> np.ndarray:
    """Panel mask on the cell centres of an ``R x R`` UV map.

    Args:
        panel: the panel.
        resolution: ``R``.

    Returns:
        ``(R, R) bool``, true where the cell centre is inside the panel (``s <= 0``).
    """
    uv = cell_centres(resolution).reshape(-1, 2)
    return (polygon_sdf(uv, panel) <= 0.0).reshape(resolution, resolution)


def sample_boundary(panel: PanelShape, count: int, rng: np.random.Generator) -> np.ndarray:
    """Points drawn uniformly by arc length on a panel's boundary.

    Args:
        panel: the panel.
        count: number of points ``N``.
        rng: random generator.

    Returns:
        ``(N, 2) float64`` boundary points.
    """
    a, b, _ = panel_edges(panel)
    length = np.linalg.norm(b - a, axis=1)
    edge = rng.choice(len(a), size=count, p=length / length.sum())
    t = rng.random(count)[:, None]
    return a[edge] + t * (b[edge] - a[edge])


def as_panel(polygons: Sequence[np.ndarray] | PanelShape,
             labels: Sequence[np.ndarray] | None = None) -> PanelShape:
    """Builds a :class:`PanelShape` from plain arrays (or returns one unchanged).

    Args:
        polygons: list of ``(K, 2)`` polygons, or a ``PanelShape``.
        labels: optional list of ``(K,)`` edge labels.

    Returns:
        The panel.
    """
    if isinstance(polygons, PanelShape):
        return polygons
    return PanelShape(tuple(polygons), None if labels is None else tuple(labels))


def pattern_label_names(patterns: Sequence) -> tuple[str, ...]:
    """Sorted boundary-label vocabulary of some ``dmap.synth.patterns.Pattern`` objects.

    Args:
        patterns: patterns (anything with ``panels`` = two tuples of outlines of labelled segments).

    Returns:
        The sorted label names; their positions are the integer labels of :func:`panels_from_pattern`.
    """
    names = {seg.label for p in patterns for panel in p.panels for o in panel for seg in o.segments}
    return tuple(sorted(names))


def panels_from_pattern(pattern, label_names: Sequence[str]) -> tuple[PanelShape, PanelShape]:
    """Front and back :class:`PanelShape` of a ``dmap.synth.patterns.Pattern``.

    Each outline becomes one polygon (``Outline.points()``); the edges of a segment's polyline take
    the segment's label index in ``label_names``.

    Args:
        pattern: the pattern (duck-typed: ``panels[side][k].segments[j].label / .points``).
        label_names: label vocabulary (for example :func:`pattern_label_names` of the dataset).

    Returns:
        ``(front, back)``.

    Raises:
        ValueError: a segment label is not in ``label_names``.
    """
    index = {n: i for i, n in enumerate(label_names)}
    out = []
    for panel in pattern.panels:
        polys, labs = [], []
        for outline in panel:
            pts, lab = [], []
            for seg in outline.segments:
                if seg.label not in index:
                    raise ValueError(f"panels_from_pattern: label {seg.label!r} is not in "
                                     f"label_names {tuple(label_names)}")
                p = np.asarray(seg.points, dtype=np.float64)[:-1]
                pts.append(p)
                lab.append(np.full(len(p), index[seg.label], dtype=np.int64))
            polys.append(np.concatenate(pts))
            labs.append(np.concatenate(lab))
        out.append(PanelShape(tuple(polys), tuple(labs)))
    return out[0], out[1]
