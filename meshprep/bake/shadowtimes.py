"""Continuous shadows in time: when, between two shadow steps, each vertex's shadow state
changes — found by bisection with extra rays and stored as one more VEC4 attribute.

The seed's mask holds one bit a step, so a shadow edge stands still for a step (about nine
minutes of a summer day at 92 steps) and then jumps. Where a vertex's bits differ at steps
t and t + 1, the sun is followed between them along its path (the lapse table's entries,
interpolated on the great circle between neighbours), and the time of the change is halved
``log2(S)`` times with one shadow ray each: the change lies in one of ``S`` equal parts of
the step (``S``, the *subdivisions*, a power of two: 32 for 92 steps).

Layout (``_SHADOWTIME``, four float32 per vertex, 16 bytes: the size of the mask itself):
every float holds two 12-bit codes, ``hi * 4096 + lo`` (below 2**24: exact in float32), so
a vertex keeps up to eight changes, in time order. A code is ``t * S + q``: the change lies
in part ``q`` of the step from t to t + 1; the runtime places it at the part's middle,
``t + (q + 0.5) / S`` (so within half a part, ``1 / (2 S)`` of a step, of the bisection's
answer). Unused codes are 4095, which names no step (``S`` is the largest power of two
with ``steps * S < 4096``). A change beyond the eighth of a vertex's day is not stored;
the runtime switches such a vertex at the middle of the step.

The runtime, at a continuous step position ``s`` (between steps ``t = floor(s)`` and t + 1,
fraction ``f = s - t``): where the two steps' bits agree, that bit; where they differ, the
first before the change and the second after it. At a step (f = 0) that is the mask's own
bit: the continuous shadows agree with the seed's at every step.

What bisection cannot see: a state that changes twice within one step (a thin occluder
crossing the sun in less than a step) is invisible to the mask and to this — the report
counts the changes refined and those not stored, and gives the tolerance in minutes.
"""

import math
import time

import numpy as np

from meshprep.core.clock import minutes_of

CODE_BITS = 12
CODE_RANGE = 1 << CODE_BITS  # 4096
UNUSED = CODE_RANGE - 1  # 4095: names no step
SLOTS = 8  # two codes a float, one VEC4


def subdivisions(n_steps):
    """int: the parts of a step a change is placed in — the largest power of two ``S`` with
    ``n_steps * S < 4096`` (so that every code is below the unused 4095)."""
    n_steps = int(n_steps)
    if not 1 <= n_steps < CODE_RANGE // 2:
        raise ValueError(f"continuous shadows store up to {CODE_RANGE // 2 - 1} shadow steps, got {n_steps}")
    s = 1
    while n_steps * s * 2 < CODE_RANGE:
        s *= 2
    return s


