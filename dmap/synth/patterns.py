"""Parametric front/back sewing patterns: the rest geometry of the synthetic world's garments.

Every garment is one **front** panel (side ``+1``) and one **back** panel (side ``-1``) living in the
shared UV square ``[-1, 1]^2`` (``docs/conventions.md``). ``u`` grows with world +x (the person's
left), ``v`` grows upward, and the back is drawn *as seen from the front*, so a seam sits at the same
``u`` on both panels. A fixed scale per category maps UV units to metres of fabric
(:data:`CATEGORY_SCALE`). In the paper's terms a :class:`Pattern` is the zero crossing of the ISP
SDF (the outlines) together with its label field (the labelled boundary segments).

A panel is a tuple of closed outlines (counter-clockwise in UV); the open shirt's front panel is two
mirrored halves separated by the centre-front opening, every other panel is one outline. Each outline
is a cycle of labelled :class:`Segment` polylines whose consecutive end points coincide. Segment
labels (unique within a panel):

* seams, sewn front-to-back, partner = same label on the other panel, equal length, same direction:
  ``seam_side_left/right`` (side seams; the outseams of trousers), ``seam_inseam_left/right``
  (trousers: each runs between a leg hem and the crotch point, so together they form the crotch
  seam), ``seam_shoulder_left/right`` (shoulder line, continued along the top of the sleeve when
  there is one), ``seam_sleeve_left/right`` (under-arm seam);
* open edges: ``waist`` (skirt, trousers), ``hem`` (skirt, shirt, back of the open shirt),
  ``hem_left/right`` (trouser legs; the two front halves of the open shirt), ``neckline`` (shirt,
  back of the open shirt), ``neckline_left/right`` (front halves of the open shirt),
  ``cuff_left/right`` (sleeve ends), ``armhole_left/right`` (sleeveless shirts),
  ``opening_left/right`` (centre-front edges of the open shirt).

All garment parameters are in metres (angles in degrees) and measure the *garment*, not the body;
:func:`sample_params` derives them from a :class:`BodyMeasurements` plus positive ease.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Mapping

import numpy as np

__all__ = [
    "CATEGORIES",
    "CATEGORY_SCALE",
    "CATEGORY_TOP_V",
    "SEAM_PREFIX",
    "PANEL_NAMES",
    "BodyMeasurements",
    "SkirtParams",
    "TrousersParams",
    "ShirtParams",
    "OpenShirtParams",
    "PARAMS_CLASSES",
    "Segment",
    "Outline",
    "Pattern",
    "make_pattern",
    "sample_params",
    "sample_pattern",
    "check_category",
    "validate_pattern",
]

from dmap.types import CATEGORIES  # noqa: E402  (one source of truth for the category order)
"""Garment categories, in the index order used everywhere (``dmap.types.CATEGORIES``)."""

CATEGORY_SCALE: dict[str, float] = {"skirt": 0.7, "trousers": 0.65, "shirt": 0.9, "open_shirt": 0.9}
"""Metres of fabric per UV unit, per category: ``length_m = uv * scale``.

Chosen so that every pattern allowed by the parameter ranges fits inside ``[-0.95, 0.95]^2``.
"""

CATEGORY_TOP_V: dict[str, float] = {"skirt": 0.9, "trousers": 0.85, "shirt": 0.55, "open_shirt": 0.55}
"""UV ``v`` of each category's anchor line (waist at the side seam; neck side point for shirts)."""

SEAM_PREFIX = "seam_"
"""Segments whose label starts with this are sewn to the same label on the other panel."""

PANEL_NAMES: tuple[str, str] = ("front", "back")
"""Panel names in panel-index order; their sides are ``+1`` and ``-1``."""

_UV_LIMIT = 0.95  # every outline point satisfies |u|, |v| <= _UV_LIMIT
_MIN_CLEARANCE_M = 0.01  # minimum distance between non-adjacent outline edges, metres


def check_category(category: str) -> str:
    """Return ``category`` if known, else raise ``ValueError`` listing the known ones."""
    if category not in CATEGORIES:
        raise ValueError(f"unknown garment category {category!r}; known categories: {', '.join(CATEGORIES)}")
    return category


# --------------------------------------------------------------------------------------------------
# Body measurements
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class BodyMeasurements:
    """The few body sizes a pattern is cut to (metres; heights are world ``y`` above the floor).

    Defaults describe the default anny body in the world frame (natural waist at ~1.04 m).

    Attributes:
        waist_circumference: Natural-waist girth.
        hip_circumference: Girth at the widest part of the hips/seat.
        chest_circumference: Girth at the chest (bust).
        thigh_circumference: Girth of one upper thigh just below the crotch.
        knee_circumference: Girth of one knee.
        shoulder_width: Distance between the two shoulder points (acromions).
        waist_height: Height of the natural waist.
        hip_height: Height of the widest part of the hips.
        crotch_height: Height of the crotch.
        knee_height: Height of the knee joints.
        arm_length: Shoulder point to wrist.
        shoulder_height: Height of the shoulder points.
        neck_height: Height of the base of the neck (neck side point).
    """

    waist_circumference: float = 0.80
    hip_circumference: float = 0.98
    chest_circumference: float = 0.95
    thigh_circumference: float = 0.56
    knee_circumference: float = 0.38
    shoulder_width: float = 0.40
    waist_height: float = 1.04
    hip_height: float = 0.86
    crotch_height: float = 0.77
    knee_height: float = 0.50
    arm_length: float = 0.58
    shoulder_height: float = 1.42
    neck_height: float = 1.48

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 < value < 3.0):
                raise ValueError(f"BodyMeasurements.{f.name} = {value!r} must be a length in (0, 3) m")
        order = ("knee_height", "crotch_height", "hip_height", "waist_height", "shoulder_height", "neck_height")
        for lower, upper in zip(order[:-1], order[1:]):
            if getattr(self, lower) >= getattr(self, upper):
                raise ValueError(f"BodyMeasurements.{lower} must be below {upper}")


