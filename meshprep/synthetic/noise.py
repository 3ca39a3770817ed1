"""Deterministic lattice value noise and fractal sums, vectorised (no global state)."""

import numpy as np

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)


def _hash(ix, iy, iz, seed):
    """Integer lattice coordinates -> uniform floats in [0, 1) (splitmix64 finaliser)."""
    with np.errstate(over="ignore"):
        h = (ix.astype(np.int64).astype(np.uint64) * _M1
             ^ iy.astype(np.int64).astype(np.uint64) * _M2
             ^ iz.astype(np.int64).astype(np.uint64) * _M3
             ^ np.uint64(seed) * np.uint64(0xD6E8FEB86659FD93))
        h ^= h >> np.uint64(30)
        h *= _M2
        h ^= h >> np.uint64(27)
        h *= _M3
        h ^= h >> np.uint64(31)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def value_noise(points, seed=0):
    """Smooth value noise in [-1, 1] at ``points`` (n, 2) or (n, 3), unit lattice spacing."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] == 2:
        p = np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], axis=-1)
    i0 = np.floor(p)
    f = p - i0
    w = f * f * f * (f * (f * 6 - 15) + 10)  # quintic fade: C2-continuous
    i0 = i0.astype(np.int64)
    out = np.zeros(p.shape[:-1])
    for dx in (0, 1):
        wx = w[..., 0] if dx else 1 - w[..., 0]
        for dy in (0, 1):
            wy = w[..., 1] if dy else 1 - w[..., 1]
            for dz in (0, 1):
                wz = w[..., 2] if dz else 1 - w[..., 2]
                out += wx * wy * wz * _hash(i0[..., 0] + dx, i0[..., 1] + dy, i0[..., 2] + dz, seed)
    return out * 2.0 - 1.0


def fbm(points, seed=0, octaves=4, lacunarity=2.0, gain=0.5):
    """Fractal sum of :func:`value_noise`, normalised to about [-1, 1]."""
    p = np.asarray(points, dtype=np.float64)
    total = np.zeros(p.shape[:-1])
    amp, norm = 1.0, 0.0
    for k in range(octaves):
        total += amp * value_noise(p * lacunarity**k, seed + 7919 * k)
        norm += amp
        amp *= gain
    return total / norm
