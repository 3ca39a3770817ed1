"""Deterministic lattice value noise and fractal sums, vectorised (no global state)."""

import numpy as np

from meshprep.infra.compiled import exact


@exact
def _value_noise(p, seed, out):
    """:func:`value_noise` at the rows of ``p`` (n, 3): the same operations, in the same order,
    as the numpy expression it replaced (so the same bits), in one pass without temporaries."""
    M1, M2, M3 = np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
    s = np.uint64(seed) * np.uint64(0xD6E8FEB86659FD93)
    scale = float(1 << 53)
    for i in range(p.shape[0]):
        acc = 0.0
        fx, fy, fz = np.floor(p[i, 0]), np.floor(p[i, 1]), np.floor(p[i, 2])
        ix, iy, iz = np.int64(fx), np.int64(fy), np.int64(fz)
        f0, f1, f2 = p[i, 0] - fx, p[i, 1] - fy, p[i, 2] - fz
        w0 = f0 * f0 * f0 * (f0 * (f0 * 6 - 15) + 10)  # quintic fade: C2-continuous
        w1 = f1 * f1 * f1 * (f1 * (f1 * 6 - 15) + 10)
        w2 = f2 * f2 * f2 * (f2 * (f2 * 6 - 15) + 10)
        for dx in range(2):
            wx = w0 if dx else 1 - w0
            for dy in range(2):
                wy = w1 if dy else 1 - w1
                for dz in range(2):
                    wz = w2 if dz else 1 - w2
                    h = (np.uint64(ix + dx) * M1 ^ np.uint64(iy + dy) * M2 ^ np.uint64(iz + dz) * M3 ^ s)
                    h ^= h >> np.uint64(30)
                    h *= M2
                    h ^= h >> np.uint64(27)
                    h *= M3
                    h ^= h >> np.uint64(31)
                    acc += wx * wy * wz * (np.float64(h >> np.uint64(11)) / scale)
        out[i] = acc * 2.0 - 1.0


def value_noise(points, seed=0):
    """Smooth value noise in [-1, 1] at ``points`` (n, 2) or (n, 3), unit lattice spacing."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] == 2:
        p = np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], axis=-1)
    flat = np.ascontiguousarray(p.reshape(-1, 3))
    out = np.empty(len(flat))
    _value_noise(flat, int(seed), out)
    return out.reshape(p.shape[:-1])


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