# --------------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------------


class _Params:
    """Mixin: range validation of every field against the class's ``RANGES`` table."""

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {}
    ALLOW_ZERO: ClassVar[tuple[str, ...]] = ()  # fields where exactly 0 is also allowed

    def __post_init__(self) -> None:
        cls = type(self).__name__
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            lo, hi = self.RANGES[f.name]
            unit = "deg" if f.name.endswith("_deg") else "m"
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
                raise ValueError(f"{cls}.{f.name} = {value!r} must be a finite number in [{lo}, {hi}] {unit}")
            if f.name in self.ALLOW_ZERO and value == 0.0:
                continue
            if not lo <= value <= hi:
                zero = "0 or " if f.name in self.ALLOW_ZERO else ""
                raise ValueError(f"{cls}.{f.name} = {value!r} is outside the allowed range {zero}[{lo}, {hi}] {unit}")
        self._check_relations()

    def _check_relations(self) -> None:
        """Cross-field checks; subclasses raise ``ValueError`` naming the parameter."""

    def _require(self, ok: bool, name: str, what: str) -> None:
        if not ok:
            raise ValueError(f"{type(self).__name__}.{name} = {getattr(self, name)!r}: {what}")

    def to_dict(self) -> dict[str, float]:
        """Return the parameters as a plain ``{name: float}`` dict."""
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}  # type: ignore[arg-type]


@dataclass(frozen=True)
class SkirtParams(_Params):
    """Skirt parameters (metres).

    Attributes:
        waist_circumference: Garment girth at the waistband.
        hip_circumference: Garment girth at ``hip_depth`` below the waist.
        hip_depth: Waist-to-hip distance along the side seam.
        length: Waist-to-hem distance along the side seam.
        hem_circumference: Garment girth at the hem (flare).
        front_waist_dip: How much lower the front waist is at the centre than at the sides.
    """

    waist_circumference: float = 0.84
    hip_circumference: float = 1.06
    hip_depth: float = 0.18
    length: float = 0.60
    hem_circumference: float = 1.40
    front_waist_dip: float = 0.01

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "waist_circumference": (0.55, 1.30),
        "hip_circumference": (0.75, 1.60),
        "hip_depth": (0.10, 0.28),
        "length": (0.30, 1.00),
        "hem_circumference": (0.70, 2.40),
        "front_waist_dip": (0.0, 0.04),
    }

    def _check_relations(self) -> None:
        self._require(self.hip_circumference >= self.waist_circumference, "hip_circumference",
                      "must be >= waist_circumference")
        self._require(self.length >= self.hip_depth + 0.05, "length", "must be >= hip_depth + 0.05 m")
        self._require(self.hem_circumference >= 0.9 * self.hip_circumference, "hem_circumference",
                      "must be >= 0.9 * hip_circumference")


@dataclass(frozen=True)
class TrousersParams(_Params):
    """Trousers parameters (metres). Widths ``*_width`` are measured across one leg on one panel
    (half that leg's circumference).

    Attributes:
        waist_circumference: Garment girth at the waistband.
        hip_circumference: Garment girth at the hips; one leg is ``hip_circumference / 4`` wide per
            panel at the crotch, so this also sets the thigh room.
        hip_depth: Waist-to-hip distance along the side seam.
        rise: Waist-to-crotch depth (crotch point below the waist line).
        length: Waist-to-hem distance along the side (outseam); shorts when near ``rise``.
        knee_depth: Waist-to-knee distance; unused when the hem is above the knee.
        knee_width: Leg width at the knee.
        hem_width: Leg width at the hem (flare when larger than ``knee_width``).
        back_waist_rise: How much higher the back waist is at the centre than at the sides.
    """

    waist_circumference: float = 0.86
    hip_circumference: float = 1.20
    hip_depth: float = 0.18
    rise: float = 0.29
    length: float = 1.00
    knee_depth: float = 0.54
    knee_width: float = 0.22
    hem_width: float = 0.20
    back_waist_rise: float = 0.02

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "waist_circumference": (0.55, 1.30),
        "hip_circumference": (0.80, 1.60),
        "hip_depth": (0.10, 0.26),
        "rise": (0.18, 0.40),
        "length": (0.28, 1.15),
        "knee_depth": (0.40, 0.70),
        "knee_width": (0.12, 0.38),
        "hem_width": (0.10, 0.42),
        "back_waist_rise": (0.0, 0.05),
    }

    def _check_relations(self) -> None:
        self._require(self.hip_circumference >= self.waist_circumference, "hip_circumference",
                      "must be >= waist_circumference")
        self._require(self.rise >= self.hip_depth + 0.02, "rise", "must be >= hip_depth + 0.02 m")
        self._require(self.length >= self.rise + 0.06, "length", "must be >= rise + 0.06 m")
        self._require(self.knee_depth >= self.rise + 0.08, "knee_depth", "must be >= rise + 0.08 m")
        leg = self.hip_circumference / 4.0
        self._require(self.knee_width <= leg - 0.03, "knee_width", "must be <= hip_circumference / 4 - 0.03 m")
        self._require(self.hem_width <= 1.6 * leg, "hem_width", "must be <= 1.6 * hip_circumference / 4")


