"""A Parthenon-like temple, tessellated like a range scan.

Proportions after the Parthenon (Athens, 447-432 BC): stylobate 30.88 x 69.5 m on three
steps; 8 x 17 Doric columns 10.43 m high (lower diameter 1.9 m) with entasis and 20 flutes;
architrave, frieze and cornice; a pediment at each short end; ruined cella walls; no roof.
The long axis runs east-west (X), the base of the lowest step is z = 0.
"""

import math
from dataclasses import dataclass

import numpy as np

from meshprep.core.mesh import Mesh
from meshprep.synthetic.noise import fbm
from meshprep.synthetic.surfaces import Builder, weld

STYLOBATE = (69.5, 30.9)  # length (x, east-west), width (y) [m]
STEP_RISE, STEP_TREAD, N_STEPS = 0.55, 0.7, 3
COLUMNS = (17, 8)  # along x, along y
COLUMN_INSET = 1.2  # column axis from the stylobate edge [m]
SHAFT_HEIGHT, R_BOTTOM, R_TOP, ENTASIS = 9.57, 0.955, 0.74, 0.018
ECHINUS, ABACUS, ABACUS_HALF = 0.5, 0.36, 1.0
FLUTES, FLUTE_DEPTH = 20, 0.035
ARCHITRAVE, FRIEZE, CORNICE, CORNICE_OVERHANG = 1.35, 1.35, 0.6, 0.6
PEDIMENT_HEIGHT, PEDIMENT_DEPTH = 3.45, 2.0
WALL_THICKNESS = 1.2
#: default albedo [linear] of surfaces whose albedo the scan did not recover
DEFAULT_ALBEDO = (0.62, 0.58, 0.52)


@dataclass(frozen=True)
class Dimensions:
    half_x: float = STYLOBATE[0] / 2
    half_y: float = STYLOBATE[1] / 2

    @property
    def top(self):
        """z of the stylobate's top surface [m]."""
        return N_STEPS * STEP_RISE

    @property
    def capital_top(self):
        return self.top + SHAFT_HEIGHT + ECHINUS + ABACUS

    @property
    def cornice_top(self):
        return self.capital_top + ARCHITRAVE + FRIEZE + CORNICE

    @property
    def apex(self):
        return self.cornice_top + PEDIMENT_HEIGHT

    @property
    def footprint(self):
        """(x0, y0, x1, y1) of the lowest step [m]."""
        g = (N_STEPS - 1) * STEP_TREAD
        return (-self.half_x - g, -self.half_y - g, self.half_x + g, self.half_y + g)


DIM = Dimensions()


def column_axes():
    """(46, 2) float64 [m]: the peristyle's column axes (corners counted once)."""
    nx, ny = COLUMNS
    ax, ay = DIM.half_x - COLUMN_INSET, DIM.half_y - COLUMN_INSET
    xs, ys = np.linspace(-ax, ax, nx), np.linspace(-ay, ay, ny)
    pts = {(x, y) for x in xs for y in (ys[0], ys[-1])} | {(x, y) for y in ys for x in (xs[0], xs[-1])}
    return np.array(sorted(pts))


def _krepidoma(b):
    rects = []
    for i in range(N_STEPS):
        g = (N_STEPS - 1 - i) * STEP_TREAD
        rects.append((-DIM.half_x - g, -DIM.half_y - g, DIM.half_x + g, DIM.half_y + g))
    xb = [r[0] for r in rects] + [r[2] for r in rects]  # every step's edges: risers and treads weld
    yb = [r[1] for r in rects] + [r[3] for r in rects]
    for i, r in enumerate(rects):
        z0, z1 = i * STEP_RISE, (i + 1) * STEP_RISE
        b.walls(r, z0, z1, "steps", xb=xb, yb=yb)
        b.plan_ring(r, rects[i + 1] if i + 1 < N_STEPS else None, z1, "steps", xb=xb, yb=yb)


