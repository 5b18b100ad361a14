"""CPU ray casting with warp (``wp.Mesh`` + ``wp.mesh_query_ray``) for data and visibility.

Build one :class:`RayCaster` per mesh (its BVH is built once; :meth:`RayCaster.update` refits it
when the vertices move), then cast one ray per pixel with :meth:`RayCaster.cast` or, for several
meshes, keep the closest hit with :func:`cast_closest`.

warp is imported lazily (first :class:`RayCaster`), so ``import dmap.render`` stays light. Set
``WARP_CACHE_PATH`` to a project cache before the first cast; if it is unset, this module points it
at ``<repo>/.cache/warp`` when that folder exists. The kernel compiles once (a few seconds), then two
256^2 views take a few tens of milliseconds.
"""

from __future__ import annotations

import dataclasses

import numpy as np

_WARP = None
_KERNEL = None


def _warp():
    """Import and initialise warp once, with the kernel cache in the project."""
    global _WARP, _KERNEL
    if _WARP is None:
        from dmap._warp import init_warp

        wp = init_warp()

        @wp.kernel
        def _cast_kernel(
            mesh_id: wp.uint64,
            origins: wp.array(dtype=wp.vec3),
            directions: wp.array(dtype=wp.vec3),
            max_t: float,
            out_t: wp.array(dtype=float),
            out_face: wp.array(dtype=int),
            out_u: wp.array(dtype=float),
            out_v: wp.array(dtype=float),
            out_sign: wp.array(dtype=float),
        ):
            tid = wp.tid()
            hit = wp.mesh_query_ray(mesh_id, origins[tid], directions[tid], max_t)
            if hit.result:
                out_t[tid] = hit.t
                out_face[tid] = hit.face
                out_u[tid] = hit.u
                out_v[tid] = hit.v
                out_sign[tid] = hit.sign
            else:
                out_t[tid] = -1.0
                out_face[tid] = -1
                out_u[tid] = 0.0
                out_v[tid] = 0.0
                out_sign[tid] = 0.0

        _WARP, _KERNEL = wp, _cast_kernel
    return _WARP