@dataclass(frozen=True)
class ShirtParams(_Params):
    """Shirt (T-shirt, top, long-sleeved shirt) parameters (metres, degrees).

    Attributes:
        chest_circumference: Garment girth at the armpits.
        hem_circumference: Garment girth at the hem.
        length: Neck side point to hem, vertically.
        shoulder_width: Distance between the two shoulder points (end of the shoulder seams).
        shoulder_drop: Vertical drop from the neck side point to the shoulder point.
        neck_width: Distance between the two neck side points.
        front_neck_depth: Depth of the front neckline below the neck side points.
        back_neck_depth: Depth of the back neckline below the neck side points.
        armhole_depth: Vertical distance from the shoulder point to the armpit.
        sleeve_length: Shoulder point to cuff along the top of the sleeve; 0 gives a sleeveless
            shirt (the armhole is then an open edge).
        sleeve_width: Sleeve width at the cuff (half the cuff girth).
        sleeve_angle_deg: Angle of the sleeve below the horizontal (anny's A-pose arms hang ~48 deg).
    """

    chest_circumference: float = 1.04
    hem_circumference: float = 1.08
    length: float = 0.68
    shoulder_width: float = 0.42
    shoulder_drop: float = 0.04
    neck_width: float = 0.17
    front_neck_depth: float = 0.09
    back_neck_depth: float = 0.025
    armhole_depth: float = 0.21
    sleeve_length: float = 0.22
    sleeve_width: float = 0.16
    sleeve_angle_deg: float = 40.0

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {
        "chest_circumference": (0.80, 1.60),
        "hem_circumference": (0.75, 1.80),
        "length": (0.42, 0.90),
        "shoulder_width": (0.30, 0.54),
        "shoulder_drop": (0.0, 0.08),
        "neck_width": (0.12, 0.26),
        "front_neck_depth": (0.03, 0.26),
        "back_neck_depth": (0.005, 0.08),
        "armhole_depth": (0.15, 0.32),
        "sleeve_length": (0.05, 0.64),
        "sleeve_width": (0.07, 0.24),
        "sleeve_angle_deg": (20.0, 55.0),
    }
    ALLOW_ZERO: ClassVar[tuple[str, ...]] = ("sleeve_length",)

    @property
    def has_sleeves(self) -> bool:
        """Whether the shirt has sleeves (``sleeve_length > 0``)."""
        return self.sleeve_length > 0.0

    def _check_relations(self) -> None:
        self._require(self.shoulder_width >= self.neck_width + 0.08, "shoulder_width",
                      "must be >= neck_width + 0.08 m")
        self._require(self.front_neck_depth < self.length - 0.2, "front_neck_depth", "must be < length - 0.2 m")
        self._require(self.shoulder_drop + self.armhole_depth < self.length - 0.1, "armhole_depth",
                      "shoulder_drop + armhole_depth must be < length - 0.1 m")
        if self.has_sleeves:
            s, a, d, bicep = _sleeve_frame(self)
            reach = float((a - s) @ d) + 0.03  # the under-arm seam must run >= 3 cm out along the arm
            self._require(self.sleeve_length >= reach, "sleeve_length",
                          f"must be 0 or >= {reach:.3f} m here (the armpit's distance along the sleeve + 3 cm)")
            self._require(bicep >= 0.06, "armhole_depth",
                          f"gives a sleeve only {bicep:.3f} m wide at the armpit (needs >= 0.06 m; "
                          "raise armhole_depth or sleeve_angle_deg, or narrow chest_circumference)")


@dataclass(frozen=True)
class OpenShirtParams(ShirtParams):
    """Open shirt (jacket, unbuttoned shirt): :class:`ShirtParams` plus the centre-front opening.

    The front panel is two mirrored halves, ``opening_gap`` apart at ``u = 0``.

    Attributes:
        opening_gap: Width of the gap between the two front halves (metres).
    """

    opening_gap: float = 0.02

    RANGES: ClassVar[dict[str, tuple[float, float]]] = {**ShirtParams.RANGES, "opening_gap": (0.003, 0.06)}


PARAMS_CLASSES: dict[str, type] = {
    "skirt": SkirtParams,
    "trousers": TrousersParams,
    "shirt": ShirtParams,
    "open_shirt": OpenShirtParams,
}
"""Parameter dataclass of each category."""


# --------------------------------------------------------------------------------------------------
# Pattern data structures
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Segment:
    """One labelled stretch of a panel outline.

    Attributes:
        label: Boundary label (see the module docstring).
        points: ``(K, 2) float64`` polyline in UV units, ``K >= 2``, from the segment's start corner to
            its end corner in the outline's counter-clockwise order.
    """

    label: str
    points: np.ndarray

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2:
            raise ValueError(f"segment {self.label!r}: points must be (K>=2, 2), got {pts.shape}")
        pts = pts.copy()
        pts.flags.writeable = False
        object.__setattr__(self, "points", pts)

    @property
    def is_seam(self) -> bool:
        """Whether the segment is sewn to its partner on the other panel."""
        return self.label.startswith(SEAM_PREFIX)

    def length(self) -> float:
        """Arc length in UV units."""
        return float(np.linalg.norm(np.diff(self.points, axis=0), axis=1).sum())


