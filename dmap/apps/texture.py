"""Texture editing on the sewing-pattern panels of a reconstruction (paper Sec. 5.4).

A ``dmap-reconstruct`` run folder holds the garment with its pattern as texture coordinates
(``garment.obj``: panel ``(u, v)`` in the texture square, front left, back right) and the pattern
at real size (``pattern.json``). This module lays both panels out on a **panel canvas** at true
size, a chosen number of pixels per centimetre of fabric, and maps an image on that canvas back to
the garment through its panel UVs:

* :func:`layout` draws the empty canvas to paint on (outlines, seams coloured and named by their
  label, grain lines, panel names, a 10 cm scale bar) with its geometry (:class:`Canvas`);
* :func:`apply` takes an image painted on that canvas (any resolution with the canvas's aspect;
  it is resampled to the canvas) or a tile repeated over the panels at ``tile_cm`` centimetres of
  fabric per tile, and gives the garment new texture coordinates: the canvas position of each
  panel vertex (a seam vertex keeps one per panel);
* :func:`write_textured` writes the textured OBJ + MTL + PNG and a GLB with the texture embedded,
  atomically; :func:`render_preview` renders the textured garment front and back.

**The canvas** (``docs/texture.md``). A point at panel ``(u, v)`` lies ``(u, v) * s`` metres of
fabric from the pattern origin (``s = scale_m_per_uv``). On the canvas the front panel is on the
left and the back panel ``gap_cm`` to its right, ``margin_cm`` around both, ``v`` up, each panel
**seen from outside** by default (``back_view=outside``): the back panel is mirrored left to right
relative to ``pattern.svg`` (which draws it as seen through the front), so that what is painted on
it reads the right way round on the back of the garment. ``back_view=as_pattern`` draws it as
``pattern.svg`` does. A panel's pixel position is, with ``k = s * 100 * px_per_cm`` pixels per UV
unit and the panel's ``origin_px`` and ``x_sign`` (+1, or -1 for the mirrored back)::

    x_px = origin_px[0] + x_sign * u * k        y_px = origin_px[1] - v * k

(continuous pixel coordinates, ``(0, 0)`` the top-left corner of the image, pixel centres at
``j + 0.5``), and its texture coordinate ``(x_px / W, 1 - y_px / H)``. The sidecar JSON of the
layout records these numbers.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from dmap._settings import Choice, as_choice, check_range
from dmap.errors import ConfigError, InputError
from dmap.types import GarmentMeshData

__all__ = [
    "ASPECT_TOLERANCE",
    "BackView",
    "Canvas",
    "CanvasSettings",
    "Layout",
    "ReconstructionRun",
    "TexturedGarment",
    "apply",
    "canvas_for",
    "canvas_from_json",
    "layout",
    "load_run",
    "read_image",
    "render_preview",
    "write_layout",
    "write_textured",
]

LAYOUT_FORMAT = "dmap-texture-layout"
"""The ``format`` of a layout's sidecar JSON."""

LAYOUT_VERSION = 1

ASPECT_TOLERANCE = 0.01
"""A painted image is accepted when its aspect (width / height) is within this part of the canvas's."""

MAX_CANVAS_PX = 16384
"""The largest canvas side in pixels (GPUs and glTF viewers refuse larger textures)."""

MIN_TILE_PX = 4.0
"""A tile must cover at least this many canvas pixels across."""

PANEL_NAMES = ("front", "back")
PANEL_SIDES = (1, -1)
_FILL = (244, 239, 230)  # the panels on the layout (RGB), as in pattern.svg
_BACKGROUND = (255, 255, 255)


class BackView(Choice):
    """How the back panel is drawn on the canvas."""

    outside = "outside"  # seen from behind (its outer face up): mirrored relative to pattern.svg
    as_pattern = "as_pattern"  # as pattern.svg draws it: seen through the front


@dataclass
class CanvasSettings:
    """The panel canvas (module docstring).

    Attributes:
        px_per_cm: resolution, pixels per centimetre of fabric.
        gap_cm: space between the front and the back panel (cm).
        margin_cm: space around the panels (cm).
        back_view: ``outside`` (the back panel seen from behind, so a painting reads right on the
            garment) or ``as_pattern`` (as ``pattern.svg`` draws it).
    """

    px_per_cm: float = 10.0
    gap_cm: float = 10.0
    margin_cm: float = 4.0
    back_view: BackView = BackView.outside

    def __post_init__(self) -> None:
        self.back_view = as_choice(BackView, self.back_view, "canvas.back_view")
        check_range("canvas.px_per_cm", self.px_per_cm, 0.0, low_open=True)
        check_range("canvas.gap_cm", self.gap_cm, 0.0)
        check_range("canvas.margin_cm", self.margin_cm, 0.0)


@dataclass(frozen=True)
class ReconstructionRun:
    """What texture editing reads from a ``dmap-reconstruct`` run folder.

    Attributes:
        folder: the run folder.
        category: garment category.
        scale_m_per_uv: metres of fabric per UV unit (``pattern.json``).
        pattern: the content of ``pattern.json`` (``docs/outputs.md``).
        garment: G from ``garment.obj`` (panel UVs decoded from its ``vt``).
        rest: G_rest from ``garment_rest.obj``, or ``None`` when the folder has none.
        body_vertices: ``(Vb, 3)`` float body vertices from ``body.ply``, or ``None``.
        body_faces: ``(Fb, 3)`` int body faces, or ``None``.
    """

    folder: Path
    category: str
    scale_m_per_uv: float
    pattern: Mapping[str, Any]
    garment: GarmentMeshData
    rest: GarmentMeshData | None
    body_vertices: np.ndarray | None = None
    body_faces: np.ndarray | None = None

    def meshes(self) -> dict[str, GarmentMeshData]:
        """``{"garment": G, "garment_rest": G_rest}`` (the rest garment when there is one)."""
        return {"garment": self.garment, **({} if self.rest is None else {"garment_rest": self.rest})}


def _older(path: Path, what: str) -> InputError:
    return InputError(f"{path} {what}: it was not written by this version of dmap-reconstruct; "
                      f"rerun dmap-reconstruct output_dir={path.parent}")


