"""A soft sun: the share of the sun's disc each vertex sees per step, in four levels.

The seed casts one shadow ray a vertex and step, toward the sun's centre: a hard edge. The
sun is a disc 0.53 deg across, so behind an edge at distance d the shadow fades over about
``d * 0.0093`` (a 3 m wall's penumbra on the ground is about 3 cm at noon and metres at a
grazing sun). With ``--sun-samples K`` bake casts K rays a vertex and step toward points
spread evenly over the disc (a Vogel spiral: radius ``R sqrt((k + 0.5) / K)``, the golden angle
between neighbours, the same pattern every step) and keeps the visible share ``f`` in four
levels, ``round(3 f)``, in two bit-planes of the mask's layout:

- ``_SHADOWMASK`` — the hard bit, now *at least half the disc visible* (level >= 2);
- ``_SHADOWSOFT`` — a second bit that refines it: visible share ``1 - e / 3`` where the hard
  bit is set, ``e / 3`` where it is not (levels 3, 2 and 0, 1).

The runtimes decode both with the same ``floor(word / 2**bit) mod 2``; a package without
``_SHADOWSOFT`` is the seed's. The cost: K times the shadow rays (the facing and sun-down
skips still apply), one more VEC4 attribute (16 bytes a vertex for 92 steps).
"""

import math

import numpy as np

SUN_DIAMETER_DEG = 0.53
GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def disc_offsets(k, diameter_deg=SUN_DIAMETER_DEG):
    """(k, 2) angular offsets [rad] from the sun's centre: k points evenly over its disc."""
    R = 0.5 * math.radians(diameter_deg)
    j = np.arange(k, dtype=np.float64)
    r = R * np.sqrt((j + 0.5) / k)
    a = j * GOLDEN_ANGLE
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=1)


def disc_directions(sun_dirs, k, diameter_deg=SUN_DIAMETER_DEG):
    """(k, n_steps, 3) unit directions toward k points of the sun's disc at every step."""
    L = np.asarray(sun_dirs, np.float64)
    L = L / np.linalg.norm(L, axis=1, keepdims=True)
    up = np.where(np.abs(L[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = np.cross(up, L)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    w = np.cross(L, u)
    out = []
    for dx, dy in disc_offsets(k, diameter_deg):
        d = L + math.tan(dx) * u + math.tan(dy) * w
        out.append(d / np.linalg.norm(d, axis=1, keepdims=True))
    return np.stack(out)


def levels(fraction):
    """(n, steps) int8 levels 0..3 of the visible share: round(3 f)."""
    return np.clip(np.floor(3.0 * np.asarray(fraction, np.float64) + 0.5), 0, 3).astype(np.int8)


def planes(level):
    """The two bit-planes (hard, soft), each (n, steps) bool, of the levels 0..3."""
    level = np.asarray(level)
    hard = level >= 2
    soft = np.where(hard, level == 2, level == 1)
    return hard, soft


def visible_share(hard, soft):
    """The share the runtimes decode from the two bits (float32: 0, 1/3, 2/3, 1)."""
    h = np.asarray(hard, np.float32)
    e = np.asarray(soft, np.float32)
    third = np.float32(1.0 / 3.0)
    return np.where(h > 0, np.float32(1.0) - e * third, e * third).astype(np.float32)


def edge_share(x):
    """The share of a disc of unit radius on one side of a straight edge at signed distance
    ``x`` from its centre (x = -1: all of it, x = 1: none) — the analytic penumbra."""
    x = np.clip(np.asarray(x, np.float64), -1.0, 1.0)
    return (np.arccos(x) - x * np.sqrt(1.0 - x * x)) / np.pi