@dataclass(frozen=True, eq=False)
class Outline:
    """One closed, counter-clockwise, simple polygon made of consecutive :class:`Segment` s.

    Attributes:
        segments: Segments in order; the last point of each is the first of the next (cyclically).
    """

    segments: tuple[Segment, ...]

    def points(self) -> np.ndarray:
        """Return the ``(N, 2) float64`` polygon vertices (each corner once, not closed)."""
        return np.concatenate([s.points[:-1] for s in self.segments], axis=0)

    def signed_area(self) -> float:
        """Signed area in UV units squared (positive: counter-clockwise)."""
        p = self.points()
        q = np.roll(p, -1, axis=0)
        return 0.5 * float(np.sum(p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]))


@dataclass(frozen=True, eq=False)
class Pattern:
    """A garment's sewing pattern: front and back panels in the shared UV square.

    Attributes:
        category: One of :data:`CATEGORIES`.
        params: The category's parameter dataclass instance the pattern was made from.
        panels: ``(front, back)``; each a tuple of closed outlines (UV units, counter-clockwise).
    """

    category: str
    params: Any
    panels: tuple[tuple[Outline, ...], tuple[Outline, ...]]

    @property
    def scale(self) -> float:
        """Metres per UV unit (:data:`CATEGORY_SCALE`)."""
        return CATEGORY_SCALE[self.category]

    @property
    def front(self) -> tuple[Outline, ...]:
        """Front panel outlines (side ``+1``)."""
        return self.panels[0]

    @property
    def back(self) -> tuple[Outline, ...]:
        """Back panel outlines (side ``-1``)."""
        return self.panels[1]

    def segments(self, panel: int) -> dict[str, Segment]:
        """Return ``{label: segment}`` for panel index ``panel`` (0 front, 1 back)."""
        return {s.label: s for o in self.panels[panel] for s in o.segments}

    def seam_labels(self) -> tuple[str, ...]:
        """Labels of the seams (present on both panels), in front-panel order."""
        return tuple(s.label for o in self.front for s in o.segments if s.is_seam)

    # ---- serialisation --------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-ready dict (exact: floats round-trip)."""
        return {
            "category": self.category,
            "params": self.params.to_dict(),
            "panels": {
                name: [[{"label": s.label, "points": s.points.tolist()} for s in o.segments] for o in outlines]
                for name, outlines in zip(PANEL_NAMES, self.panels)
            },
        }

    def to_json(self) -> str:
        """Serialise to a JSON string; :meth:`from_json` restores an equal pattern."""
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Pattern":
        """Rebuild a pattern from :meth:`to_dict` output (params are re-validated)."""
        category = check_category(data["category"])
        params = PARAMS_CLASSES[category](**data["params"])
        panels = tuple(
            tuple(Outline(tuple(Segment(s["label"], np.asarray(s["points"], dtype=np.float64)) for s in o))
                  for o in data["panels"][name])
            for name in PANEL_NAMES
        )
        return cls(category, params, panels)  # type: ignore[arg-type]

    @classmethod
    def from_json(cls, text: str) -> "Pattern":
        """Inverse of :meth:`to_json`."""
        return cls.from_dict(json.loads(text))

    def to_svg(self, path: str | Path, size_px: int = 400) -> Path:
        """Draw front and back side by side, each boundary segment coloured by its label.

        Args:
            path: Output ``.svg`` file.
            size_px: Pixel size of one panel's ``[-1, 1]^2`` square.

        Returns:
            The written path.
        """
        path = Path(path)
        s = size_px / 2.0
        labels = sorted({seg.label for outlines in self.panels for o in outlines for seg in o.segments})
        colour = {lab: _label_colour(i, len(labels)) for i, lab in enumerate(labels)}
        parts = [
            f'<svg xmlns="http://www.w3.org/2000/svg" width="{2 * size_px}" height="{size_px + 20 * len(labels) + 30}">',
            '<rect width="100%" height="100%" fill="white"/>',
        ]
        for k, (name, outlines) in enumerate(zip(PANEL_NAMES, self.panels)):
            x0 = k * size_px
            parts.append(f'<rect x="{x0}" y="0" width="{size_px}" height="{size_px}" fill="none" stroke="#ccc"/>')
            parts.append(f'<text x="{x0 + 8}" y="18" font-size="14" font-family="sans-serif">{name}</text>')
            for o in outlines:
                poly = " ".join(f"{x0 + (u + 1) * s:.2f},{(1 - v) * s:.2f}" for u, v in o.points())
                parts.append(f'<polygon points="{poly}" fill="#f4f0e8" stroke="none"/>')
                for seg in o.segments:
                    pl = " ".join(f"{x0 + (u + 1) * s:.2f},{(1 - v) * s:.2f}" for u, v in seg.points)
                    parts.append(f'<polyline points="{pl}" fill="none" stroke="{colour[seg.label]}" '
                                 f'stroke-width="2.5"><title>{seg.label}</title></polyline>')
        for i, lab in enumerate(labels):
            y = size_px + 20 + 20 * i
            parts.append(f'<line x1="10" y1="{y - 4}" x2="40" y2="{y - 4}" stroke="{colour[lab]}" stroke-width="3"/>')
            parts.append(f'<text x="48" y="{y}" font-size="12" font-family="sans-serif">{lab}</text>')
        parts.append(f'<text x="{size_px + 10}" y="{size_px + 20}" font-size="12" font-family="sans-serif">'
                     f'{self.category}, {self.scale} m per UV unit</text>')
        parts.append("</svg>")
        path.write_text("\n".join(parts) + "\n")
        return path