def slerp(a, b, u):
    """Unit vectors on the great circle from ``a`` to ``b`` (each (m, 3)) at fractions ``u``
    (m,); the straight normalised blend where the two nearly coincide."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    u = np.asarray(u, np.float64)[:, None]
    cos = np.clip(np.sum(a * b, axis=1, keepdims=True), -1.0, 1.0)
    omega = np.arccos(cos)
    small = omega < 1e-9
    sin = np.where(small, 1.0, np.sin(omega))
    wa = np.where(small, 1.0 - u, np.sin((1.0 - u) * omega) / sin)
    wb = np.where(small, u, np.sin(u * omega) / sin)
    d = wa * a + wb * b
    return d / np.linalg.norm(d, axis=1, keepdims=True)


class SunPath:
    """The sun's direction at any step position of a lapse table: its entries' directions,
    interpolated on the great circle between neighbouring entries. Step ``t`` is entry
    ``t * sky_per_step`` (the sky stage spaces the entries evenly over the sunlit day, and a
    step starts at its first entry), so step position ``s`` is entry position
    ``s * sky_per_step``."""

    def __init__(self, lapse):
        self.per = int(lapse["sky_per_step"])
        self.steps = int(lapse["shadow_steps"])
        self.dirs = np.array([e["sun_direction_enu"] for e in lapse["entries"]], np.float64)
        self.dirs /= np.linalg.norm(self.dirs, axis=1, keepdims=True)

    def entry_position(self, s):
        return np.clip(np.asarray(s, np.float64) * self.per, 0.0, len(self.dirs) - 1)

    def __call__(self, s):
        """(m, 3) unit directions towards the sun at step positions ``s`` (m,)."""
        p = self.entry_position(np.atleast_1d(s))
        if len(self.dirs) == 1:
            return np.repeat(self.dirs, len(p), axis=0)
        k = np.minimum(np.floor(p).astype(np.int64), len(self.dirs) - 2)
        return slerp(self.dirs[k], self.dirs[k + 1], p - k)

    def interpolation_error_deg(self):
        """float: the largest angle [deg] between an entry and the great circle between its
        two neighbours, half-way — the interpolation's error measured over twice the gap it
        bridges (0 with fewer than three entries)."""
        d = self.dirs
        if len(d) < 3:
            return 0.0
        mid = slerp(d[:-2], d[2:], np.full(len(d) - 2, 0.5))
        cos = np.clip(np.sum(mid * d[1:-1], axis=1), -1.0, 1.0)
        return float(np.degrees(np.arccos(cos)).max())


def lit_at(rays, base, normals, dirs):
    """(m,) bool: lit by the sun from directions ``dirs`` (m, 3): sun up, the normal facing it
    and the shadow ray free — the definition of the mask's bits. ``base`` (m, 3) are the
    offset origins. Returns (lit, rays cast)."""
    lit = (dirs[:, 2] > 0) & (np.sum(normals * dirs, axis=1) > 0)
    i = np.flatnonzero(lit)
    if len(i):
        lit[i] = ~rays.occluded(base[i], dirs[i])
    return lit, len(i)


def change_times(vertices, normals, bits, path, rays, offset):
    """The parts of the step in which each vertex's shadow state changes, by bisection.

    Parameters
    ----------
    vertices, normals : (n, 3) float64 — as the mask was cast
    bits : (n, steps) bool — the mask (:func:`meshprep.bake.shadows.shadow_bits`)
    path : :class:`SunPath`; rays : the ray facade of the occluders; offset : float [m] —
        the shadow rays' origin offset (the mask's)

    Returns
    -------
    vertex, step, part : (m,) int64 — every change (the vertex, the step t it follows, the
        part q of the step from t to t + 1 it lies in), vertex-major, in time order
    figures : dict
    """
    t0 = time.perf_counter()
    bits = np.asarray(bits, bool)
    n, steps = bits.shape
    S = subdivisions(steps)
    v, t = np.nonzero(bits[:, 1:] != bits[:, :-1])
    v, t = v.astype(np.int64), t.astype(np.int64)
    b0 = bits[v, t]
    lo, hi = t.astype(np.float64), t + 1.0
    base = np.asarray(vertices, np.float64)[v] + offset * np.asarray(normals, np.float64)[v]
    N = np.asarray(normals, np.float64)[v]
    cast = 0
    for _ in range(int(round(math.log2(S)))):
        mid = 0.5 * (lo + hi)
        lit, k = lit_at(rays, base, N, path(mid))
        cast += k
        before = lit == b0  # the change is later than mid
        lo = np.where(before, mid, lo)
        hi = np.where(before, hi, mid)
    part = np.clip(np.floor((lo - t) * S + 0.5).astype(np.int64), 0, S - 1)
    return v, t, part, {"changes": int(len(v)), "subdivisions": S, "bisection_rays": int(cast),
                        "bisection_seconds": round(time.perf_counter() - t0, 3)}


def pack(n_verts, vertex, step, part, S):
    """(n_verts, 4) float32 ``_SHADOWTIME`` from the changes (vertex-major, time order):
    each vertex's first eight codes, two a float; returns (words, changes not stored)."""
    codes = np.full((n_verts, SLOTS), UNUSED, np.int64)
    vertex = np.asarray(vertex, np.int64)
    if len(vertex):
        first = np.r_[True, vertex[1:] != vertex[:-1]]
        start = np.flatnonzero(first)
        rank = np.arange(len(vertex)) - np.repeat(start, np.diff(np.r_[start, len(vertex)]))
        keep = rank < SLOTS
        codes[vertex[keep], rank[keep]] = np.asarray(step, np.int64)[keep] * S + np.asarray(part, np.int64)[keep]
        dropped = int((~keep).sum())
    else:
        dropped = 0
    words = (codes[:, 0::2] * CODE_RANGE + codes[:, 1::2]).astype(np.float32)
    return words, dropped


def unpack(words):
    """(n, 8) int64 codes from ``_SHADOWTIME`` words (n, 4) — the shader's decoding."""
    w = np.asarray(words, np.float32)
    hi = np.floor(w / np.float32(CODE_RANGE))
    lo = w - hi * np.float32(CODE_RANGE)
    out = np.empty((len(w), SLOTS), np.int64)
    out[:, 0::2] = hi
    out[:, 1::2] = lo
    return out


def continuous_state(b0, b1, times, step, fraction, S):
    """(n,) float32: the shadow state at step position ``step + fraction`` from the states at
    the two steps ``b0`` and ``b1`` (bits, or a soft sun's visible shares): ``b0`` before the
    vertex's stored change, ``b1`` after it (the middle of the step where none is stored) —
    float32 arithmetic as the shaders compute it (the numpy reference of the GLSL and the web
    viewer's shader)."""
    f32 = np.float32
    b0, b1 = np.asarray(b0, np.float32), np.asarray(b1, np.float32)
    codes = unpack(times).astype(np.float32)
    change = np.full(len(b0), f32(0.5), np.float32)
    for i in range(SLOTS):
        c = codes[:, i]
        own = np.floor(c / f32(S)) == f32(step)
        change = np.where(own, (c - f32(step) * f32(S) + f32(0.5)) / f32(S), change)
    return np.where((b0 != b1) & (f32(fraction) >= change), b1, b0).astype(np.float32)


def figures(vertex_count, bisect, dropped, vertices_changing, steps, lapse, path_error_deg):
    """The report's ``continuous_shadows`` block: the changes found, stored and not stored,
    the tolerance in minutes of the day, the attribute's size against the mask's."""
    entries = lapse["entries"]
    per = int(lapse["sky_per_step"])
    day = minutes_of(entries[-1]["time_local"]) - minutes_of(entries[0]["time_local"])
    step_minutes = day / max(1, len(entries) - 1) * per
    S = bisect["subdivisions"]
    return {"changes": bisect["changes"], "changes_stored": bisect["changes"] - int(dropped),
            "changes_not_stored": int(dropped), "vertices_changing": int(vertices_changing),
            "vertices": int(vertex_count), "subdivisions": int(S), "step_minutes": round(step_minutes, 3),
            "tolerance_minutes": round(step_minutes / (2 * S), 4),
            "sun_path_check_deg": round(float(path_error_deg), 6),
            "attribute": "_SHADOWTIME", "bytes_per_vertex": 16,
            "mask_bytes_per_vertex": 16 * math.ceil(math.ceil(steps / 23) / 4),
            "bisection_rays": bisect["bisection_rays"], "bisection_seconds": bisect["bisection_seconds"]}
