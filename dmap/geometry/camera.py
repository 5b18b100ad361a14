"""Front/back cameras of dmap (orthographic by default, pinhole as an option).

Both cameras follow ``docs/conventions.md``:

* pixel ``(row i, column j)`` has its centre at ``(x, y) = (j + 0.5, i + 0.5)``; ``x`` is the column,
  ``y`` the row, row 0 is the top;
* the **front** view looks along -z from the plane/point at ``z = z_front``; its depth is
  ``D_F = z_front - Z``;
* the **back** view looks along +z from ``z = z_back`` and its image is **mirrored**, so that pixel
  ``(i, j)`` of the back image covers the same world ``(X, Y)`` as pixel ``(i, j)`` of the front
  image (exactly for the orthographic camera; along the same pixel ray, up to the depth, for the
  pinhole camera); its depth is ``D_B = Z - z_back``;
* camera-frame normals: front ``(n_X, n_Y, n_Z)``, back ``(n_X, n_Y, -n_Z)``, so that a surface facing
  the camera has ``n_z > 0`` in both views.

:class:`Camera` is the protocol the stages and the core rely on (``ImageInput.camera``,
``BodyEstimate.camera``); both cameras here implement it, and so may a plugin's own.

This module imports only numpy at module level. Methods accept numpy arrays or torch tensors
(torch is imported lazily, only to recognise and build tensors) and return the same kind; the torch
path is differentiable with respect to its floating-point inputs.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Protocol, runtime_checkable

import numpy as np

from dmap._checks import is_torch

VIEWS = ("front", "back")
"""The two views every camera renders, in the order used by stacked arrays (index 0, 1)."""


@runtime_checkable
class Camera(Protocol):
    """The front/back camera pair of one image, as the stages use it (``docs/conventions.md``).

    Points are ``(N, 3)`` world coordinates in metres, pixels ``(N, 2)`` continuous ``(x, y)`` =
    (column, row) with pixel ``(i, j)``'s centre at ``(j + 0.5, i + 0.5)``, depth ``(N,)`` along the
    view axis; ``view`` is ``"front"`` or ``"back"`` (mirrored so that it overlays the front).
    Methods take and return numpy arrays or torch tensors alike.

    Attributes:
        height: image height ``H`` in pixels.
        width: image width ``W`` in pixels.
        z_front: the plane (orthographic) or the centre (pinhole) of the front view, along +z.
        z_back: the same for the back view (``z_back < z_front``).
        parallel_rays: every ray of a view is parallel to the z axis (orthographic): the mirrored
            back view then sees exactly the front view's silhouette.
    """

    height: int
    width: int
    z_front: float
    z_back: float
    parallel_rays: bool

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        ...

    def project(self, points: Any, view: str) -> tuple[Any, Any]:
        """World points to pixels ``(N, 2)`` and depth ``(N,)``."""
        ...

    def unproject(self, pixels: Any, depth: Any, view: str) -> Any:
        """Back-projection ``P^{-1}(x, y, d)``: pixels and depth to world points ``(N, 3)``."""
        ...

    def depth_of(self, points: Any, view: str) -> Any:
        """Depth ``(N,)`` of world points along the view axis."""
        ...

    def pixel_rays(self, view: str) -> tuple[np.ndarray, np.ndarray]:
        """Origins and unit directions ``(H*W, 3)`` of one ray per pixel centre, row-major."""
        ...

    def metres_per_pixel(self, depth: Any) -> Any:
        """Width in metres of a pixel at ``depth`` (shaped like ``depth``)."""
        ...

    def to_camera_normals(self, normals_world: Any, view: str) -> Any:
        """World normals ``(..., 3)`` to the view's camera frame (``n_z > 0`` faces the camera)."""
        ...

    def to_dict(self) -> dict:
        """Plain-python description (JSON-safe) that :func:`camera_from_dict` rebuilds."""
        ...


def _stack(arrays: list, like: Any):
    """Stack along the last axis with numpy or torch, following ``like``."""
    if is_torch(like):
        import torch

        return torch.stack(arrays, -1)
    return np.stack(arrays, -1)


def _check_view(view: str) -> str:
    if view not in VIEWS:
        raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
    return view


def _check_points(points: Any, name: str, dim: int):
    if points.ndim != 2 or points.shape[1] != dim:
        raise ValueError(f"{name} must have shape (N, {dim}), got {tuple(points.shape)}")


def _view_normal_sign(view: str) -> float:
    return 1.0 if _check_view(view) == "front" else -1.0