@dataclasses.dataclass(frozen=True)
class RayHits:
    """Closest hit of each ray (one ray per pixel, row-major, in image-sized uses).

    Attributes:
        hit: ``(N,) bool`` whether the ray hit within ``max_t``.
        t: ``(N,) float32`` distance along the (unit) ray to the hit; ``inf`` where no hit.
        face: ``(N,) int64`` index of the hit face; -1 where no hit.
        barycentric: ``(N, 3) float32`` weights of the hit face's corners 0, 1, 2 (sum to 1); 0 where
            no hit. The hit point is ``sum_k barycentric[:, k] * vertices[faces[face, k]]``.
        front_facing: ``(N,) bool`` whether the ray hit the face's front (its winding normal points
            back at the ray origin).
        mesh: ``(N,) int64`` which mesh was hit (index into the list given to
            :func:`cast_closest`; 0 for a single mesh); -1 where no hit.
    """

    hit: np.ndarray
    t: np.ndarray
    face: np.ndarray
    barycentric: np.ndarray
    front_facing: np.ndarray
    mesh: np.ndarray

    def points(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Hit points ``origins + t * directions`` ``(N, 3)``; NaN where no hit."""
        t = np.where(self.hit, self.t, np.nan).astype(np.float64)
        return origins + t[:, None] * directions


class RayCaster:
    """A triangle mesh with a warp BVH on the CPU, for casting many rays at once.

    Args:
        vertices: ``(V, 3)`` float vertices (metres).
        faces: ``(F, 3)`` int vertex indices.
        device: warp device (``"cpu"``).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, device: str = "cpu"):
        wp = _warp()
        vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        faces = np.ascontiguousarray(faces, dtype=np.int32)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"vertices must have shape (V, 3), got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
            raise ValueError(f"faces must have shape (F, 3) with F > 0, got {faces.shape}")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError("faces index vertices out of range")
        if not np.isfinite(vertices).all():
            raise ValueError("vertices contain NaN or inf")
        self.device = device
        self.num_vertices = len(vertices)
        self.faces = faces.astype(np.int64)
        self._points = wp.array(vertices, dtype=wp.vec3, device=device)
        self._indices = wp.array(faces.ravel(), dtype=wp.int32, device=device)
        self._mesh = wp.Mesh(points=self._points, indices=self._indices)

    def update(self, vertices: np.ndarray) -> None:
        """Move the vertices (same topology) and refit the BVH.

        Args:
            vertices: ``(V, 3)`` new vertex positions.
        """
        vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        if vertices.shape != (self.num_vertices, 3):
            raise ValueError(f"expected vertices of shape {(self.num_vertices, 3)}, got {vertices.shape}")
        self._points.assign(vertices)
        self._mesh.refit()

    def cast(self, origins: np.ndarray, directions: np.ndarray, max_t: float = 1.0e6) -> RayHits:
        """Closest hit of every ray.

        Args:
            origins: ``(N, 3)`` ray origins.
            directions: ``(N, 3)`` ray directions (unit length, so that ``t`` is a distance).
            max_t: farthest accepted hit.

        Returns:
            :class:`RayHits` with ``N`` rows.
        """
        wp = _warp()
        n = len(origins)
        o = wp.array(np.ascontiguousarray(origins, dtype=np.float32), dtype=wp.vec3, device=self.device)
        d = wp.array(np.ascontiguousarray(directions, dtype=np.float32), dtype=wp.vec3, device=self.device)
        out_t = wp.empty(n, dtype=float, device=self.device)
        out_f = wp.empty(n, dtype=int, device=self.device)
        out_u = wp.empty(n, dtype=float, device=self.device)
        out_v = wp.empty(n, dtype=float, device=self.device)
        out_s = wp.empty(n, dtype=float, device=self.device)
        wp.launch(_KERNEL, dim=n, inputs=[self._mesh.id, o, d, float(max_t)],
                  outputs=[out_t, out_f, out_u, out_v, out_s], device=self.device)
        t, face = out_t.numpy(), out_f.numpy().astype(np.int64)
        u, v, sign = out_u.numpy(), out_v.numpy(), out_s.numpy()
        hit = face >= 0
        # warp's barycentrics: point = u * p0 + v * p1 + (1 - u - v) * p2.
        bary = np.stack([u, v, 1.0 - u - v], -1).astype(np.float32)
        bary[~hit] = 0.0
        return RayHits(
            hit=hit,
            t=np.where(hit, t, np.inf).astype(np.float32),
            face=face,
            barycentric=bary,
            front_facing=hit & (sign > 0),
            mesh=np.where(hit, 0, -1).astype(np.int64),
        )


def cast_closest(casters: list[RayCaster], origins: np.ndarray, directions: np.ndarray,
                 max_t: float = 1.0e6) -> RayHits:
    """Closest hit over several meshes (e.g. garment and body); ``mesh`` says which one.

    Args:
        casters: the meshes, as :class:`RayCaster` objects.
        origins: ``(N, 3)`` ray origins.
        directions: ``(N, 3)`` unit ray directions.
        max_t: farthest accepted hit.

    Returns:
        :class:`RayHits`; ``face`` indexes the faces of mesh ``mesh``. Ties go to the earlier mesh.
    """
    if not casters:
        raise ValueError("cast_closest needs at least one RayCaster")
    return merge_closest([c.cast(origins, directions, max_t) for c in casters])


def merge_closest(hits: list[RayHits]) -> RayHits:
    """Merge per-mesh hits of the same rays into the closest hit (ties go to the earlier mesh).

    Args:
        hits: one :class:`RayHits` per mesh, all with the same ``N`` rays.

    Returns:
        :class:`RayHits` with ``mesh`` the index into ``hits``.
    """
    t = np.stack([h.t for h in hits])  # (M, N)
    best = np.argmin(t, axis=0)
    rows = np.arange(t.shape[1])
    hit = np.isfinite(t[best, rows])

    def pick(name):
        return np.stack([getattr(h, name) for h in hits])[best, rows]

    return RayHits(
        hit=hit,
        t=t[best, rows],
        face=np.where(hit, pick("face"), -1),
        barycentric=pick("barycentric"),
        front_facing=pick("front_facing") & hit,
        mesh=np.where(hit, best, -1).astype(np.int64),
    )


__all__ = ["RayCaster", "RayHits", "cast_closest", "merge_closest"]