def _column(b, cx, cy):
    z0 = DIM.top
    circumference = 2 * math.pi * R_BOTTOM
    per_flute = max(2, math.ceil(circumference / FLUTES / b.h))
    thetas = np.linspace(0, 2 * math.pi, FLUTES * per_flute + 1)

    def shaft(T, Z):
        s = (Z - z0) / SHAFT_HEIGHT
        r = R_BOTTOM + (R_TOP - R_BOTTOM) * s + ENTASIS * np.sin(math.pi * s)
        frac = (T * FLUTES / (2 * math.pi)) % 1.0
        r = r - FLUTE_DEPTH * np.sin(math.pi * frac)  # circular-arc-like flutes, sharp arrises
        return np.stack([cx + r * np.cos(T), cy + r * np.sin(T), Z], -1)

    b.grid(shaft, thetas, np.linspace(z0, z0 + SHAFT_HEIGHT, b.n(SHAFT_HEIGHT) + 1), "columns")
    ze = z0 + SHAFT_HEIGHT
    ring = np.linspace(0, 2 * math.pi, max(FLUTES * 2, b.n(2 * math.pi * ABACUS_HALF)) + 1)

    def echinus(T, Z):
        s = (Z - ze) / ECHINUS
        r = R_TOP - FLUTE_DEPTH + (ABACUS_HALF * 0.92 - R_TOP + FLUTE_DEPTH) * np.sin(0.5 * math.pi * s) ** 0.6
        return np.stack([cx + r * np.cos(T), cy + r * np.sin(T), Z], -1)

    b.grid(echinus, ring, np.linspace(ze, ze + ECHINUS, b.n(ECHINUS, 2) + 1), "columns")
    za = ze + ECHINUS
    b.box((cx - ABACUS_HALF, cy - ABACUS_HALF, za), (cx + ABACUS_HALF, cy + ABACUS_HALF, za + ABACUS),
          "columns", top=False)


def _entablature(b):
    ax, ay = DIM.half_x - COLUMN_INSET, DIM.half_y - COLUMN_INSET
    outer = (-ax - ABACUS_HALF, -ay - ABACUS_HALF, ax + ABACUS_HALF, ay + ABACUS_HALF)
    inner = (-ax + ABACUS_HALF, -ay + ABACUS_HALF, ax - ABACUS_HALF, ay - ABACUS_HALF)
    o = CORNICE_OVERHANG
    cornice = (outer[0] - o, outer[1] - o, outer[2] + o, outer[3] + o)
    # one set of break points for every ring and wall, so that all their edges weld
    xb = [r[k] for r in (outer, inner, cornice) for k in (0, 2)]
    yb = [r[k] for r in (outer, inner, cornice) for k in (1, 3)]
    z = DIM.capital_top
    b.plan_ring(outer, inner, z, "entablature", up=False, xb=xb, yb=yb)
    b.walls(outer, z, z + ARCHITRAVE + FRIEZE, "entablature", xb=xb, yb=yb)
    b.walls(inner, z, z + ARCHITRAVE + FRIEZE, "entablature", inward=True, xb=xb, yb=yb)
    z += ARCHITRAVE + FRIEZE
    b.plan_ring(cornice, outer, z, "entablature", up=False, xb=xb, yb=yb)  # soffit of the overhang
    b.walls(cornice, z, z + CORNICE, "entablature", xb=xb, yb=yb)
    b.walls(inner, z, z + CORNICE, "entablature", inward=True, xb=xb, yb=yb)
    b.plan_ring(cornice, inner, z + CORNICE, "entablature", up=True, xb=xb, yb=yb)
    return cornice


def _pediments(b, cornice):
    x0, y0, x1, y1 = cornice
    z0, H = DIM.cornice_top, PEDIMENT_HEIGHT
    W = y1 - y0
    m = b.n(H, 2)
    for sign, xf in ((-1, x0), (1, x1)):
        xb = xf - sign * PEDIMENT_DEPTH
        for x, facing in ((xf, sign), (xb, -sign)):
            rows = []
            for j in range(m + 1):
                half = 0.5 * W * (1 - j / m)
                k = b.n(2 * half) if j < m else 0
                ys = np.linspace(-half, half, k + 1) if j < m else np.array([0.0])
                rows.append(np.stack([np.full_like(ys, x), ys, np.full_like(ys, z0 + H * j / m)], -1))
            b.rows(rows, "pediments", outward=(facing, 0, 0))
        lo, hi = min(xf, xb), max(xf, xb)
        b.rect((lo, y0, z0), (hi - lo, 0, 0), (0, W / 2, H), "pediments", outward=(0, -1, 1))
        b.rect((lo, y1, z0), (hi - lo, 0, 0), (0, -W / 2, H), "pediments", outward=(0, 1, 1))