def _read_pattern_obj(path: Path, category: str) -> GarmentMeshData:
    """A garment from an OBJ written by ``dmap.io.write_obj_with_pattern``: ``v`` welded vertices,
    ``vt`` the pattern (front panel in the left half of the texture square, back in the right), ``f
    v/vt`` triangles (each in one panel).

    Raises:
        InputError: the file is not such an OBJ.
    """
    v, vt, f = [], [], []
    for line in path.read_text(errors="replace").splitlines():
        head, _, rest = line.partition(" ")
        if head == "v":
            v.append(rest.split()[:3])
        elif head == "vt":
            vt.append(rest.split()[:2])
        elif head == "f":
            corners = rest.split()
            if len(corners) != 3:
                raise _older(path, f"has a face with {len(corners)} corners (dmap writes triangles)")
            pairs = [c.split("/") for c in corners]
            if any(len(p) < 2 or not p[1] for p in pairs):
                raise _older(path, "has faces without texture coordinates (f v/vt)")
            f.append([int(p[0]) for p in pairs] + [int(p[1]) for p in pairs])
    if not v or not f:
        raise InputError(f"{path} holds no mesh (no v or f lines); rerun dmap-reconstruct output_dir={path.parent}")
    if not vt:
        raise _older(path, "has no texture coordinates (vt)")
    try:
        vertices = np.asarray(v, np.float64)
        tex = np.asarray(vt, np.float64)
    except ValueError:
        raise InputError(f"{path} has malformed v or vt lines; "
                         f"rerun dmap-reconstruct output_dir={path.parent}") from None
    idx = np.asarray(f, np.int64) - 1
    mesh_faces, faces = idx[:, :3], idx[:, 3:]
    if mesh_faces.min() < 0 or mesh_faces.max() >= len(vertices) or faces.min() < 0 or faces.max() >= len(tex):
        raise InputError(f"{path} has face indices out of range; rerun dmap-reconstruct output_dir={path.parent}")
    vop = np.full(len(tex), -1, np.int64)
    vop[faces.ravel()] = mesh_faces.ravel()
    if np.any(vop[faces] != mesh_faces):
        raise _older(path, "uses one texture coordinate with two vertices (dmap writes one vt per panel vertex)")
    # a face lies in one panel: the front in the left half of the texture square, the back in the right
    face_front = tex[faces, 0].mean(axis=1) < 0.5
    front = tex[:, 0] < 0.5
    front[faces[face_front].ravel()] = True
    front[faces[~face_front].ravel()] = False
    side = np.where(front, 1, -1).astype(np.int8)
    u = np.where(front, tex[:, 0], tex[:, 0] - 0.5) * 4.0 - 1.0
    panel_uv = np.stack([u, tex[:, 1] * 2.0 - 1.0], axis=1)
    vop[vop < 0] = 0  # a texture coordinate no face uses
    try:
        return GarmentMeshData(category, vertices.astype(np.float32), panel_uv.astype(np.float32), side, faces, vop)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _check_pattern(path: Path, pattern: Any) -> None:
    """Raise an :class:`InputError` unless ``pattern`` has what the layout draws."""
    if not isinstance(pattern, Mapping):
        raise _older(path, "is not a pattern (a JSON object)")
    for key in ("category", "scale_m_per_uv", "panels", "seams"):
        if key not in pattern:
            raise _older(path, f"has no '{key}'")
    names = [p.get("name") for p in pattern["panels"]] if isinstance(pattern["panels"], list) else None
    if names != list(PANEL_NAMES):
        raise _older(path, f"has panels {names}, not {list(PANEL_NAMES)}")
    for panel in pattern["panels"]:
        if "grain_line_cm" not in panel or "outlines" not in panel:
            raise _older(path, f"has no grain line or outlines for the {panel['name']} panel")
        for outline in panel["outlines"]:
            if "uv" not in outline or "segments" not in outline:
                raise _older(path, f"has an outline of the {panel['name']} panel without 'uv' or 'segments'")
    if not float(pattern["scale_m_per_uv"]) > 0:
        raise _older(path, f"has scale_m_per_uv={pattern['scale_m_per_uv']}")


def load_run(folder: str | os.PathLike) -> ReconstructionRun:
    """Read a ``dmap-reconstruct`` run folder: ``garment.obj`` and ``pattern.json`` (required),
    ``garment_rest.obj`` and ``body.ply`` (when there).

    Raises:
        InputError: the folder or one of the two required files is missing, unreadable, or from
            another version of dmap (one line saying to run ``dmap-reconstruct``).
    """
    run = Path(folder)
    if not run.is_dir():
        raise InputError(f"run folder {run} does not exist; give run=<an output folder of dmap-reconstruct>")
    for name in ("garment.obj", "pattern.json"):
        if not (run / name).is_file():
            raise InputError(f"run folder {run} has no {name}; run dmap-reconstruct output_dir={run} first")
    try:
        pattern = json.loads((run / "pattern.json").read_text())
    except (ValueError, UnicodeDecodeError):
        raise InputError(f"{run / 'pattern.json'} is not JSON; rerun dmap-reconstruct output_dir={run}") from None
    _check_pattern(run / "pattern.json", pattern)
    category = str(pattern["category"])
    from dmap.types import CATEGORIES

    if category not in CATEGORIES:
        raise _older(run / "pattern.json", f"has category {category!r} (known: {', '.join(CATEGORIES)})")
    garment = _read_pattern_obj(run / "garment.obj", category)
    rest = _read_pattern_obj(run / "garment_rest.obj", category) if (run / "garment_rest.obj").is_file() else None
    body_v = body_f = None
    if (run / "body.ply").is_file():
        import trimesh

        try:
            body = trimesh.load(run / "body.ply", process=False, force="mesh")
            body_v, body_f = np.asarray(body.vertices, np.float64), np.asarray(body.faces, np.int64)
        except Exception as exc:  # trimesh raises many kinds for a damaged file
            raise InputError(f"cannot read {run / 'body.ply'} ({type(exc).__name__}); "
                             f"rerun dmap-reconstruct output_dir={run}") from None
    return ReconstructionRun(run, category, float(pattern["scale_m_per_uv"]), pattern, garment, rest, body_v, body_f)


def _as_run(run: ReconstructionRun | str | os.PathLike) -> ReconstructionRun:
    return run if isinstance(run, ReconstructionRun) else load_run(run)