class _FrontBackCamera:
    """Shared parts of the two camera types (z-axis aligned, back view mirrored)."""

    height: int
    width: int
    center: tuple[float, float]
    z_front: float
    z_back: float

    def _validate_common(self) -> None:
        if int(self.height) <= 0 or int(self.width) <= 0:
            raise ValueError(f"height and width must be positive, got {self.height}x{self.width}")
        if not self.z_front > self.z_back:
            raise ValueError(f"z_front ({self.z_front}) must be greater than z_back ({self.z_back})")
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "center", (float(self.center[0]), float(self.center[1])))
        object.__setattr__(self, "z_front", float(self.z_front))
        object.__setattr__(self, "z_back", float(self.z_back))

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return (self.height, self.width)

    def pixel_centers(self) -> np.ndarray:
        """Continuous pixel coordinates of every pixel centre, row-major.

        Returns:
            ``(H*W, 2) float64`` array of ``(x, y) = (j + 0.5, i + 0.5)``, pixel ``(i, j)`` at row
            ``i * W + j``.
        """
        jj, ii = np.meshgrid(np.arange(self.width), np.arange(self.height))
        return np.stack([jj.ravel() + 0.5, ii.ravel() + 0.5], -1).astype(np.float64)

    def depth_of(self, points: Any, view: str):
        """Depth of world points along the view axis.

        Args:
            points: ``(N, 3)`` world points.
            view: ``'front'`` or ``'back'``.

        Returns:
            ``(N,)`` depth ``z_front - Z`` (front) or ``Z - z_back`` (back).
        """
        z = points[..., 2]
        return self.z_front - z if _check_view(view) == "front" else z - self.z_back

    def _z_of_depth(self, depth: Any, view: str):
        return self.z_front - depth if _check_view(view) == "front" else depth + self.z_back

    def to_camera_normals(self, normals_world: Any, view: str):
        """World normals to the view's camera frame (``conventions.md``).

        Args:
            normals_world: ``(..., 3)`` world-frame normals.
            view: ``'front'`` -> ``(n_X, n_Y, n_Z)``; ``'back'`` (mirrored) -> ``(n_X, n_Y, -n_Z)``.

        Returns:
            ``(..., 3)`` camera-frame normals (a surface facing the camera has ``n_z > 0``).
        """
        s = _view_normal_sign(view)
        if s > 0:
            return normals_world * 1.0
        return _stack([normals_world[..., 0], normals_world[..., 1], -normals_world[..., 2]],
                      normals_world)

    def to_world_normals(self, normals_camera: Any, view: str):
        """Inverse of :meth:`to_camera_normals` (the map is its own inverse).

        Args:
            normals_camera: ``(..., 3)`` camera-frame normals of ``view``.
            view: ``'front'`` or ``'back'``.

        Returns:
            ``(..., 3)`` world-frame normals.
        """
        return self.to_camera_normals(normals_camera, view)

    def to_dict(self) -> dict:
        """Plain-python description (JSON-safe); ``type`` names the class."""
        d = dataclasses.asdict(self)  # type: ignore[call-overload]
        d["center"] = list(d["center"])
        d["type"] = type(self).__name__
        return d