def _ruined_wall(b, p0, p1, base, height, seed, part="cella"):
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = float(np.linalg.norm(p1 - p0))
    d = (p1 - p0) / L
    n = np.array([-d[1], d[0]])
    t = WALL_THICKNESS

    def top(s):  # ruined top: courses fallen in places, never below 30 % of the height
        k = 0.72 + 0.45 * fbm(np.stack([s / 7.0, np.full_like(s, seed * 1.7)], -1), seed, octaves=3)
        return height * np.clip(k, 0.3, 1.0)

    us = np.linspace(0, 1, b.n(L) + 1)
    vs = np.linspace(0, 1, b.n(height) + 1)
    ws = np.linspace(-0.5, 0.5, b.n(t) + 1)

    def side(off):
        def fn(U, V):
            xy = p0 + (U * L)[..., None] * d + off * n
            return np.concatenate([xy, (base + V * top(U * L))[..., None]], -1)
        return fn

    def cap(U, W):
        xy = p0 + (U * L)[..., None] * d + (W * t)[..., None] * n
        return np.concatenate([xy, (base + top(U * L))[..., None]], -1)

    n3 = np.array([n[0], n[1], 0.0])
    d3 = np.array([d[0], d[1], 0.0])
    b.grid(side(t / 2), us, vs, part, outward=n3)
    b.grid(side(-t / 2), us, vs, part, outward=-n3)
    b.grid(cap, us, ws, part, outward=(0, 0, 1))
    for u, facing in ((0.0, -d3), (1.0, d3)):
        def end(W, V, u=u):
            xy = p0 + u * L * d + (W * t)[..., None] * n
            return np.concatenate([xy, (base + V * top(np.full_like(W, u * L)))[..., None]], -1)
        b.grid(end, ws, vs, part, outward=facing)


def _cella(b):
    hx, hy = 29.9, 10.85
    z, H = DIM.top, SHAFT_HEIGHT + ECHINUS + ABACUS
    c = WALL_THICKNESS / 2
    door = 2.6
    walls = [((-hx, hy - c), (hx, hy - c)), ((hx, -hy + c), (-hx, -hy + c)),
             ((-hx + c, -hy), (-hx + c, hy)),
             ((hx - c, hy), (hx - c, door)), ((hx - c, -door), (hx - c, -hy)),
             ((-10.0, -hy + 2 * c), (-10.0, -door)), ((-10.0, door), (-10.0, hy - 2 * c))]
    for k, (p0, p1) in enumerate(walls):
        _ruined_wall(b, p0, p1, z, H, seed=11 + k)


def build(h, count_only=False):
    """Assemble the temple's parts at edge length ``h`` [m] (a :class:`Builder`)."""
    b = Builder(h, count_only)
    _krepidoma(b)
    for cx, cy in column_axes():
        _column(b, cx, cy)
    cornice = _entablature(b)
    _pediments(b, cornice)
    _cella(b)
    return b


def edge_for_budget(n_triangles):
    """The edge length [m] whose tessellation has about ``n_triangles`` (bisection on counts)."""
    lo, hi = 0.005, 5.0
    for _ in range(40):
        mid = math.sqrt(lo * hi)
        if build(mid, count_only=True).count > n_triangles:
            lo = mid
        else:
            hi = mid
    return hi


PARTS = ("steps", "columns", "entablature", "pediments", "cella")