@dataclass(frozen=True)
class Canvas:
    """The geometry of a panel canvas (module docstring).

    Attributes:
        width: ``W``, pixels.
        height: ``H``, pixels.
        px_per_cm: pixels per centimetre of fabric.
        scale_m_per_uv: metres of fabric per UV unit.
        origins_px: ``(2, 2)`` float, the pixel position ``(x, y)`` of panel UV ``(0, 0)``; row 0
            front, row 1 back.
        x_signs: ``(2,)`` +1 or -1: the direction of ``u`` on the canvas per panel (-1: mirrored).
        split_px: the x (pixels) halfway between the panels: left of it is the front's region.
        settings: the settings it was made with.
        category: garment category.
    """

    width: int
    height: int
    px_per_cm: float
    scale_m_per_uv: float
    origins_px: np.ndarray
    x_signs: tuple[int, int]
    split_px: float
    settings: CanvasSettings
    category: str

    @property
    def px_per_uv(self) -> float:
        """Pixels per UV unit, ``k = scale_m_per_uv * 100 * px_per_cm``."""
        return self.scale_m_per_uv * 100.0 * self.px_per_cm

    @property
    def aspect(self) -> float:
        """``W / H``."""
        return self.width / self.height

    def pixels(self, panel_uv: np.ndarray, panel_side: np.ndarray) -> np.ndarray:
        """``(N, 2)`` float canvas pixel positions ``(x, y)`` of panel points ``(N, 2)`` with their
        sides ``(N,)`` (+1 front, -1 back)."""
        uv = np.asarray(panel_uv, np.float64)
        back = np.asarray(panel_side) < 0
        origin = np.where(back[:, None], self.origins_px[1], self.origins_px[0])
        sign = np.where(back, self.x_signs[1], self.x_signs[0])
        k = self.px_per_uv
        return np.stack([origin[:, 0] + sign * uv[:, 0] * k, origin[:, 1] - uv[:, 1] * k], axis=1)

    def pixels_of_cm(self, cm: np.ndarray, side: int) -> np.ndarray:
        """``(N, 2)`` canvas pixels of points ``(N, 2)`` given in pattern cm (``pattern.json``)."""
        uv = np.asarray(cm, np.float64) / (self.scale_m_per_uv * 100.0)
        return self.pixels(uv, np.full(len(uv), side))

    def texcoords(self, panel_uv: np.ndarray, panel_side: np.ndarray) -> np.ndarray:
        """``(N, 2)`` float32 texture coordinates ``(x_px / W, 1 - y_px / H)`` (OBJ's and trimesh's
        convention: ``(0, 0)`` the bottom-left corner of the texture)."""
        px = self.pixels(panel_uv, panel_side)
        return np.stack([px[:, 0] / self.width, 1.0 - px[:, 1] / self.height], axis=1).astype(np.float32)

    def fabric_cm(self) -> tuple[np.ndarray, np.ndarray]:
        """Where each canvas pixel centre lies on the fabric: ``(H, W)`` int8 panel side (the front
        left of :attr:`split_px`) and ``(H, W, 2)`` float ``(x, y)`` in cm on that panel as seen on
        the canvas (``x`` right, ``y`` up; origin at panel UV ``(0, 0)``)."""
        xs = np.arange(self.width) + 0.5
        ys = np.arange(self.height) + 0.5
        back = xs >= self.split_px
        side = np.where(back, -1, 1).astype(np.int8)
        ox = np.where(back, self.origins_px[1, 0], self.origins_px[0, 0])
        oy = np.where(back, self.origins_px[1, 1], self.origins_px[0, 1])
        x_cm = (xs - ox) / self.px_per_cm
        y_cm = (oy[None, :] - ys[:, None]) / self.px_per_cm
        cm = np.stack(np.broadcast_arrays(x_cm[None, :], y_cm), axis=-1)
        return np.broadcast_to(side, (self.height, self.width)).copy(), cm

    def to_json(self) -> dict[str, Any]:
        """The sidecar of a layout (``docs/texture.md``)."""
        return {
            "format": LAYOUT_FORMAT, "version": LAYOUT_VERSION, "category": self.category,
            "width_px": self.width, "height_px": self.height, "px_per_cm": self.px_per_cm,
            "scale_m_per_uv": self.scale_m_per_uv, "px_per_uv": self.px_per_uv,
            "gap_cm": self.settings.gap_cm, "margin_cm": self.settings.margin_cm,
            "back_view": self.settings.back_view.value, "split_px": round(self.split_px, 4),
            "panels": [{"name": name, "side": side, "origin_px": np.round(self.origins_px[p], 4).tolist(),
                        "x_sign": self.x_signs[p]}
                       for p, (name, side) in enumerate(zip(PANEL_NAMES, PANEL_SIDES))],
            "mapping": "x_px = origin_px[0] + x_sign * u * px_per_uv; y_px = origin_px[1] - v * px_per_uv; "
                       "texture (s, t) = (x_px / width_px, 1 - y_px / height_px); pixel (0, 0) is the "
                       "top-left corner",
        }


def _panel_extent(run: ReconstructionRun, p: int) -> np.ndarray:
    """``(N, 2)`` UV points that the canvas must hold for panel ``p``: its outlines and the panel
    vertices of every mesh (a speck the pattern leaves out still gets texture coordinates)."""
    pts = [np.asarray(o["uv"], np.float64).reshape(-1, 2) for o in run.pattern["panels"][p]["outlines"]]
    for mesh in run.meshes().values():
        pts.append(np.asarray(mesh.panel_uv, np.float64)[np.asarray(mesh.panel_side) == PANEL_SIDES[p]])
    pts = np.concatenate(pts)
    if len(pts) == 0:
        raise _older(run.folder / "pattern.json", f"has an empty {PANEL_NAMES[p]} panel")
    return pts


def canvas_for(run: ReconstructionRun | str | os.PathLike, settings: CanvasSettings | None = None) -> Canvas:
    """The panel canvas of a run (module docstring).

    Raises:
        InputError: the run folder cannot be read (:func:`load_run`).
        ConfigError: the canvas would exceed :data:`MAX_CANVAS_PX` pixels on a side.
    """
    run = _as_run(run)
    s = dataclasses.replace(settings) if settings is not None else CanvasSettings()  # the canvas keeps its own
    k_cm = run.scale_m_per_uv * 100.0
    signs = (1, -1 if s.back_view == BackView.outside else 1)
    extents = []
    for p in range(2):
        pts = _panel_extent(run, p) * k_cm
        x = signs[p] * pts[:, 0]
        extents.append((x.min(), x.max(), pts[:, 1].min(), pts[:, 1].max()))
    widths = [e[1] - e[0] for e in extents]
    top = max(e[3] for e in extents)
    bottom = min(e[2] for e in extents)
    left = [s.margin_cm, s.margin_cm + widths[0] + s.gap_cm]  # canvas cm of each panel's left edge
    width_cm = 2 * s.margin_cm + widths[0] + s.gap_cm + widths[1]
    height_cm = 2 * s.margin_cm + top - bottom
    W, H = math.ceil(width_cm * s.px_per_cm - 1e-6), math.ceil(height_cm * s.px_per_cm - 1e-6)
    if max(W, H) > MAX_CANVAS_PX:
        raise ConfigError(f"canvas.px_per_cm={s.px_per_cm:g} makes a {W} x {H} pixel canvas for this "
                          f"{width_cm:.0f} x {height_cm:.0f} cm pattern, over {MAX_CANVAS_PX}; lower canvas.px_per_cm")
    origins = np.array([[(left[p] - extents[p][0]) * s.px_per_cm, (s.margin_cm + top) * s.px_per_cm]
                        for p in range(2)])
    split = (s.margin_cm + widths[0] + 0.5 * s.gap_cm) * s.px_per_cm
    return Canvas(max(W, 1), max(H, 1), float(s.px_per_cm), run.scale_m_per_uv, origins, signs, split, s,
                  run.category)