@dataclasses.dataclass(frozen=True)
class OrthographicCamera(_FrontBackCamera):
    """Orthographic front/back camera spanning a fixed metric extent (the default camera).

    World ``X = cx + (x - W/2) * s`` and ``Y = cy - (y - H/2) * s`` with ``s = extent / W`` metres
    per pixel, for continuous pixel coordinates ``(x, y)`` (pixel centres at ``j + 0.5, i + 0.5``).

    Attributes:
        height: image height ``H`` in pixels.
        width: image width ``W`` in pixels.
        extent: metres spanned by the full image width (pixels are square).
        center: world ``(cx, cy)`` at the image centre.
        z_front: the plane the front view looks from (rays start there, along -z).
        z_back: the plane the back view looks from (rays start there, along +z).
    """

    height: int
    width: int
    extent: float
    center: tuple[float, float] = (0.0, 0.0)
    z_front: float = 2.0
    z_back: float = -2.0

    parallel_rays = True  # a class attribute, not a field

    def __post_init__(self) -> None:
        self._validate_common()
        if not self.extent > 0:
            raise ValueError(f"extent must be positive, got {self.extent}")
        object.__setattr__(self, "extent", float(self.extent))

    @property
    def pixel_size(self) -> float:
        """Metres per pixel ``s = extent / W``."""
        return self.extent / self.width

    def metres_per_pixel(self, depth: Any):
        """``s`` at every depth, shaped like ``depth`` (numpy or torch)."""
        if is_torch(depth):
            import torch

            return torch.full_like(depth, float(self.pixel_size))
        return np.full_like(depth, float(self.pixel_size))

    def pixel_rays(self, view: str) -> tuple[np.ndarray, np.ndarray]:
        """One ray per pixel centre, row-major.

        Args:
            view: ``'front'`` or ``'back'``.

        Returns:
            origins ``(H*W, 3) float64`` on the view's plane and unit directions ``(H*W, 3)``
            (``(0, 0, -1)`` front, ``(0, 0, 1)`` back). The hit distance along a ray is the depth.
        """
        _check_view(view)
        pix = self.pixel_centers()
        depth0 = np.zeros(len(pix))
        origins = self.unproject(pix, depth0, view)
        directions = np.zeros_like(origins)
        directions[:, 2] = -1.0 if view == "front" else 1.0
        return origins, directions

    def project(self, points: Any, view: str):
        """World points to continuous pixel coordinates and depth.

        Args:
            points: ``(N, 3)`` world points.
            view: ``'front'`` or ``'back'`` (mirrored: same ``(x, y)`` as the front).

        Returns:
            pixels ``(N, 2)`` as ``(x, y)`` = (column, row), continuous, and depth ``(N,)``.
        """
        _check_points(points, "points", 3)
        s = self.pixel_size
        x = (points[:, 0] - self.center[0]) / s + self.width / 2
        y = (self.center[1] - points[:, 1]) / s + self.height / 2
        return _stack([x, y], points), self.depth_of(points, view)

    def unproject(self, pixels: Any, depth: Any, view: str):
        """Back-projection ``P^{-1}(x, y, d)`` (paper Eq. bproj).

        Args:
            pixels: ``(N, 2)`` continuous ``(x, y)``; pixel ``(i, j)``'s centre is ``(j+.5, i+.5)``.
            depth: ``(N,)`` depth along the view axis.
            view: ``'front'`` or ``'back'``.

        Returns:
            ``(N, 3)`` world points.
        """
        _check_points(pixels, "pixels", 2)
        s = self.pixel_size
        X = self.center[0] + (pixels[:, 0] - self.width / 2) * s
        Y = self.center[1] - (pixels[:, 1] - self.height / 2) * s
        return _stack([X, Y, self._z_of_depth(depth, view)], pixels)


@dataclasses.dataclass(frozen=True)
class PerspectiveCamera(_FrontBackCamera):
    """Pinhole front/back camera pair on the z axis through ``(cx, cy)``; back image mirrored.

    The front camera sits at ``(cx, cy, z_front)`` looking along -z, the back one at
    ``(cx, cy, z_back)`` looking along +z. With ``d`` the view depth (``z_front - Z`` or
    ``Z - z_back``), both project as ``x = W/2 + f (X - cx) / d``, ``y = H/2 - f (Y - cy) / d``
    (the back image mirrored so it overlays the front one). Depth stays the z-distance to the
    camera, not the ray length.

    Attributes:
        height: image height ``H`` in pixels.
        width: image width ``W`` in pixels.
        focal: focal length in pixels.
        center: world ``(cx, cy)`` of both optical axes.
        z_front: z of the front camera centre.
        z_back: z of the back camera centre.
    """

    height: int
    width: int
    focal: float
    center: tuple[float, float] = (0.0, 0.0)
    z_front: float = 3.0
    z_back: float = -3.0

    parallel_rays = False  # a class attribute, not a field

    def __post_init__(self) -> None:
        self._validate_common()
        if not self.focal > 0:
            raise ValueError(f"focal must be positive, got {self.focal}")
        object.__setattr__(self, "focal", float(self.focal))

    def metres_per_pixel(self, depth: Any):
        """``d / f``: the width of a pixel at depth ``d`` (numpy or torch, clamped to ``d >= 1e-6``)."""
        if is_torch(depth):
            return depth.clamp_min(1e-6) / float(self.focal)
        return np.maximum(depth, 1e-6) / float(self.focal)

    def camera_center(self, view: str) -> np.ndarray:
        """World position ``(3,)`` of the view's pinhole."""
        z = self.z_front if _check_view(view) == "front" else self.z_back
        return np.array([self.center[0], self.center[1], z])

    def pixel_rays(self, view: str) -> tuple[np.ndarray, np.ndarray]:
        """One ray per pixel centre from the pinhole, row-major.

        Args:
            view: ``'front'`` or ``'back'``.

        Returns:
            origins ``(H*W, 3) float64`` (all the camera centre) and unit directions ``(H*W, 3)``.
            The hit distance ``t`` along a ray relates to depth by ``d = t * |dir_z|``.
        """
        pix = self.pixel_centers()
        far = self.unproject(pix, np.ones(len(pix)), view)
        origins = np.broadcast_to(self.camera_center(view), far.shape).copy()
        directions = far - origins
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        return origins, directions

    def project(self, points: Any, view: str):
        """World points to continuous pixel coordinates and depth.

        Args:
            points: ``(N, 3)`` world points (in front of the view's camera: depth > 0).
            view: ``'front'`` or ``'back'``.

        Returns:
            pixels ``(N, 2)`` as ``(x, y)``, continuous, and depth ``(N,)`` (z-distance).
        """
        _check_points(points, "points", 3)
        d = self.depth_of(points, view)
        x = self.width / 2 + self.focal * (points[:, 0] - self.center[0]) / d
        y = self.height / 2 - self.focal * (points[:, 1] - self.center[1]) / d
        return _stack([x, y], points), d

    def unproject(self, pixels: Any, depth: Any, view: str):
        """Back-projection ``P^{-1}(x, y, d)``.

        Args:
            pixels: ``(N, 2)`` continuous ``(x, y)``.
            depth: ``(N,)`` z-distance from the view's camera.
            view: ``'front'`` or ``'back'``.

        Returns:
            ``(N, 3)`` world points.
        """
        _check_points(pixels, "pixels", 2)
        X = self.center[0] + (pixels[:, 0] - self.width / 2) * depth / self.focal
        Y = self.center[1] - (pixels[:, 1] - self.height / 2) * depth / self.focal
        return _stack([X, Y, self._z_of_depth(depth, view)], pixels)


