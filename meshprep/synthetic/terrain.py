"""A rocky plateau around the temple: a height field on a graded grid.

Flat, weathered limestone on top (the temple's and the room's ground levelled), cliffs at
the plateau's irregular rim, and slopes falling away to a plain about 70 m below.
"""

import numpy as np

from meshprep.core.mesh import Mesh
from meshprep.synthetic.noise import fbm

EXTENT = 450.0  # half-size of the terrain square [m]
PLATEAU = (210.0, 120.0)  # semi-axes of the plateau's rim [m]
CLIFF = 70.0  # drop from the plateau to the plain [m]


def graded_axis(n_half, extent, grading=3.0):
    """(2 n_half + 1,) float64 [m]: coordinates dense at 0, sparse towards ±extent."""
    s = np.linspace(-1.0, 1.0, 2 * n_half + 1)
    return extent * np.sinh(grading * s) / np.sinh(grading)


def height(x, y, flat_regions=()):
    """Terrain height [m] at (x, y) [m]; ``flat_regions`` are (x0, y0, x1, y1, z) boxes levelled to z."""
    xy = np.stack([x, y], -1)
    warp = 0.12 * fbm(xy / 90.0, seed=5, octaves=3)
    r = np.hypot((x + 20.0) / PLATEAU[0], (y + 5.0) / PLATEAU[1]) + warp
    rim = 1.0 / (1.0 + np.exp(-(r - 1.0) / 0.025))  # 0 on the plateau, 1 on the plain
    plain = -CLIFF - 12.0 * np.clip(r - 1.0, 0, None) + 6.0 * fbm(xy / 60.0, seed=6, octaves=4)
    top = 0.6 * fbm(xy / 25.0, seed=7, octaves=5) + 0.25 * np.abs(fbm(xy / 4.0, seed=8, octaves=3))
    z = (1 - rim) * top + rim * plain
    z += 4.0 * rim * (1 - rim) * 4 * fbm(xy / 8.0, seed=9, octaves=4)  # broken rock on the cliff
    for x0, y0, x1, y1, zf in flat_regions:
        # distance outside the box, with a 6 m blend to the natural ground
        dx = np.maximum(np.maximum(x0 - x, x - x1), 0)
        dy = np.maximum(np.maximum(y0 - y, y - y1), 0)
        w = np.clip(1 - np.hypot(dx, dy) / 6.0, 0, 1)
        w = w * w * (3 - 2 * w)
        z = (1 - w) * z + w * zf
    return z


def make_ground(n_half, rng, flat_regions=()):
    """The ground mesh with albedo; ``n_half`` cells from the centre to each edge."""
    xs = graded_axis(n_half, EXTENT)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    Z = height(X, Y, flat_regions)
    V = np.stack([X, Y, Z], -1).reshape(-1, 3)
    n = len(xs)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    # albedo: limestone on top, ochre rock on the cliffs, dry scrub on the plain
    gx, gy = np.gradient(Z, xs, xs)
    slope = np.hypot(gx, gy).reshape(-1)
    low = (Z.reshape(-1) < -CLIFF * 0.6)
    var = fbm(V[:, :2] / 12.0, seed=10, octaves=4)[:, None]
    stone = np.array([0.46, 0.43, 0.38]) * (1 + 0.18 * var)
    rock = np.array([0.42, 0.33, 0.24]) * (1 + 0.2 * var)
    scrub = np.array([0.22, 0.24, 0.15]) * (1 + 0.3 * var)
    steep = np.clip((slope - 0.4) / 0.6, 0, 1)[:, None]
    albedo = (1 - steep) * np.where(low[:, None], scrub, stone) + steep * rock
    albedo *= (1 + 0.04 * rng.standard_normal(len(V)))[:, None]
    return Mesh(V, F, np.clip(albedo, 0.02, 0.9), "ground")
