"""A simple shaded RGB image for synthetic samples: Lambertian + ambient light, textured garment.

The garment albedo is a random base colour modulated by a procedural texture evaluated in the
garment's UV (pattern) space, so stripes and checks follow the panels as fabric prints do; the body
gets a skin tone; the background is a vertical gradient. Everything is drawn from one
:class:`Appearance`, itself drawn at random by :func:`sample_appearance`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

TEXTURES = ("plain", "stripes", "checks", "noise")
"""Procedural texture kinds."""

_SKIN_TONES = np.array([
    [0.98, 0.84, 0.72], [0.91, 0.72, 0.58], [0.80, 0.60, 0.45],
    [0.63, 0.45, 0.32], [0.46, 0.31, 0.21], [0.33, 0.22, 0.15],
])


@dataclasses.dataclass(frozen=True)
class Appearance:
    """Lighting and materials of one shaded image.

    Attributes:
        light_dir: ``(3,)`` unit direction *towards* the light, in the front camera frame
            (``z > 0``: from the camera's side).
        ambient: ambient fraction in ``[0, 1]``; the diffuse term gets ``1 - ambient``.
        garment_color: ``(3,)`` base albedo of the garment.
        garment_color2: ``(3,)`` second albedo of the texture (stripes, checks, noise).
        texture: one of :data:`TEXTURES`.
        frequency: pattern periods per UV unit.
        angle: stripe direction in UV space, radians.
        noise_grid: ``(G, G)`` value-noise lattice over ``[-1, 1]^2`` (used by ``'noise'``).
        skin_color: ``(3,)`` body albedo.
        background_top: ``(3,)`` background colour at the top row.
        background_bottom: ``(3,)`` background colour at the bottom row.
    """

    light_dir: np.ndarray
    ambient: float
    garment_color: np.ndarray
    garment_color2: np.ndarray
    texture: str
    frequency: float
    angle: float
    noise_grid: np.ndarray
    skin_color: np.ndarray
    background_top: np.ndarray
    background_bottom: np.ndarray


def sample_appearance(rng: np.random.Generator | int | None = None) -> Appearance:
    """Draw a random :class:`Appearance`.

    Args:
        rng: a numpy Generator or a seed.

    Returns:
        The appearance.
    """
    rng = np.random.default_rng(rng)
    theta = rng.uniform(0, np.deg2rad(60))  # angle from the view axis
    phi = rng.uniform(0, 2 * np.pi)
    light = np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    base = rng.uniform(0.1, 0.9, 3)
    second = np.clip(base + rng.choice([-1, 1]) * rng.uniform(0.25, 0.5), 0.0, 1.0) \
        if rng.random() < 0.5 else rng.uniform(0.1, 0.9, 3)
    top = rng.uniform(0.3, 1.0, 3)
    bottom = np.clip(top * rng.uniform(0.5, 1.0), 0, 1)
    skin = np.clip(_SKIN_TONES[rng.integers(len(_SKIN_TONES))] + rng.normal(0, 0.03, 3), 0, 1)
    return Appearance(
        light_dir=light, ambient=float(rng.uniform(0.2, 0.45)), garment_color=base,
        garment_color2=second, texture=str(rng.choice(TEXTURES)),
        frequency=float(rng.uniform(3.0, 12.0)), angle=float(rng.uniform(0, np.pi)),
        noise_grid=rng.random((9, 9)), skin_color=skin, background_top=top,
        background_bottom=bottom,
    )


def procedural_texture(uv: np.ndarray, appearance: Appearance) -> np.ndarray:
    """Texture weight of the second colour at UV points.

    Args:
        uv: ``(N, 2)`` pattern coordinates in ``[-1, 1]^2``.
        appearance: gives the texture kind, frequency, angle and noise lattice.

    Returns:
        ``(N,)`` weights in ``[0, 1]`` (0 = base colour, 1 = second colour).
    """
    a = appearance
    u, v = uv[:, 0], uv[:, 1]
    if a.texture == "plain":
        return np.zeros(len(uv))
    if a.texture == "stripes":
        s = u * np.cos(a.angle) + v * np.sin(a.angle)
        return (np.sin(2 * np.pi * a.frequency * s) > 0).astype(np.float64)
    if a.texture == "checks":
        k = np.floor(u * a.frequency) + np.floor(v * a.frequency)
        return (k % 2).astype(np.float64)
    if a.texture == "noise":
        g = a.noise_grid
        n = g.shape[0] - 1
        x = np.clip((u + 1) / 2 * n, 0, n - 1e-9)
        y = np.clip((v + 1) / 2 * n, 0, n - 1e-9)
        x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
        fx, fy = x - x0, y - y0
        fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)  # smoothstep
        top = g[y0, x0] * (1 - fx) + g[y0, x0 + 1] * fx
        bot = g[y0 + 1, x0] * (1 - fx) + g[y0 + 1, x0 + 1] * fx
        return top * (1 - fy) + bot * fy
    raise ValueError(f"unknown texture {a.texture!r}; known: {TEXTURES}")


def lambertian(normals: np.ndarray, albedo: np.ndarray, light_dir: np.ndarray, ambient: float) -> np.ndarray:
    """Lambertian + ambient shading ``albedo * (ambient + (1 - ambient) * max(0, n . l))``.

    Args:
        normals: ``(N, 3)`` unit normals (camera frame).
        albedo: ``(N, 3)`` colours.
        light_dir: ``(3,)`` unit direction towards the light (camera frame).
        ambient: ambient fraction.

    Returns:
        ``(N, 3)`` shaded colours.
    """
    ndotl = np.clip(normals @ np.asarray(light_dir, dtype=np.float64), 0.0, 1.0)
    return albedo * (ambient + (1.0 - ambient) * ndotl)[:, None]


def shade_image(
    appearance: Appearance,
    garment_mask: np.ndarray,
    garment_normals: np.ndarray,
    garment_uv: np.ndarray,
    body_mask: np.ndarray | None = None,
    body_normals: np.ndarray | None = None,
) -> np.ndarray:
    """Shade one view: textured garment over skin-toned body over a gradient background.

    Args:
        appearance: lights and materials.
        garment_mask: ``(H, W) bool`` visible garment pixels.
        garment_normals: ``(3, H, W)`` camera-frame normals of the garment.
        garment_uv: ``(2, H, W)`` pattern ``(u, v)`` of the garment pixels.
        body_mask: ``(H, W) bool`` visible body pixels (not covered by the garment), or None.
        body_normals: ``(3, H, W)`` camera-frame body normals, or None.

    Returns:
        ``(3, H, W) float32`` RGB in ``[0, 1]``.
    """
    a = appearance
    H, W = garment_mask.shape
    t = ((np.arange(H) + 0.5) / H)[:, None, None]
    img = (a.background_top * (1 - t) + a.background_bottom * t) * np.ones((1, W, 1))
    if body_mask is not None and body_normals is not None and body_mask.any():
        n = body_normals[:, body_mask].T
        img[body_mask] = lambertian(n, np.broadcast_to(a.skin_color, n.shape), a.light_dir, a.ambient)
    if garment_mask.any():
        n = garment_normals[:, garment_mask].T
        w = procedural_texture(garment_uv[:, garment_mask].T, a)[:, None]
        albedo = a.garment_color * (1 - w) + a.garment_color2 * w
        img[garment_mask] = lambertian(n, albedo, a.light_dir, a.ambient)
    return np.clip(img, 0.0, 1.0).transpose(2, 0, 1).astype(np.float32)


__all__ = ["TEXTURES", "Appearance", "lambertian", "procedural_texture", "sample_appearance", "shade_image"]
