"""Test data: the default curved control-point patch (kidney height below a trocar)."""

from __future__ import annotations

import numpy as np

from vf_drake.surface.grid import MIN_POINTS

def patch_height(xy, size: float = 0.15, relief: float = 0.015) -> np.ndarray:
    """Height [m] of the default test patch at offsets `xy` (..., 2) [m] from its centre.

    A shallow bowl with a saddle component and a gentle bump: about `relief` metres of relief
    over a patch `size` metres across.
    """
    xy = np.asarray(xy, dtype=float)
    r = 0.5 * size
    x, y = xy[..., 0] / r, xy[..., 1] / r
    return relief * (
        0.55 * (x * x + y * y)
        + 0.25 * (x * x - y * y)
        + 0.15 * np.exp(-4.0 * ((x - 0.3) ** 2 + (y + 0.2) ** 2))
        + 0.1 * x
    )


def sample_patch(
    n: int = 33,
    seed: int = 0,
    center=(0.55, 0.0, 0.20),
    size: float = 0.15,
    relief: float = 0.015,
    noise: float = 0.0,
) -> np.ndarray:
    """`n` unordered control points (n, 3) in B [m] on the default curved patch.

    The points are spread over a disc of diameter `size` centred at `center` (a few of them on its
    rim so the hull is large), with a minimum spacing, and shuffled. `noise` adds Gaussian noise of
    that standard deviation [m] to the heights.
    """
    if n < MIN_POINTS:
        raise ValueError(f"sample_patch: need n >= {MIN_POINTS}, got {n}")
    rng = np.random.default_rng(seed)
    center = np.asarray(center, dtype=float).reshape(3)
    r = 0.5 * size
    n_rim = max(4, n // 4)
    ang = np.sort(rng.uniform(0, 2 * np.pi, n_rim)) + rng.uniform(0, 2 * np.pi)
    pts = [np.column_stack([r * np.cos(ang), r * np.sin(ang)])]
    spacing = 0.6 * r * np.sqrt(np.pi / n)
    inner = []
    while len(inner) < n - n_rim:
        q = rng.uniform(-r, r, 2)
        if q @ q > (0.92 * r) ** 2:
            continue
        cand = np.vstack([pts[0]] + ([np.array(inner)] if inner else []))
        if np.min(np.linalg.norm(cand - q, axis=1)) < spacing:
            spacing *= 0.995  # relax slowly if the disc is crowded
            continue
        inner.append(q)
    xy = np.vstack([pts[0], np.array(inner)])
    z = patch_height(xy, size, relief)
    if noise > 0:
        z = z + rng.normal(0.0, noise, z.shape)
    p = np.column_stack([xy, z]) + center
    return p[rng.permutation(n)]


def dense_samples(surface, h: float = 1.5e-4) -> np.ndarray:
    """Dense samples (n, 3) in B of a reconstructed surface: the hull interior every h [m], its
    boundary curve every 0.01 mm: a brute-force reference for the closest-point search."""
    lo, hi = surface.hull_uv.min(0), surface.hull_uv.max(0)
    S, T = np.meshgrid(np.arange(lo[0], hi[0], h), np.arange(lo[1], hi[1], h), indexing="ij")
    uv = np.column_stack([S.ravel(), T.ravel()])
    uv = uv[surface._inside_uv(uv)]
    poly = surface.hull_uv
    edges = []
    for k in range(len(poly)):
        a, b = poly[k], poly[(k + 1) % len(poly)]
        m = int(np.ceil(np.linalg.norm(b - a) / 1e-5))
        edges.append(a + (np.arange(m) / m)[:, None] * (b - a))
    return surface.evaluate_unchecked(np.vstack([uv] + edges))