def _label_colour(i: int, n: int) -> str:
    """Distinct hue for label ``i`` of ``n`` as ``#rrggbb``."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.85, 0.8)
    return f"#{int(r * 255):02x}{int(g * 255):02x}{int(b * 255):02x}"


# --------------------------------------------------------------------------------------------------
# Geometry helpers (metres, local frame: u = 0 centre front, v = 0 anchor line)
# --------------------------------------------------------------------------------------------------


def _quad_bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, n: int = 12) -> np.ndarray:
    """``(n, 2)`` points of the quadratic Bezier curve with control point ``p1``."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2


def _pts(*points: Any) -> np.ndarray:
    """Stack points / polylines into one ``(K, 2)`` polyline, dropping repeated joints."""
    arrs = [np.atleast_2d(np.asarray(p, dtype=np.float64)) for p in points]
    out = [arrs[0]]
    for a in arrs[1:]:
        if np.allclose(out[-1][-1], a[0]):
            a = a[1:]
        out.append(a)
    return np.concatenate(out, axis=0)


def _mirror_label(label: str) -> str:
    if label.endswith("_left"):
        return label[: -len("_left")] + "_right"
    if label.endswith("_right"):
        return label[: -len("_right")] + "_left"
    return label


def _mirrored_chain(chain: list[tuple[str, np.ndarray]]) -> list[tuple[str, np.ndarray]]:
    """Mirror a CCW chain of left-side segments (``u -> -u``) into the CCW right-side chain."""
    out = []
    for label, pts in reversed(chain):
        m = pts[::-1].copy()
        m[:, 0] *= -1.0
        out.append((_mirror_label(label), m))
    return out


def _symmetric(chain_left: list[tuple[str, np.ndarray]], top: tuple[str, np.ndarray] | None,
               bottom: tuple[str, np.ndarray] | None) -> list[tuple[str, np.ndarray]]:
    """Full CCW outline: ``bottom`` (from u < 0 to u > 0), the left chain (upwards), ``top`` (from
    u > 0 to u < 0), then the mirrored left chain (downwards)."""
    out = []
    if bottom is not None:
        out.append(bottom)
    out += chain_left
    if top is not None:
        out.append(top)
    out += _mirrored_chain(chain_left)
    return out


def _skirt(p: SkirtParams) -> tuple[list, list]:
    ww, hw, hh = p.waist_circumference / 4, p.hip_circumference / 4, p.hem_circumference / 4
    hd, length = p.hip_depth, p.length
    hip_curve = _quad_bezier(np.array([hw, -hd]), np.array([hw, -0.35 * hd]), np.array([ww, 0.0]), 10)
    side = ("seam_side_left", _pts([hh, -length], hip_curve))
    hem = ("hem", np.array([[-hh, -length], [hh, -length]]))
    u = np.linspace(ww, -ww, 17)
    front_waist = ("waist", np.stack([u, -p.front_waist_dip * (1 - (u / ww) ** 2)], axis=1))
    back_waist = ("waist", np.array([[ww, 0.0], [-ww, 0.0]]))
    return [_symmetric([side], front_waist, hem)], [_symmetric([side], back_waist, hem)]


def _trousers(p: TrousersParams) -> tuple[list, list]:
    ww, hw = p.waist_circumference / 4, p.hip_circumference / 4
    hd, rise, length = p.hip_depth, p.rise, p.length
    kw, mw = p.knee_width, p.hem_width
    c0 = hw / 2  # leg centre line at the crotch
    ch = max(c0, mw / 2 + 0.015)  # leg centre at the hem, moved out for wide flares
    has_knee = length > p.knee_depth + 0.04
    outer, inner = [[ch + mw / 2, -length]], [[ch - mw / 2, -length]]
    if has_knee:
        ck = c0 + (ch - c0) * (p.knee_depth - rise) / (length - rise)
        outer.append([ck + kw / 2, -p.knee_depth])
        inner.append([ck - kw / 2, -p.knee_depth])
    hip_curve = _quad_bezier(np.array([hw, -hd]), np.array([hw, -0.35 * hd]), np.array([ww, 0.0]), 10)
    outseam = _pts(outer, [hw, -rise], hip_curve)
    # Crotch: the inseam leaves the crotch point with a short curve, then follows the leg.
    first_inner = np.asarray(inner[-1])
    crotch = _quad_bezier(np.array([0.0, -rise]), np.array([0.6 * first_inner[0], -rise]),
                          np.array([first_inner[0], -rise - 0.35 * (-first_inner[1] - rise)]), 6)
    inseam = _pts(crotch, np.asarray(inner[::-1]))
    left = [("seam_inseam_left", inseam),
            ("hem_left", np.array([inner[0], outer[0]])),
            ("seam_side_left", outseam)]
    u = np.linspace(ww, -ww, 17)
    front_waist = ("waist", np.array([[ww, 0.0], [-ww, 0.0]]))
    back_waist = ("waist", np.stack([u, p.back_waist_rise * (1 - (u / ww) ** 2)], axis=1))

    def outline(waist: tuple[str, np.ndarray]) -> list:
        right = _mirrored_chain(left)  # seam_side_right, hem_right, seam_inseam_right
        return [right[1], right[2], *left, waist, right[0]]

    return [outline(front_waist)], [outline(back_waist)]