def canvas_from_json(data: Mapping[str, Any], source: str = "layout") -> Canvas:
    """A :class:`Canvas` from a layout's sidecar (:meth:`Canvas.to_json`).

    Raises:
        InputError: ``data`` is not a layout sidecar of this version.
    """
    if not isinstance(data, Mapping) or data.get("format") != LAYOUT_FORMAT:
        raise InputError(f"{source} is not a layout sidecar of dmap-texture (no \"format\": \"{LAYOUT_FORMAT}\")")
    if data.get("version") != LAYOUT_VERSION:
        raise InputError(f"{source} is a layout of version {data.get('version')}, this dmap reads version "
                         f"{LAYOUT_VERSION}; rerun dmap-texture layout")
    try:
        settings = CanvasSettings(float(data["px_per_cm"]), float(data["gap_cm"]), float(data["margin_cm"]),
                                  data["back_view"])
        return Canvas(int(data["width_px"]), int(data["height_px"]), settings.px_per_cm,
                      float(data["scale_m_per_uv"]),
                      np.array([p["origin_px"] for p in data["panels"]], np.float64),
                      tuple(int(p["x_sign"]) for p in data["panels"]), float(data["split_px"]), settings,
                      str(data["category"]))
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(f"{source} is a damaged layout sidecar ({type(exc).__name__}: {exc}); "
                         "rerun dmap-texture layout") from None


def _same_canvas(a: Canvas, b: Canvas) -> bool:
    return (a.width, a.height, a.x_signs, a.category) == (b.width, b.height, b.x_signs, b.category) and \
        np.allclose(a.origins_px, b.origins_px, atol=1e-3) and math.isclose(a.px_per_uv, b.px_per_uv, rel_tol=1e-6)