_CAMERA_TYPES = {c.__name__: c for c in (OrthographicCamera, PerspectiveCamera)}


def camera_from_dict(d: dict) -> Camera:
    """Rebuild a camera written by ``to_dict`` (the ``type`` key picks the class).

    Raises:
        ValueError: unknown ``type`` (the known names are listed).
    """
    d = dict(d)
    name = d.pop("type", "OrthographicCamera")
    if name not in _CAMERA_TYPES:
        raise ValueError(f"unknown camera type {name!r}; known: {sorted(_CAMERA_TYPES)}")
    d["center"] = tuple(d["center"])
    return _CAMERA_TYPES[name](**d)


def _from_dict(cls, d: dict):
    cam = camera_from_dict(d)
    if not isinstance(cam, cls):
        raise ValueError(f"dict describes a {type(cam).__name__}, not a {cls.__name__}")
    return cam


OrthographicCamera.from_dict = classmethod(_from_dict)  # type: ignore[attr-defined]
PerspectiveCamera.from_dict = classmethod(_from_dict)  # type: ignore[attr-defined]


def frame_garment(
    vertices: Any,
    height: int = 128,
    width: int = 128,
    margin: float = 0.05,
    z_pad: float = 1.0,
) -> OrthographicCamera:
    """An orthographic camera framing a garment's bounding box (DESIGN section 7).

    The image is centred on the ``(x, y)`` bounding box of the garment and its extent is chosen so
    that the box, grown by ``margin`` (a fraction of its larger side) on every side, just fits the
    image: for a 128^2 image, the garment spans about ``128 / (1 + 2 margin)`` pixels along its
    larger side (about 1 cm per pixel for a 1.2 m garment).

    Args:
        vertices: ``(V, 3)`` garment vertices (numpy or torch), world frame, metres.
        height: image height ``H``.
        width: image width ``W``.
        margin: border on each side, as a fraction of the box's larger side (>= 0).
        z_pad: distance in metres from the garment's z range to the front/back camera planes; the
            body must lie between the planes to be rendered.

    Returns:
        The camera.
    """
    v = vertices.detach().cpu().numpy() if is_torch(vertices) else np.asarray(vertices)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must have shape (V, 3) with V > 0, got {v.shape}")
    if not np.isfinite(v).all():
        raise ValueError("vertices contain NaN or inf")
    if margin < 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    lo, hi = v.min(0).astype(np.float64), v.max(0).astype(np.float64)
    size = hi - lo
    box = max(size[0], size[1], 1e-3)
    grown_w = size[0] + 2 * margin * box
    grown_h = size[1] + 2 * margin * box
    extent = max(grown_w, grown_h * width / height)
    center = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2)
    return OrthographicCamera(
        height=height, width=width, extent=float(extent), center=center,
        z_front=float(hi[2] + z_pad), z_back=float(lo[2] - z_pad),
    )


__all__ = [
    "VIEWS",
    "Camera",
    "OrthographicCamera",
    "PerspectiveCamera",
    "camera_from_dict",
    "frame_garment",
]