def _sleeve_frame(p: ShirtParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Shoulder point ``S``, armpit ``A``, sleeve direction ``d`` (unit, outward-down) and the sleeve
    width at the armpit (distance of ``A`` below the sleeve's top line), left side, metres."""
    s = np.array([p.shoulder_width / 2, -p.shoulder_drop])
    a = np.array([p.chest_circumference / 4, -p.shoulder_drop - p.armhole_depth])
    t = math.radians(p.sleeve_angle_deg)
    d = np.array([math.cos(t), -math.sin(t)])
    n = np.array([-math.sin(t), -math.cos(t)])  # perpendicular, pointing below the top line
    return s, a, d, float((a - s) @ n)


def _shirt_left_chain(p: ShirtParams) -> list[tuple[str, np.ndarray]]:
    """Left half of a shirt outline from the hem corner up to the neck side point (CCW)."""
    s, a, d, _ = _sleeve_frame(p)
    neck = np.array([p.neck_width / 2, 0.0])
    hem_corner = np.array([p.hem_circumference / 4, -p.length])
    chain = [("seam_side_left", _pts(hem_corner, a))]
    if p.has_sleeves:
        t = math.radians(p.sleeve_angle_deg)
        n = np.array([-math.sin(t), -math.cos(t)])
        c_top = s + p.sleeve_length * d
        # Cuff perpendicular to the sleeve axis; the under-arm seam runs from the armpit to the cuff.
        c_bottom = c_top + p.sleeve_width * n
        chain += [("seam_sleeve_left", _pts(a, c_bottom)),
                  ("cuff_left", _pts(c_bottom, c_top)),
                  ("seam_shoulder_left", _pts(c_top, s, neck))]
    else:
        ctrl = np.array([min(a[0], s[0]) - 0.03, a[1] + 0.25 * (s[1] - a[1])])
        chain += [("armhole_left", _quad_bezier(a, ctrl, s, 12)),
                  ("seam_shoulder_left", _pts(s, neck))]
    return chain


def _neck_curve(half_width: float, depth: float, t_end: float = math.pi / 2, n: int = 12) -> np.ndarray:
    """Quarter ellipse from the left neck side point ``(half_width, 0)`` towards ``(0, -depth)``."""
    t = np.linspace(0.0, t_end, n)
    return np.stack([half_width * np.cos(t), -depth * np.sin(t)], axis=1)


def _full_neckline(half_width: float, depth: float) -> np.ndarray:
    q = _neck_curve(half_width, depth)
    m = q[::-1].copy()
    m[:, 0] *= -1
    return _pts(q, m)


def _shirt(p: ShirtParams) -> tuple[list, list]:
    chain = _shirt_left_chain(p)
    hw = p.hem_circumference / 4
    hem = ("hem", np.array([[-hw, -p.length], [hw, -p.length]]))
    nw = p.neck_width / 2
    back = _symmetric(chain, ("neckline", _full_neckline(nw, p.back_neck_depth)), hem)
    if not isinstance(p, OpenShirtParams):
        front = [_symmetric(chain, ("neckline", _full_neckline(nw, p.front_neck_depth)), hem)]
        return front, [back]
    g = p.opening_gap / 2
    t_end = math.acos(g / nw)
    neck = _neck_curve(nw, p.front_neck_depth, t_end)
    bottom_v = -p.length
    left = [("hem_left", np.array([[g, bottom_v], [hw, bottom_v]])),
            *chain,
            ("neckline_left", neck),
            ("opening_left", np.array([neck[-1], [g, bottom_v]]))]
    right = _mirrored_chain(left)
    return [left, right], [back]


_BUILDERS = {"skirt": _skirt, "trousers": _trousers, "shirt": _shirt, "open_shirt": _shirt}


# --------------------------------------------------------------------------------------------------
# Construction and validation
# --------------------------------------------------------------------------------------------------


def make_pattern(category: str, params: Any = None) -> Pattern:
    """Build the sewing pattern of a garment.

    Args:
        category: One of :data:`CATEGORIES`.
        params: The category's parameter dataclass (see :data:`PARAMS_CLASSES`), a dict of its fields,
            or ``None`` for the defaults.

    Returns:
        The validated :class:`Pattern` (UV units).

    Raises:
        ValueError: Unknown category, parameters out of range, or a parameter combination whose panels
            self-intersect, leave the UV square or come closer than 1 cm to themselves.
    """
    check_category(category)
    cls = PARAMS_CLASSES[category]
    if params is None:
        params = cls()
    elif isinstance(params, Mapping):
        params = cls(**params)
    elif type(params) is not cls:
        raise ValueError(f"make_pattern({category!r}) needs {cls.__name__}, got {type(params).__name__}")
    scale, top = CATEGORY_SCALE[category], CATEGORY_TOP_V[category]
    front, back = _BUILDERS[category](params)
    offset = np.array([0.0, top])

    def to_outline(chain: list[tuple[str, np.ndarray]]) -> Outline:
        return Outline(tuple(Segment(label, pts / scale + offset) for label, pts in chain))

    pattern = Pattern(category, params, (tuple(map(to_outline, front)), tuple(map(to_outline, back))))
    validate_pattern(pattern)
    return pattern


def validate_pattern(pattern: Pattern) -> None:
    """Check a pattern's outlines; raise ``ValueError`` saying what is wrong.

    Checks: each outline closed, counter-clockwise and simple, inside ``[-0.95, 0.95]^2``, at least
    1 cm clearance between non-adjacent edges, unique labels per panel, and every seam present on both
    panels with equal length.
    """
    name = f"{pattern.category} pattern ({type(pattern.params).__name__})"
    for pname, outlines in zip(PANEL_NAMES, pattern.panels):
        labels = [s.label for o in outlines for s in o.segments]
        if len(set(labels)) != len(labels):
            raise ValueError(f"{name}: duplicate segment labels on the {pname} panel: {labels}")
        for o in outlines:
            segs = o.segments
            for s0, s1 in zip(segs, segs[1:] + segs[:1]):
                if not np.allclose(s0.points[-1], s1.points[0], atol=1e-9):
                    raise ValueError(f"{name}: {pname} outline not closed between {s0.label} and {s1.label}")
            pts = o.points()
            if np.abs(pts).max() > _UV_LIMIT:
                raise ValueError(f"{name}: {pname} panel leaves the UV square [-{_UV_LIMIT}, {_UV_LIMIT}]^2 "
                                 f"(max |uv| {np.abs(pts).max():.3f}); reduce the garment's size")
            if o.signed_area() <= 0:
                raise ValueError(f"{name}: {pname} outline is not counter-clockwise")
            gap = _min_nonadjacent_distance(pts, 2.0 * _MIN_CLEARANCE_M / pattern.scale)
            if gap * pattern.scale < _MIN_CLEARANCE_M:
                raise ValueError(f"{name}: {pname} outline self-intersects or comes {gap * pattern.scale:.4f} m "
                                 "close to itself (check sleeve_length/sleeve_angle_deg/widths)")
    back = pattern.segments(1)
    for label in pattern.seam_labels():
        if label not in back:
            raise ValueError(f"{name}: seam {label!r} has no partner on the back panel")
        lf, lb = pattern.segments(0)[label].length(), back[label].length()
        if abs(lf - lb) > 1e-9 * max(lf, 1.0):
            raise ValueError(f"{name}: seam {label!r} lengths differ (front {lf:.6f}, back {lb:.6f} UV)")
    front_seams = set(pattern.seam_labels())
    extra = [lab for lab in back if lab.startswith(SEAM_PREFIX) and lab not in front_seams]
    if extra:
        raise ValueError(f"{name}: back seams without a front partner: {extra}")


def _min_nonadjacent_distance(pts: np.ndarray, skip_arc: float) -> float:
    """Smallest distance between two edges of the closed polygon ``pts (N, 2)`` that are more than
    ``skip_arc`` apart along the outline (0 when any two non-adjacent edges cross). ``O(N^2)``."""
    a, b = pts, np.roll(pts, -1, axis=0)
    n = len(pts)
    i, j = np.triu_indices(n, k=2)
    keep = ~((i == 0) & (j == n - 1))
    i, j = i[keep], j[keep]
    p1, p2, q1, q2 = a[i], b[i], a[j], b[j]

    def cross(o: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return (x[:, 0] - o[:, 0]) * (y[:, 1] - o[:, 1]) - (x[:, 1] - o[:, 1]) * (y[:, 0] - o[:, 0])

    d1, d2 = cross(q1, q2, p1), cross(q1, q2, p2)
    d3, d4 = cross(p1, p2, q1), cross(p1, p2, q2)
    if np.any((d1 * d2 < 0) & (d3 * d4 < 0)):
        return 0.0

    def point_seg(p: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
        e = s1 - s0
        t = np.clip(np.einsum("ij,ij->i", p - s0, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-30), 0, 1)
        return np.linalg.norm(p - (s0 + t[:, None] * e), axis=1)

    dist = np.minimum.reduce([point_seg(p1, q1, q2), point_seg(p2, q1, q2),
                              point_seg(q1, p1, p2), point_seg(q2, p1, p2)])
    # Edges close along the outline (a corner, a small curve) are legitimately close: only pairs
    # separated by more than `skip_arc` of outline count.
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(b - a, axis=1))])
    perimeter = s[-1]
    sep = np.minimum(s[j] - s[i + 1], perimeter - (s[j + 1] - s[i]))
    dist = dist[sep > skip_arc]
    return float(dist.min()) if dist.size else math.inf


# --------------------------------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------------------------------


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi)) if hi > lo else float(lo)


