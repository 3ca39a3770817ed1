"""Per-vertex shadow bits per sun time step, and their packings.

The seed system's layout: 23 bits per float32 word (23 steps), 4 words = 92 steps; step t
is bit ``t mod 23`` of word ``t div 23`` and decodes exactly in float32 as
``floor(word / 2**bit) mod 2`` — every integer below 2**24 is a float32. Also plain uint32
words (32 steps each) for runtimes with integer attributes.
"""

import math
import time

import numpy as np

from meshprep.core import tolerance
from meshprep.core.rays import EmbreeRays

BITS_PER_FLOAT = 23


def pack_float23(bits):
    """(n_verts, n_words) float32 from ``bits`` (n_verts, n_steps) bool: 23 steps a word."""
    bits = np.asarray(bits, bool)
    n, steps = bits.shape
    words = max(1, math.ceil(steps / BITS_PER_FLOAT))
    out = np.zeros((n, words), np.int64)
    for t in range(steps):
        out[:, t // BITS_PER_FLOAT] |= bits[:, t].astype(np.int64) << (t % BITS_PER_FLOAT)
    return out.astype(np.float32)


def decode_float23(words, step):
    """(n_verts,) float32 0/1: step ``step``'s bit, decoded with float32 arithmetic only, as
    a vertex shader would: floor(word / 2**bit) mod 2 (the divide-and-check-the-rest trick)."""
    w = np.asarray(words, np.float32)[:, step // BITS_PER_FLOAT]
    p = np.float32(2.0 ** (step % BITS_PER_FLOAT))
    q = np.floor(w / p)
    return q - np.float32(2.0) * np.floor(q / np.float32(2.0))


def pack_uint32(bits):
    """(n_verts, n_words) uint32 from ``bits`` (n_verts, n_steps) bool: 32 steps a word."""
    bits = np.asarray(bits, bool)
    n, steps = bits.shape
    words = max(1, math.ceil(steps / 32))
    out = np.zeros((n, words), np.uint64)
    for t in range(steps):
        out[:, t // 32] |= bits[:, t].astype(np.uint64) << np.uint64(t % 32)
    return out.astype(np.uint32)


def _shadow_tasks(rays, V, N, L, up, offset, lit, chunk=262_144):
    """Embree path: each task (one step, one run of vertices) builds its rays, casts them
    and writes its bits on one of the facade's worker threads, in compiled GIL-free loops —
    the cores spend their time in Embree. Returns the rays cast."""
    import threading

    from meshprep.bake import shadowkernels as sk

    base = rays.local(V + offset * N)  # float32, Embree's frame: the same origins every step
    normals = np.ascontiguousarray(N, np.float64)
    dirs = np.ascontiguousarray(L, np.float32)
    local = threading.local()
    n = len(V)

    def job(task):
        j, a = task
        b = min(a + chunk, n)
        buf = getattr(local, "buf", None)
        if buf is None:
            buf = local.buf = (np.empty((chunk, 3), np.float32), np.empty((chunk, 3), np.float32),
                               np.empty(chunk, np.int64))
        O, D, idx = buf
        m = sk.sun_rays(base, normals, dirs[j], a, b, O, D, idx)
        if m:
            sk.scatter_lit(lit[j], idx, rays.occluded_raw(O[:m], D[:m]), m)
        return m

    tasks = [(int(j), a) for j in up for a in range(0, n, chunk)]
    cast = int(sum(rays.map(job, tasks)))
    rays.rays_cast += cast
    return cast


def shadow_bits(vertices, normals, sun_dirs, rays, offset=None):
    """Lit (True) or not per vertex and step.

    Parameters
    ----------
    vertices : (n_verts, 3) float64 [m]; normals : (n_verts, 3) float64 [unit]
    sun_dirs : (n_steps, 3) float64 [unit, towards the sun]
    rays : the ray facade (:class:`~meshprep.core.rays.EmbreeRays`, or the numpy reference) built
        on the full-resolution occluders
    offset : float [m] — ray origin offset along the normal, against self-hits; default
        scale-aware: 64 float32 ulps at the scene's half extent (Embree's precision there),
        at least 1 mm

    Returns
    -------
    bits : (n_verts, n_steps) bool; report : dict (rays cast, rays skipped and why, seconds)
    """
    t0 = time.perf_counter()
    V = np.asarray(vertices, np.float64)
    N = np.asarray(normals, np.float64)
    L = np.asarray(sun_dirs, np.float64)
    if offset is None:
        offset = tolerance.shadow_offset(rays.extent if hasattr(rays, "extent") else float(np.ptp(V, axis=0).max()))
    lit = np.zeros((len(L), len(V)), bool)  # one row a step: contiguous writes
    up = np.flatnonzero(L[:, 2] > 0)
    skipped_down = int((len(L) - len(up)) * len(V))
    if isinstance(rays, EmbreeRays):
        cast = _shadow_tasks(rays, V, N, L, up, offset, lit)
    else:  # the numpy reference caster (tests)
        cast = 0
        base = V + offset * N
        for j in up:
            i = np.flatnonzero(N @ L[j] > 0)
            lit[j, i] = ~rays.occluded(base[i], np.broadcast_to(L[j], (len(i), 3)))
            cast += len(i)
    skipped_back = int(len(V) * len(up) - cast)
    bits = lit.T  # (n_verts, n_steps) view
    seconds = time.perf_counter() - t0
    return bits, {"shadow_rays": int(cast), "skipped_sun_down": int(skipped_down),
                  "skipped_facing_away": int(skipped_back), "shadow_seconds": round(seconds, 3),
                  "shadow_rays_per_second": round(cast / seconds, 1) if seconds > 0 else None,
                  "ray_offset_m": float(offset)}