# --- the layout ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """The empty canvas to paint on.

    Attributes:
        image: ``(H, W, 3)`` uint8 RGB.
        canvas: its geometry.
    """

    image: np.ndarray
    canvas: Canvas


def _rgb(hex_colour: str) -> tuple[int, int, int]:
    return tuple(int(hex_colour[k:k + 2], 16) for k in (1, 3, 5))  # type: ignore[return-value]


_SHIFT = 4  # fixed-point bits of OpenCV's drawing coordinates


def _fixed(px: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(px) * (1 << _SHIFT)).astype(np.int32)


def _text_size(text: str, height_px: float) -> tuple[float, float, int]:
    """Font scale, text width (px) and thickness of Hershey simplex text ``height_px`` tall."""
    import cv2

    (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 1.0, 1)
    scale = height_px / max(h, 1)
    return scale, w * scale, max(1, round(scale * 1.6))


def _put_text(img: np.ndarray, text: str, centre: np.ndarray, angle_deg: float, colour: tuple[int, int, int],
              height_px: float) -> None:
    """Draw ``text`` centred at ``centre`` (px), turned ``angle_deg`` counter-clockwise, into ``img``."""
    import cv2

    scale, width, thick = _text_size(text, height_px)
    pad = int(thick + 2)
    tw, th = int(math.ceil(width)) + 2 * pad, int(math.ceil(height_px * 1.5)) + 2 * pad
    side = int(math.ceil(math.hypot(tw, th))) + 2
    patch = np.zeros((side, side), np.uint8)
    org = (int((side - width) / 2), int((side + height_px) / 2))
    cv2.putText(patch, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, 255, thick, cv2.LINE_AA)
    rot = cv2.getRotationMatrix2D((side / 2, side / 2), angle_deg, 1.0)
    alpha = cv2.warpAffine(patch, rot, (side, side), flags=cv2.INTER_LINEAR).astype(np.float32) / 255.0
    x0, y0 = int(round(centre[0] - side / 2)), int(round(centre[1] - side / 2))
    xa, ya, xb, yb = max(x0, 0), max(y0, 0), min(x0 + side, img.shape[1]), min(y0 + side, img.shape[0])
    if xa >= xb or ya >= yb:
        return
    a = alpha[ya - y0:yb - y0, xa - x0:xb - x0, None]
    region = img[ya:yb, xa:xb].astype(np.float32)
    img[ya:yb, xa:xb] = np.round(region * (1 - a) + np.array(colour, np.float32) * a).astype(np.uint8)


def _reading_angle(direction: np.ndarray) -> float:
    """The counter-clockwise angle (degrees, in (-75, 105]) of text running along ``direction`` (image
    pixels, y down), turned so that it reads left to right or, near vertical, bottom to top."""
    angle = math.degrees(math.atan2(-direction[1], direction[0]))
    if angle > 105:
        angle -= 180
    elif angle <= -75:
        angle += 180
    return angle


def _panel_mask(canvas: Canvas, polygons: list[tuple[np.ndarray, bool]]) -> np.ndarray:
    """``(H, W)`` bool: inside the outer outlines (counter-clockwise in pattern space) and outside the
    holes of one panel, given as canvas pixel polygons with their pattern-space orientation."""
    import cv2

    outer = np.zeros((canvas.height, canvas.width), np.uint8)
    holes = np.zeros_like(outer)
    for poly, ccw in polygons:
        cv2.fillPoly(outer if ccw else holes, [_fixed(poly - 0.5)], 1, cv2.LINE_8, _SHIFT)
    return (outer > 0) & (holes == 0)


def _free_distance(occupied: np.ndarray, points: np.ndarray, normal: np.ndarray, start: float,
                   reach: float) -> tuple[float, bool]:
    """The smallest distance (px) from ``points`` along ``normal`` to an occupied pixel or the image
    edge, marching from ``start`` up to ``reach``, and whether that nearest obstacle is occupied
    (a panel) rather than the edge."""
    h, w = occupied.shape
    steps = np.arange(start, reach, 1.0)
    best, panel = reach, False
    for p in points:
        q = np.round(p[None] + steps[:, None] * normal[None]).astype(int)
        edge = (q[:, 0] < 0) | (q[:, 1] < 0) | (q[:, 0] >= w) | (q[:, 1] >= h)
        hit = edge.copy()
        hit[~edge] = occupied[q[~edge, 1], q[~edge, 0]]
        if hit.any() and steps[int(np.argmax(hit))] < best:
            best, panel = float(steps[int(np.argmax(hit))]), not bool(edge[int(np.argmax(hit))])
    return best, panel


def _seam_label(img: np.ndarray, occupied: np.ndarray, label: str, pts: np.ndarray, colour: tuple[int, int, int],
                ppc: float, line_px: float) -> None:
    """Write a seam's label along its middle, outside the panel, as large as the free space there
    allows (half of the space where another panel faces the seam: the seam across has a label too)."""
    _, width_per_px, _ = _text_size(label, 1.0)
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    height = float(np.clip(0.9 * length / max(width_per_px, 1e-6), 0.7 * ppc, 1.4 * ppc))
    mid = len(pts) // 2
    tangent = pts[min(mid + 1, len(pts) - 1)] - pts[max(mid - 1, 0)]
    normal = np.array([tangent[1], -tangent[0]]) / max(float(np.linalg.norm(tangent)), 1e-9)
    probe = np.round(pts[mid] + normal * (line_px + 2)).astype(int)
    if 0 <= probe[1] < occupied.shape[0] and 0 <= probe[0] < occupied.shape[1] and occupied[probe[1], probe[0]]:
        normal = -normal  # away from the panel
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    near = pts[np.abs(arc - arc[mid]) <= 0.5 * width_per_px * height]
    need = line_px + 1.3 * height + 2
    free, panel = _free_distance(occupied, near, normal, line_px + 1, 2 * need)
    room = 0.5 * free if panel else free  # a panel faces this seam across a gap: share the gap
    height = float(np.clip((room - line_px - 2) / 1.3, 0.5 * ppc, height))
    _put_text(img, label, pts[mid] + normal * (line_px + 0.7 * height + 1), _reading_angle(tangent), colour, height)


def _panel_name(img: np.ndarray, inside: np.ndarray, grain: np.ndarray, name: str, ppc: float) -> None:
    """Write the panel's name where it fits inside the panel, away from the grain line: horizontal
    if it can, else vertical, at most 2.2 cm tall."""
    import cv2

    free = inside.astype(np.uint8)
    cv2.line(free, tuple(_fixed(grain[0] - 0.5)), tuple(_fixed(grain[1] - 0.5)), 0, int(round(3 * ppc)), cv2.LINE_8,
             _SHIFT)
    height = 2.2 * ppc
    while height >= 0.6 * ppc:
        _, width, _ = _text_size(name, height)
        for angle, (kw, kh) in ((0.0, (width, 1.4 * height)), (90.0, (1.4 * height, width))):
            kernel = np.ones((max(1, int(math.ceil(kh))), max(1, int(math.ceil(kw)))), np.uint8)
            ok = cv2.erode(free, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
            if ok.any():
                dist = cv2.distanceTransform(ok, cv2.DIST_L2, 3)
                row, col = np.unravel_index(int(np.argmax(dist)), dist.shape)
                _put_text(img, name, np.array([col + 0.5, row + 0.5]), angle, (0, 0, 0), height)
                return
        height *= 0.8


def _scale_bar(img: np.ndarray, canvas: Canvas, note: str) -> None:
    """A 10 cm bar with 1 cm ticks and ``note`` beside it, in the bottom margin (when it has room)."""
    import cv2

    ppc = canvas.px_per_cm
    m = canvas.settings.margin_cm * ppc
    if m < 1.5 * ppc:
        return
    y = canvas.height - 0.45 * m
    x0 = max(canvas.settings.margin_cm, 1.0) * ppc
    cv2.line(img, tuple(_fixed(np.array([x0, y]))), tuple(_fixed(np.array([x0 + 10 * ppc, y]))), (0, 0, 0),
             max(1, round(0.15 * ppc)), cv2.LINE_AA, _SHIFT)
    for t in range(11):
        tick = (0.5 if t % 5 else 0.9) * ppc
        cv2.line(img, tuple(_fixed(np.array([x0 + t * ppc, y]))), tuple(_fixed(np.array([x0 + t * ppc, y - tick]))),
                 (0, 0, 0), max(1, round(0.1 * ppc)), cv2.LINE_AA, _SHIFT)
    th = min(1.0 * ppc, 0.4 * m)
    _, tw, _ = _text_size(note, th)
    _put_text(img, note, np.array([x0 + 10.8 * ppc + tw / 2, y - 0.4 * th]), 0.0, (0, 0, 0), th)


def layout(run: ReconstructionRun | str | os.PathLike, settings: CanvasSettings | None = None) -> Layout:
    """The empty panel canvas of a run to paint on (module docstring).

    Drawn: each panel filled light beige with its outline in black and its sewn segments in their
    seam label's colour (``dmap.output.pattern.seam_colour``, the colours of ``pattern.svg``), all
    lying just *outside* the panel so that an unpainted canvas leaves no line on the garment; each
    seam's label written along it outside the panel; the grain line (arrows at both ends) and the
    panel's name and area inside it; a 10 cm scale bar in the bottom margin.

    Raises:
        InputError, ConfigError: as :func:`canvas_for`.
    """
    import cv2

    from dmap.output.pattern import Segment, segment_points, seam_colour, signed_area

    run = _as_run(run)
    canvas = canvas_for(run, settings)
    ppc = canvas.px_per_cm
    img = np.full((canvas.height, canvas.width, 3), _BACKGROUND, np.uint8)
    labels = [s["label"] for s in run.pattern["seams"]]
    outline_px, seam_px = max(1.0, 0.25 * ppc), max(2.0, 0.6 * ppc)
    polys, insides = [], []
    for p, panel in enumerate(run.pattern["panels"]):
        outlines = [np.asarray(o["uv"], np.float64).reshape(-1, 2) for o in panel["outlines"]]
        polys.append([canvas.pixels(o, np.full(len(o), PANEL_SIDES[p])) for o in outlines])
        insides.append(_panel_mask(canvas, [(poly, signed_area(o) > 0) for poly, o in zip(polys[p], outlines)]))
    occupied = insides[0] | insides[1]
    texts = []
    for p, panel in enumerate(run.pattern["panels"]):
        for poly, data in zip(polys[p], panel["outlines"]):
            cv2.polylines(img, [_fixed(poly - 0.5)], True, (0, 0, 0), int(round(2 * outline_px)), cv2.LINE_AA, _SHIFT)
            for seg in data["segments"]:
                if seg.get("label") is None:
                    continue
                pts = segment_points(poly, Segment(int(seg["start"]), int(seg["count"]), seg["label"]))
                colour = _rgb(seam_colour(labels, seg["label"])) if seg["label"] in labels else (90, 90, 90)
                cv2.polylines(img, [_fixed(pts - 0.5)], False, colour, int(round(2 * seam_px)), cv2.LINE_AA, _SHIFT)
                texts.append((seg["label"], pts, colour))
    img[occupied] = _FILL  # the lines keep only their outer half: nothing of them lies on a panel
    for label, pts, colour in texts:
        _seam_label(img, occupied, label, pts, colour, ppc, seam_px)
    for p, panel in enumerate(run.pattern["panels"]):
        g = canvas.pixels_of_cm(np.asarray(panel["grain_line_cm"], np.float64), PANEL_SIDES[p])
        a, b = tuple(_fixed(g[0] - 0.5)), tuple(_fixed(g[1] - 0.5))
        thick = max(1, round(0.15 * ppc))
        cv2.arrowedLine(img, a, b, (70, 70, 70), thick, cv2.LINE_AA, _SHIFT, 0.04)
        cv2.arrowedLine(img, b, a, (70, 70, 70), thick, cv2.LINE_AA, _SHIFT, 0.04)
        _put_text(img, "grain", g.mean(axis=0) - np.array([0.9 * ppc, 0.0]), 90.0, (70, 70, 70), 1.0 * ppc)
        area = panel.get("area_cm2")
        _panel_name(img, insides[p], g, panel["name"] + ("" if area is None else f"  {float(area):.0f} cm2"), ppc)
    view = "panels seen from outside" if canvas.x_signs[1] < 0 else "back seen through the front"
    _scale_bar(img, canvas, f"10 cm   {run.category}, {ppc:g} px/cm, {view}")
    return Layout(img, canvas)


# --- atomic writing ----------------------------------------------------------------------------------------


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def _atomic_folder(out: Path, overwrite: bool) -> Iterator[Path]:
    """A hidden sibling folder to write into; its files are moved into ``out`` when the block ends
    without an error, and it is removed either way."""
    from dmap.io import atomic_folder

    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise ConfigError(f"output folder {out} is not empty; choose another out_dir or pass overwrite=true")
    with atomic_folder(out) as tmp:
        yield tmp


def _write_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise OSError(f"cannot write {path}")


def write_layout(lay: Layout, path: str | os.PathLike, overwrite: bool = False) -> tuple[Path, Path]:
    """Write the layout image (PNG) and its sidecar (the same name with ``.json``), each atomically.

    Raises:
        ConfigError: ``path`` is not a ``.png`` or one of the files exists and ``overwrite`` is false
            (so a painting saved over the layout is never lost).
    """
    png = Path(path)
    if png.suffix.lower() != ".png":
        raise ConfigError(f"out={png} must name a .png file (its geometry goes beside it as .json)")
    sidecar = png.with_suffix(".json")
    for p in (png, sidecar):
        if p.exists() and not overwrite:
            raise ConfigError(f"{p} exists (perhaps your painting); choose another out or pass overwrite=true")
    png.parent.mkdir(parents=True, exist_ok=True)
    written = []
    try:
        for target, writer in ((png, lambda t: _write_png(t, lay.image)),
                               (sidecar, lambda t: t.write_text(json.dumps(lay.canvas.to_json(), indent=1) + "\n"))):
            fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.partial-", suffix=target.suffix, dir=target.parent)
            os.close(fd)
            written.append(Path(tmp))
            writer(Path(tmp))
        for tmp, target in zip(written, (png, sidecar)):
            tmp.chmod(0o666 & ~_umask())
            os.replace(tmp, target)
    finally:
        for tmp in written:
            tmp.unlink(missing_ok=True)
    return png, sidecar


# --- applying a texture ------------------------------------------------------------------------------------


def read_image(path: str | os.PathLike, key: str = "image") -> np.ndarray:
    """An image file as ``(H, W, 3)`` uint8 RGB (an alpha channel composited over white).

    Raises:
        InputError: the file is missing or no readable image (the message names ``key``).
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{key}={p} does not exist; give {key}=<a PNG or JPEG file>")
    data = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if data is None or data.size == 0:
        raise InputError(f"cannot read {key}={p} as an image; give a PNG or JPEG file")
    return _as_rgb8(data[..., ::-1] if data.ndim == 3 and data.shape[2] == 3 else
                    data[..., [2, 1, 0, 3]] if data.ndim == 3 and data.shape[2] == 4 else data, key)