def _clip_to_range(cls: type, name: str, value: float) -> float:
    lo, hi = cls.RANGES[name]
    return float(min(max(value, lo), hi))


def _draw(category: str, rng: np.random.Generator, body: BodyMeasurements) -> dict[str, float]:
    """One unconstrained draw of garment sizes fitted to ``body`` (may still be invalid)."""
    b = body
    if category == "skirt":
        waist = b.waist_circumference + _u(rng, 0.02, 0.08)
        hip = max(b.hip_circumference + _u(rng, 0.04, 0.16), waist)
        hip_depth = max(b.waist_height - b.hip_height + _u(rng, -0.02, 0.02), 0.1)
        length = _u(rng, 0.32, 0.95)
        flare = rng.choice(["straight", "a_line", "flared"], p=[0.3, 0.45, 0.25])
        lo, hi = {"straight": (0.92, 1.05), "a_line": (1.1, 1.5), "flared": (1.5, 2.2)}[flare]
        hem = hip * _u(rng, lo, hi) * (1.0 + 0.3 * (length - 0.3))
        return dict(waist_circumference=waist, hip_circumference=hip, hip_depth=hip_depth, length=length,
                    hem_circumference=max(hem, 0.9 * hip), front_waist_dip=_u(rng, 0.0, 0.03))
    if category == "trousers":
        waist = b.waist_circumference + _u(rng, 0.02, 0.08)
        leg_room = 2.0 * (b.thigh_circumference + _u(rng, 0.04, 0.14))
        hip = max(b.hip_circumference + _u(rng, 0.06, 0.16), leg_room, waist)
        hip_depth = max(b.waist_height - b.hip_height + _u(rng, -0.02, 0.02), 0.1)
        rise = max(b.waist_height - b.crotch_height + _u(rng, 0.01, 0.05), hip_depth + 0.02)
        knee_depth = b.waist_height - b.knee_height
        style = rng.choice(["shorts", "capri", "long"], p=[0.25, 0.15, 0.6])
        max_len = b.waist_height - 0.03
        length = {"shorts": _u(rng, rise + 0.08, knee_depth - 0.05),
                  "capri": _u(rng, knee_depth + 0.08, 0.5 * (knee_depth + max_len)),
                  "long": _u(rng, max_len - 0.10, max_len)}[str(style)]
        leg = hip / 4
        knee_width = _u(rng, max(b.knee_circumference / 2 + 0.02, 0.14), leg - 0.035)
        if length <= knee_depth + 0.04:  # shorts: the hem is on the thigh
            frac = (length - rise) / (knee_depth - rise)
            need = (1 - frac) * (b.thigh_circumference / 2 + 0.02) + frac * knee_width
            hem_width = _u(rng, need, leg * 1.05)
        else:
            hem_width = knee_width * _u(rng, 0.7, 1.0) if rng.random() < 0.6 else knee_width * _u(rng, 1.0, 1.6)
            hem_width = max(hem_width, 0.16)
        return dict(waist_circumference=waist, hip_circumference=hip, hip_depth=hip_depth, rise=rise,
                    length=length, knee_depth=knee_depth, knee_width=knee_width, hem_width=hem_width,
                    back_waist_rise=_u(rng, 0.0, 0.04))
    # shirt / open_shirt
    chest = b.chest_circumference + _u(rng, 0.06, 0.30)
    # hem between the crotch and the waist (_u needs lo < hi: with the bounds the other way round it
    # returned waist - 2 cm for every shirt)
    length = b.neck_height - _u(rng, b.crotch_height + 0.02, b.waist_height - 0.02)
    hem_height = b.neck_height - length
    need_hem = b.hip_circumference if hem_height < b.hip_height + 0.08 else b.waist_circumference
    hem = max(chest * _u(rng, 0.92, 1.12), need_hem + _u(rng, 0.06, 0.16))
    shoulder_drop = max(b.neck_height - b.shoulder_height + _u(rng, -0.02, 0.01), 0.0)
    shoulder = max(b.shoulder_width + _u(rng, -0.02, 0.06), chest / 2 - 0.1)  # loose: dropped shoulder
    neck = _u(rng, 0.14, min(0.22, shoulder - 0.1))
    sleeve_length = 0.0 if rng.random() < 0.2 else _u(rng, 0.12, min(b.arm_length * 1.05, 0.64))
    angle = _u(rng, 30.0, 50.0)
    sleeve_width = _u(rng, 0.10, 0.20) if sleeve_length < 0.4 else _u(rng, 0.085, 0.15)
    armhole = _u(rng, 0.18, 0.26)
    if sleeve_length > 0:  # deepen the armhole until the sleeve is >= 15 cm wide at the armpit
        t = math.radians(angle)
        over = (chest / 4 - shoulder / 2) * math.sin(t)  # armpit outside the shoulder point narrows the sleeve
        armhole = max(armhole, (0.15 + over) / math.cos(t))
        reach = (chest / 4 - shoulder / 2) * math.cos(t) + armhole * math.sin(t)
        sleeve_length = max(sleeve_length, reach + _u(rng, 0.05, 0.1))  # >= 5 cm of under-arm seam
    out = dict(chest_circumference=chest, hem_circumference=hem, length=length, shoulder_width=shoulder,
               shoulder_drop=shoulder_drop, neck_width=neck, front_neck_depth=_u(rng, 0.06, 0.2),
               back_neck_depth=_u(rng, 0.015, 0.04), armhole_depth=armhole, sleeve_length=sleeve_length,
               sleeve_width=sleeve_width, sleeve_angle_deg=angle)
    if category == "open_shirt":
        out["opening_gap"] = _u(rng, 0.005, 0.05)
    return out