def make_temple(n_triangles, rng, noise_m=0.002, n_holes=6):
    """The scanned temple as one mesh with albedo.

    Parameters
    ----------
    n_triangles : int — triangle budget before holes
    rng : numpy Generator — surface noise, holes and albedo variation
    noise_m : float [m] — standard deviation of the scanner noise on each coordinate

    Returns
    -------
    mesh : Mesh — with ``meta["part"]`` (n_faces,) int8 index into :data:`PARTS`
    info : dict — edge length, holes (centre, normal, radius, faces removed)
    """
    h = edge_for_budget(n_triangles)
    b = build(h)
    V_parts, F_parts, P_parts = [], [], []
    offset = 0
    for V, F, part in zip(b.vertices, b.faces, b.part):
        V_parts.append(V)
        F_parts.append(F + offset)
        P_parts.append(np.full(len(F), PARTS.index(part), np.int8))
        offset += len(V)
    V, F = weld(np.concatenate(V_parts), np.concatenate(F_parts), tol=1e-6)
    part = np.concatenate(P_parts)
    V = V + rng.normal(0.0, noise_m, V.shape)

    tri = V[F]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(normals, axis=1)
    normals /= np.maximum(2 * area, 1e-300)[:, None]
    centroid = tri.mean(axis=1)
    # holes where a scanner on the ground could not see: soffits and the cornice's top
    hidden = (normals[:, 2] < -0.7) | ((normals[:, 2] > 0.7) & (centroid[:, 2] > DIM.cornice_top - 0.01))
    keep = np.ones(len(F), bool)
    holes = []
    candidates = np.flatnonzero(hidden)
    for _ in range(n_holes):
        pick = candidates[rng.integers(len(candidates))]
        c, nrm = centroid[pick], normals[pick]
        radius = float(max(rng.uniform(0.5, 1.1), 2.5 * h))
        gone = (np.linalg.norm(centroid - c, axis=1) < radius) & (normals @ nrm > 0.9) & keep
        keep &= ~gone
        holes.append({"center": c.tolist(), "normal": nrm.tolist(), "radius_m": radius,
                      "faces_removed": int(gone.sum())})
    F, part = F[keep], part[keep]
    used = np.unique(F)
    remap = np.full(len(V), -1, np.int64)
    remap[used] = np.arange(len(used))
    V, F = V[used], remap[F]
    mesh = Mesh(V, F, marble_albedo(V, rng), "temple")
    mesh.meta["part"] = part
    info = {"edge_m": h, "holes": holes, "noise_m": noise_m,
            "triangles_by_part": {p: int((part == i).sum()) for i, p in enumerate(PARTS)}}
    return mesh, info


def facade_mask(V, depth=6.0):
    """(n_verts,) bool: vertices on the two short (east and west) facades."""
    return np.abs(V[:, 0]) > DIM.half_x - depth


def marble_colour(P):
    """(n, 3) float64 [0, 1, linear]: the facades' Pentelic marble at points ``P`` (n, 3) —
    warm white with low-frequency variation, darker golden patina towards the base, grey veins."""
    base = np.array([0.80, 0.76, 0.68])
    patina = np.array([0.62, 0.50, 0.34])
    low = fbm(P / 3.0, seed=101, octaves=4)  # [-1, 1]
    veins = np.abs(np.sin(P[:, 2] * 1.3 + 4.0 * fbm(P / 1.5, seed=202, octaves=3))) ** 8
    mix = np.clip(0.35 + 0.25 * low - 0.03 * P[:, 2], 0.0, 0.85)[:, None]
    colour = (1 - mix) * base + mix * patina
    colour *= (1 - 0.25 * veins)[:, None]
    return colour


def marble_albedo(V, rng):
    """(n_verts, 3) float32 [0, 1, linear]: Pentelic marble on the short facades, plain elsewhere.

    The facades carry what a scan's albedo recovery gives (:func:`marble_colour`), with a 3 %
    variation per vertex.
    """
    albedo = np.broadcast_to(np.asarray(DEFAULT_ALBEDO, np.float32), V.shape).copy()
    on = facade_mask(V)
    if not on.any():
        return albedo
    colour = marble_colour(V[on])
    colour *= (1 + 0.03 * rng.standard_normal(int(on.sum())))[:, None]
    albedo[on] = np.clip(colour, 0.02, 0.95)
    return albedo
