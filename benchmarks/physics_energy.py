"""Time one ``L_phys`` energy-plus-gradient evaluation on a ~3k-vertex garment.

Run ``python benchmarks/physics_energy.py [--threads 1] [--repeats 30]``. The garment is a 55 x 55
vertex sheet (3,025 vertices, 5,832 faces) bent over a 10,242-vertex sphere body of radius 0.3 m
(an icosphere, about anny's 13.7k vertices in size), so every term, collision included, is active.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import trimesh

from dmap.physics.energies import collision_energy, nearest_body_points
from dmap.physics.loss import PhysicsLoss
from dmap.physics.rest import RestState


def make_scene(n: int = 55, dtype: torch.dtype = torch.float32):
    """A ``n x n`` sheet pattern (0.8 m square) and its posed positions wrapped on a sphere."""
    u, v = np.meshgrid(np.linspace(-0.4, 0.4, n), np.linspace(-0.4, 0.4, n))
    pos = np.stack([u.ravel(), v.ravel()], axis=1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    rest = RestState.from_panels(pos, faces, np.arange(n * n), dtype=dtype)
    # wrap the sheet over the front of the sphere (slightly inside in places), plus some wrinkles
    radius = 0.3
    lon, lat = pos[:, 0] / radius, pos[:, 1] / radius
    r = radius + 0.003 * np.sin(25 * pos[:, 0]) * np.cos(19 * pos[:, 1])
    x = np.stack([r * np.sin(lon) * np.cos(lat), 1.0 + r * np.sin(lat), r * np.cos(lon) * np.cos(lat)], axis=1)
    body = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    body_v = torch.tensor(body.vertices + [0.0, 1.0, 0.0], dtype=dtype)
    body_n = torch.tensor(np.asarray(body.vertex_normals), dtype=dtype)
    return rest, torch.tensor(x, dtype=dtype), body_v, body_n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--float64", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dtype = torch.float64 if args.float64 else torch.float32
    rest, x0, body_v, body_n = make_scene(dtype=dtype)
    loss = PhysicsLoss(rest, body_vertices=body_v, body_normals=body_n)

    def step() -> dict[str, torch.Tensor]:
        x = x0.clone().requires_grad_(True)
        terms = loss(x)
        terms["total"].backward()
        return terms

    def timed(fn) -> float:
        fn()
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        return 1e3 * float(np.median(times))

    terms = step()
    total_ms = timed(step)
    nn_ms = timed(lambda: nearest_body_points(x0, body_v, loss._tree))
    def collision_step() -> None:
        collision_energy(x0.clone().requires_grad_(True), body_v, body_n, tree=loss._tree).backward()

    coll_ms = timed(collision_step)
    print(f"garment {rest.num_vertices} vertices / {rest.faces.shape[0]} faces, body {body_v.shape[0]} vertices, "
          f"{dtype}, {args.threads} thread(s)")
    print("terms (J): " + ", ".join(f"{k}={v.item():.4g}" for k, v in terms.items()))
    print(f"PhysicsLoss forward+backward: {total_ms:.2f} ms (median of {args.repeats})")
    print(f"  of which nearest-neighbour query: {nn_ms:.2f} ms; collision term fwd+bwd: {coll_ms:.2f} ms")


if __name__ == "__main__":
    main()