def sample_params(category: str, rng: np.random.Generator, body: BodyMeasurements | None = None,
                  max_tries: int = 100) -> Any:
    """Draw random, valid garment parameters that fit ``body`` with positive ease.

    Panel half-widths exceed a quarter of the body's girth at every level the garment covers (chest,
    waist, hips; trouser legs: thigh and knee), so the garment can be draped on that body.

    Args:
        category: One of :data:`CATEGORIES`.
        rng: Source of randomness.
        body: Body to fit; ``None`` uses the default anny body's :class:`BodyMeasurements`.
        max_tries: Draws to attempt before giving up.

    Returns:
        The category's parameter dataclass; ``make_pattern(category, params)`` succeeds on it.

    Raises:
        ValueError: Unknown category, or no valid draw for this body in ``max_tries`` (e.g. a body far
            outside the parameter ranges).
    """
    check_category(category)
    body = BodyMeasurements() if body is None else body
    cls = PARAMS_CLASSES[category]
    last_error = ""
    for _ in range(max_tries):
        raw = _draw(category, rng, body)
        values = {k: (0.0 if (k in cls.ALLOW_ZERO and v == 0.0) else _clip_to_range(cls, k, v))
                  for k, v in raw.items()}
        try:
            params = cls(**values)
            make_pattern(category, params)
        except ValueError as err:
            last_error = str(err)
            continue
        return params
    raise ValueError(f"could not sample valid {category} parameters for {body} in {max_tries} tries: {last_error}")


def sample_pattern(category: str, rng: np.random.Generator, body: BodyMeasurements | None = None) -> Pattern:
    """``make_pattern(category, sample_params(category, rng, body))``."""
    return make_pattern(category, sample_params(category, rng, body))