def _as_rgb8(image: Any, key: str) -> np.ndarray:
    """An array image (``(H, W)``, ``(H, W, 3)`` or ``(H, W, 4)``; uint8, uint16 or float in [0, 1])
    as ``(H, W, 3)`` uint8 RGB, alpha composited over white."""
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[..., None].repeat(3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4) or min(a.shape[:2]) < 1:
        raise InputError(f"{key} must be an (H, W), (H, W, 3) or (H, W, 4) image, got shape {a.shape}")
    if a.dtype == np.uint8:
        f = a.astype(np.float32) / 255.0
    elif a.dtype == np.uint16:
        f = a.astype(np.float32) / 65535.0
    elif np.issubdtype(a.dtype, np.floating):
        f = np.clip(a.astype(np.float32), 0.0, 1.0)
    else:
        raise InputError(f"{key} has pixels of type {a.dtype}; give uint8, uint16 or float in [0, 1]")
    if f.shape[2] == 4:
        f = f[..., :3] * f[..., 3:] + (1.0 - f[..., 3:])
    return np.round(f * 255.0).astype(np.uint8)


def _image_arg(value: Any, key: str) -> tuple[np.ndarray, str]:
    if isinstance(value, (str, os.PathLike)):
        return read_image(value, key), str(value)
    return _as_rgb8(value, key), f"<{key} array>"


def _resample(image: np.ndarray, width: int, height: int) -> np.ndarray:
    import cv2

    if image.shape[:2] == (height, width):
        return image.copy()
    shrink = image.shape[1] > width or image.shape[0] > height
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_CUBIC)


def _tiled(canvas: Canvas, tile: np.ndarray, tile_cm: float) -> np.ndarray:
    """The canvas covered with ``tile``, one tile ``tile_cm`` cm wide (its height in proportion),
    anchored with its top-left corner at each panel's UV origin, as the panel is seen on the canvas."""
    import cv2

    tile_h_cm = tile_cm * tile.shape[0] / tile.shape[1]
    across = tile_cm * canvas.px_per_cm
    if min(across, tile_h_cm * canvas.px_per_cm) < MIN_TILE_PX:
        raise ConfigError(f"tile_cm={tile_cm:g} covers under {MIN_TILE_PX:g} pixels of a {canvas.px_per_cm:g} px/cm "
                          "canvas; give a larger tile_cm or raise canvas.px_per_cm")
    # the tile at about its size on the canvas (area averaging, no aliasing), read with wrap-around
    tw = max(2, int(round(min(tile.shape[1], across))))
    th = max(2, int(round(tw * tile.shape[0] / tile.shape[1])))
    small = _resample(tile, tw, th)
    _, cm = canvas.fabric_cm()
    map_x = (np.mod(cm[..., 0] / tile_cm, 1.0) * tw - 0.5).astype(np.float32)
    map_y = (np.mod(-cm[..., 1] / tile_h_cm, 1.0) * th - 0.5).astype(np.float32)
    return cv2.remap(small, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def _coverage(canvas: Canvas, meshes: Mapping[str, GarmentMeshData]) -> np.ndarray:
    """``(H, W)`` bool: the canvas pixels under the meshes' faces."""
    import cv2

    mask = np.zeros((canvas.height, canvas.width), np.uint8)
    for mesh in meshes.values():
        px = canvas.pixels(mesh.panel_uv, mesh.panel_side)
        tris = _fixed(px[np.asarray(mesh.faces, np.int64)] - 0.5)
        cv2.fillPoly(mask, list(tris), 1, cv2.LINE_8, _SHIFT)
    return mask > 0


def _pad_outside(texture: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Every texel outside the panels (and one texel inside their edge) takes the colour of the
    nearest texel inside, so that texture filtering never blends in what lies beside a panel."""
    import cv2
    from scipy.ndimage import distance_transform_edt

    core = cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    if not core.any():
        core = inside
    if not core.any():
        return texture
    _, (rows, cols) = distance_transform_edt(~core, return_indices=True)
    return texture[rows, cols]


@dataclass(frozen=True)
class TexturedGarment:
    """A garment with a texture on its panels.

    Attributes:
        texture: ``(H, W, 3)`` uint8 RGB, the canvas-sized texture.
        canvas: the canvas geometry the texture follows.
        meshes: ``{"garment": G, "garment_rest": G_rest}`` (the rest garment when the run has one).
        texcoords: the same keys: ``(P, 2)`` float32 texture coordinates per panel vertex (canvas
            position, ``(0, 0)`` bottom left).
        body_vertices: ``(Vb, 3)`` float, or ``None``.
        body_faces: ``(Fb, 3)`` int, or ``None``.
        source: how the texture was made (``{"image": ...}`` or ``{"tile": ..., "tile_cm": ...}``).
    """

    texture: np.ndarray
    canvas: Canvas
    meshes: Mapping[str, GarmentMeshData]
    texcoords: Mapping[str, np.ndarray]
    body_vertices: np.ndarray | None = None
    body_faces: np.ndarray | None = None
    source: Mapping[str, Any] = field(default_factory=dict)

    def to_trimesh(self, name: str = "garment") -> Any:
        """The mesh ``name`` as a ``trimesh.Trimesh`` with its texture, one vertex per panel vertex
        (a seam vertex once per panel, at the same position), for a notebook or a viewer."""
        import trimesh
        from PIL import Image

        mesh = self.meshes[name]
        positions = np.asarray(mesh.vertices, np.float64)[np.asarray(mesh.vertex_of_panel, np.int64)]
        material = trimesh.visual.material.PBRMaterial(
            name="texture", baseColorTexture=Image.fromarray(self.texture), metallicFactor=0.0,
            roughnessFactor=0.9, doubleSided=True)
        return trimesh.Trimesh(positions, np.asarray(mesh.faces, np.int64), process=False,
                               visual=trimesh.visual.TextureVisuals(uv=self.texcoords[name], material=material))


def apply(run: ReconstructionRun | str | os.PathLike, image: Any = None, tile: Any = None, tile_cm: float = 10.0,
          settings: CanvasSettings | None = None, layout: Mapping[str, Any] | str | os.PathLike | None = None,
          pad: bool = True) -> TexturedGarment:
    """Texture a run's garment through its panel UVs (module docstring).

    Args:
        run: a run folder or a loaded :class:`ReconstructionRun`.
        image: an image painted on the run's canvas (a path, or an ``(H, W, 3|4)`` array): any
            resolution whose aspect is within :data:`ASPECT_TOLERANCE` of the canvas's; it is
            resampled to the canvas.
        tile: instead of ``image``, a tile (path or array) repeated over both panels, ``tile_cm``
            centimetres of fabric per tile across (its height in proportion), anchored at each panel's
            UV origin and seen as on the canvas.
        tile_cm: see ``tile``; must be positive.
        settings: the canvas (the same as the layout's that was painted on).
        layout: the layout's sidecar (a path or its content) instead of ``settings``: its canvas is
            used and checked against the run's.
        pad: give the texels outside the panels the colour of the nearest panel texel (image only).

    Returns:
        The :class:`TexturedGarment`.

    Raises:
        ConfigError: neither or both of ``image`` and ``tile``, ``tile_cm`` not positive, or a tile
            under :data:`MIN_TILE_PX` pixels.
        InputError: an unreadable image, an image of another aspect than the canvas, a layout of
            another run, or a run folder that cannot be read.
    """
    if (image is None) == (tile is None):
        raise ConfigError("give image=<a painted layout> or tile=<a tile image> (one of them)")
    if tile is not None and not (isinstance(tile_cm, (int, float)) and math.isfinite(tile_cm) and tile_cm > 0):
        raise ConfigError(f"tile_cm={tile_cm} must be > 0: the centimetres of fabric one tile covers")
    run = _as_run(run)
    if layout is not None:
        name = str(layout) if isinstance(layout, (str, os.PathLike)) else "layout"
        if isinstance(layout, (str, os.PathLike)):
            try:
                layout = json.loads(Path(layout).read_text())
            except FileNotFoundError:
                raise InputError(f"layout={name} does not exist; "
                                 "give the .json that dmap-texture layout wrote") from None
            except (ValueError, UnicodeDecodeError):
                raise InputError(f"layout={name} is not JSON; give the .json that dmap-texture layout wrote") from None
        given = canvas_from_json(layout, name)
        canvas = canvas_for(run, given.settings)
        if not _same_canvas(given, canvas):
            raise InputError(f"layout={name} ({given.width} x {given.height} px, {given.category}) was not made "
                             f"for the run {run.folder} ({canvas.width} x {canvas.height} px with its settings); "
                             "make the layout of this run with dmap-texture layout")
    else:
        canvas = canvas_for(run, settings)
    if image is not None:
        pixels, name = _image_arg(image, "image")
        h, w = pixels.shape[:2]
        if abs(w / h - canvas.aspect) > ASPECT_TOLERANCE * canvas.aspect:
            raise InputError(f"image {name} is {w} x {h} pixels (aspect {w / h:.3f}) but this run's layout is "
                             f"{canvas.width} x {canvas.height} pixels (aspect {canvas.aspect:.3f}); paint on the "
                             "image of dmap-texture layout (any resolution with its aspect)")
        texture = _resample(pixels, canvas.width, canvas.height)
        if pad:
            texture = _pad_outside(texture, _coverage(canvas, run.meshes()))
        source: dict[str, Any] = {"image": name, "image_px": [w, h]}
    else:
        pixels, name = _image_arg(tile, "tile")
        texture = _tiled(canvas, pixels, float(tile_cm))
        source = {"tile": name, "tile_px": [pixels.shape[1], pixels.shape[0]], "tile_cm": float(tile_cm)}
    meshes = run.meshes()
    texcoords = {k: canvas.texcoords(m.panel_uv, m.panel_side) for k, m in meshes.items()}
    return TexturedGarment(texture, canvas, meshes, texcoords, run.body_vertices, run.body_faces, source)


# --- writing -----------------------------------------------------------------------------------------------

TEXTURE_FILE = "texture.png"
MTL_FILE = "texture.mtl"
MATERIAL = "texture"


def _write_textured_obj(path: Path, mesh: GarmentMeshData, texcoords: np.ndarray) -> None:
    """An OBJ with ``mtllib``: ``v`` welded vertices, ``vt`` one per panel vertex, ``f v/vt``."""
    vop = np.asarray(mesh.vertex_of_panel, np.int64)
    faces = np.asarray(mesh.faces, np.int64)
    lines = ["# dmap-texture: v = welded 3D vertices (m), vt = canvas position of each panel vertex",
             f"mtllib {MTL_FILE}"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(mesh.vertices, np.float64)]
    lines += [f"vt {a:.7f} {b:.7f}" for a, b in np.asarray(texcoords, np.float64)]
    lines.append(f"usemtl {MATERIAL}")
    v, t = vop[faces] + 1, faces + 1
    lines += [f"f {a}/{ta} {b}/{tb} {c}/{tc}" for (a, b, c), (ta, tb, tc) in zip(v, t)]
    path.write_text("\n".join(lines) + "\n")


def write_textured(textured: TexturedGarment, out_dir: str | os.PathLike, body: bool = True,
                   overwrite: bool = False) -> Path:
    """Write a textured garment into ``out_dir``, atomically (``docs/texture.md``).

    Files: ``garment.obj`` (and ``garment_rest.obj`` when there is a rest garment) referring to
    ``texture.mtl`` and ``texture.png``; ``garment.glb`` (the garment with the texture embedded, and
    the body when ``body`` and the run has one); ``texture.json`` (the canvas and the texture's source).

    Raises:
        ConfigError: ``out_dir`` is not empty and ``overwrite`` is false.
    """
    import trimesh

    out = Path(out_dir)
    with _atomic_folder(out, overwrite) as tmp:
        _write_png(tmp / TEXTURE_FILE, textured.texture)
        (tmp / MTL_FILE).write_text(f"# dmap-texture\nnewmtl {MATERIAL}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\n"
                                    f"map_Kd {TEXTURE_FILE}\n")
        for name, mesh in textured.meshes.items():
            _write_textured_obj(tmp / f"{name}.obj", mesh, textured.texcoords[name])
        scene = trimesh.Scene()
        scene.add_geometry(textured.to_trimesh("garment"), geom_name="garment", node_name="garment")
        with_body = body and textured.body_vertices is not None
        if with_body:
            skin = trimesh.Trimesh(textured.body_vertices, textured.body_faces, process=False)
            skin.visual = trimesh.visual.ColorVisuals(skin, face_colors=np.array([200, 190, 180, 255], np.uint8))
            scene.add_geometry(skin, geom_name="body", node_name="body")
        (tmp / "garment.glb").write_bytes(scene.export(file_type="glb"))
        info = {"canvas": textured.canvas.to_json(), "source": dict(textured.source),
                "meshes": sorted(textured.meshes), "body_in_glb": bool(with_body)}
        (tmp / "texture.json").write_text(json.dumps(info, indent=1) + "\n")
    return out


# --- preview -----------------------------------------------------------------------------------------------


def render_preview(textured: TexturedGarment, size: int = 384, body: bool = True, name: str = "garment") -> np.ndarray:
    """The textured garment rendered front and back (the back as seen from behind), with
    ``dmap.render``'s ray caster and an orthographic camera framing it, lit by its normals.

    Returns:
        ``(size, 2 * size, 3)`` uint8 RGB: the front view left, the back view right.
    """
    import cv2

    from dmap.geometry.camera import OrthographicCamera
    from dmap.render import render_observations

    mesh = textured.meshes[name]
    v = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    lo, hi = v.min(0), v.max(0)
    extent = 1.15 * float(max(hi[0] - lo[0], hi[1] - lo[1]))
    centre = 0.5 * (lo + hi)
    camera = OrthographicCamera(size, size, extent, (float(centre[0]), float(centre[1])),
                                z_front=float(hi[2]) + 2.0, z_back=float(lo[2]) - 2.0)
    with_body = body and textured.body_vertices is not None and name == "garment"
    obs = render_observations(camera, v, mesh.mesh_faces, np.asarray(textured.texcoords[name], np.float64)[faces],
                              np.asarray(mesh.panel_side)[faces[:, 0]],
                              textured.body_vertices if with_body else None,
                              textured.body_faces if with_body else None, shade=False)
    tex = textured.texture.astype(np.float32) / 255.0
    H, W = tex.shape[:2]
    views = []
    for k in range(2):
        st = obs.garment_coords[k]
        gm = obs.garment_mask[k]
        colour = cv2.remap(tex, (st[0] * W - 0.5).astype(np.float32), ((1.0 - st[1]) * H - 0.5).astype(np.float32),
                           cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        light = 0.45 + 0.55 * np.clip(obs.garment_normals[k][2], 0.0, 1.0)
        rgb = np.full((size, size, 3), 1.0, np.float32)
        rgb[gm] = (colour * light[..., None])[gm]
        bm = obs.body_mask[k] & ~gm
        body_light = 0.4 + 0.5 * np.clip(obs.body_normals[k][2], 0.0, 1.0)
        rgb[bm] = (np.array([0.78, 0.74, 0.70], np.float32) * body_light[..., None])[bm]
        views.append(rgb if k == 0 else rgb[:, ::-1])  # the back view is mirrored: unmirror it
    return np.round(np.concatenate(views, axis=1) * 255.0).astype(np.uint8)
