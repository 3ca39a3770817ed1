"""lod's measure: the two-sided distance between a band's input surface and a simplification of
it made of the input's own vertices, certified within a bound (:class:`CertifiedDistance`),
in compiled kernels that hold no interpreter lock.

A point's distance to the other surface is first bounded from above by a *walk*: from a face
near it (the face a neighbouring point found; for an input vertex, breadth first from the
vertices the output keeps) across the current face's edges, then around its corners, to
whichever face lies nearer, until one lies within :data:`NEAR` of the bound or none nearer.
A walk's answer is the distance to a face of the surface, so it is an upper bound of the
distance to the surface, found in a few point-triangle distances because the simplification
is local: a removed vertex lies near the faces its kept neighbours span. Where the walk's
answer exceeds the bound, a uniform grid of the surface's triangles (each in every cell its
box overlaps) answers exactly: every triangle within the bound of the point lies in the cells
within the bound of it, so the nearest of those is the nearest within the bound, and none
there means the point lies beyond it.

Each triangle of one surface (an input face; an output face that is not an input face) is then
proven within the bound of the other with no sample inside it where the convex certificate
of :mod:`meshprep.core.distance` (the distance to one triangle is convex, so its largest value
over a triangle is at a corner) against its corners' nearest faces holds. Else it is sampled:
an input face at its edges' midpoints and centroid, an output face on a barycentric grid
whose step is the input's own spacing under it, both no coarser than :data:`SAMPLE_BOUNDS` x
the bound. Where every sample lies within :data:`NEAR` of the bound, the samples are the
measure (the rest of the bound stands for the distance between them). Else the triangle is
proven by cuts: at its edges' midpoints into four, each quarter proven by the certificate or
by the distance's Lipschitz bound (no point lies farther from its nearest corner than the
longest edge / √3), down to a depth (an input face: two cuts; an output face: until its
pieces are half the sampling step). A piece of an input face still unproven there has its
corners and centroid sampled within the bound, is counted with its area, and is not proven
between them — the input's resolution, below which it holds nothing to lose; a piece of an
output face (large: between its samples the distance can rise past the bound) left unproven
with a sample within :data:`NEAR` of the bound counts as beyond it (:data:`STRICT_OUT`). A
point beyond the bound is a violation: the input vertices next to it are locked.

Measurements are incremental: an output face measured once keeps its figures (the input does
not change), an input face keeps its own while the output faces its points were measured to
are all kept (:data:`WITNESSES`), and an input vertex keeps the face it found while that face
is kept.
"""

import numpy as np

from meshprep.core.distance import Measurement, RowIndex, _lower_bound, _point_triangle_distance
from meshprep.infra.compiled import jit

#: a grid cell's side, in the triangles' mean box side
CELL = 3.0
#: a triangle whose box spans more grid cells than this is checked by every query instead
LARGE_CELLS = 512
#: cuts of an input face at most (its pieces' corners: its vertices, edge midpoints, ...)
DEPTH_IN = 2
#: cuts of an output face at most (it is cut until its pieces are half the input's spacing)
DEPTH_OUT = 6
#: a triangle whose samples all lie within this share of the bound is left sampled, not
#: proven: the rest of the bound stands for the distance between samples, which the input's
#: spacing limits
NEAR = 0.7
#: samples no farther apart than this many bounds: where the input is coarse against the bound
#: (its edges metres long, the bound centimetres), its own spacing would leave the distance
#: between samples free to grow past the bound (the medium scene's far band: a 4.5 m output
#: face over 3 m input faces, 1.05x the bound between samples at the input's spacing)
SAMPLE_BOUNDS = 10.0
#: an output face's piece left unproven at the last cut with a sample within NEAR of the bound
#: or more is a point beyond it (its vertices locked): the output's faces are large, and
#: between its samples the distance can rise past the bound (the input's faces are the
#: input's own resolution: theirs are left unproven, counted)
STRICT_OUT = True
#: the output faces a sampled input face's samples were measured to, kept between measurements
#: (its corners, edge midpoints and centroid: while they are all kept, so are its distances)
WITNESSES = 7
_SQRT3 = np.sqrt(3.0)
#: a triangle's quarters by its corners (0, 1, 2) and edge midpoints (3: 0-1, 4: 1-2, 5: 2-0)
_QUARTERS = np.array([[0, 3, 5], [3, 1, 4], [5, 4, 2], [3, 4, 5]], np.int64)


def vertex_faces(F, n):
    """The faces around each vertex, CSR: (offsets (n + 1,), faces) int64."""
    flat = np.asarray(F, np.int64).reshape(-1)
    counts = np.bincount(flat, minlength=n)
    off = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=off[1:])
    return off, np.ascontiguousarray(np.argsort(flat, kind="stable") // 3)


@jit
def _edges(V, F):
    """Of a surface's edges: each vertex's longest (n,), the vertices each shares an edge
    with (CSR: offsets (n + 1,), neighbours; an edge of two faces listed twice) and the median
    edge length (each face's three edges, an inner edge twice)."""
    n = V.shape[0]
    step = np.zeros(n)
    off = np.zeros(n + 1, np.int64)
    lengths = np.empty(3 * F.shape[0])
    for t in range(F.shape[0]):
        for m in range(3):
            a, b = F[t, m], F[t, (m + 1) % 3]
            e = np.sqrt((V[a, 0] - V[b, 0]) ** 2 + (V[a, 1] - V[b, 1]) ** 2 + (V[a, 2] - V[b, 2]) ** 2)
            lengths[3 * t + m] = e
            step[a] = max(step[a], e)
            step[b] = max(step[b], e)
            off[a + 1] += 1
            off[b + 1] += 1
    for v in range(n):
        off[v + 1] += off[v]
    fill = off[:-1].copy()
    adj = np.empty(off[n], np.int64)
    for t in range(F.shape[0]):
        for m in range(3):
            a, b = F[t, m], F[t, (m + 1) % 3]
            adj[fill[a]] = b
            fill[a] += 1
            adj[fill[b]] = a
            fill[b] += 1
    spacing = np.median(lengths) if lengths.shape[0] else 0.0
    return step, off, adj, spacing


@jit
def _edge_neighbours(F, off, items):
    """(m, 3) int64: the face across each face's edge m (its corners m, m + 1), one of them
    where more than two share it, -1 on a border (found among the faces around corner m)."""
    out = np.full(F.shape, -1, np.int64)
    for t in range(F.shape[0]):
        for m in range(3):
            a, b = F[t, m], F[t, (m + 1) % 3]
            for k in range(off[a], off[a + 1]):
                g = items[k]
                if g != t and (F[g, 0] == b or F[g, 1] == b or F[g, 2] == b):
                    out[t, m] = g
                    break
    return out


@jit
def _tri(px, py, pz, V, F, t):
    a, b, c = F[t, 0], F[t, 1], F[t, 2]
    return _point_triangle_distance(px, py, pz, V[a, 0], V[a, 1], V[a, 2], V[b, 0], V[b, 1], V[b, 2],
                                    V[c, 0], V[c, 1], V[c, 2])


@jit
def _extent(V, F):
    """The box of the triangles (V, F) (lo (3,), hi (3,)) and their boxes' mean largest side."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    total = 0.0
    for t in range(F.shape[0]):
        side = 0.0
        for k in range(3):
            a, b, c = V[F[t, 0], k], V[F[t, 1], k], V[F[t, 2], k]
            mn, mx = min(a, b, c), max(a, b, c)
            lo[k] = min(lo[k], mn)
            hi[k] = max(hi[k], mx)
            side = max(side, mx - mn)
        total += side
    if F.shape[0] == 0:
        return np.zeros(3), np.ones(3), 1.0
    return lo, hi, total / F.shape[0]


@jit
def _grid_build(V, F, origin, inv_h, dims, large_cells):
    """Each triangle of (V, F) in every cell its box overlaps (keys sorted, their triangles),
    and the triangles whose boxes span more than ``large_cells`` cells."""
    m = F.shape[0]
    lo = np.empty((m, 3), np.int64)
    hi = np.empty((m, 3), np.int64)
    count = np.zeros(m, np.int64)
    large = np.zeros(m, np.bool_)
    for t in range(m):
        n = 1
        for k in range(3):
            a, b, c = V[F[t, 0], k], V[F[t, 1], k], V[F[t, 2], k]
            lo[t, k] = min(dims[k] - 1, max(0, int(np.floor((min(a, b, c) - origin[k]) * inv_h))))
            hi[t, k] = min(dims[k] - 1, max(0, int(np.floor((max(a, b, c) - origin[k]) * inv_h))))
            n *= hi[t, k] - lo[t, k] + 1
        if n > large_cells:
            large[t] = True
        else:
            count[t] = n
    keys = np.empty(count.sum(), np.int64)
    tris = np.empty(count.sum(), np.int64)
    j = 0
    for t in range(m):
        if large[t]:
            continue
        for x in range(lo[t, 0], hi[t, 0] + 1):
            for y in range(lo[t, 1], hi[t, 1] + 1):
                for z in range(lo[t, 2], hi[t, 2] + 1):
                    keys[j] = (x * dims[1] + y) * dims[2] + z
                    tris[j] = t
                    j += 1
    order = np.argsort(keys)
    return keys[order], tris[order], np.flatnonzero(large)


@jit
def _grid_nearest(px, py, pz, r, V, F, origin, inv_h, dims, keys, tris, large):
    """The nearest triangle of the grid's surface among those within ``r`` of the point (and
    the large ones): (distance, face), or (inf, -1) where none lies within ``r``."""
    best, face = np.inf, -1
    for t in large:
        d = _tri(px, py, pz, V, F, t)
        if d < best:
            best, face = d, t
    lo0 = np.floor((px - r - origin[0]) * inv_h)
    hi0 = np.floor((px + r - origin[0]) * inv_h)
    lo1 = np.floor((py - r - origin[1]) * inv_h)
    hi1 = np.floor((py + r - origin[1]) * inv_h)
    lo2 = np.floor((pz - r - origin[2]) * inv_h)
    hi2 = np.floor((pz + r - origin[2]) * inv_h)
    if hi0 < 0 or hi1 < 0 or hi2 < 0 or lo0 > dims[0] - 1 or lo1 > dims[1] - 1 or lo2 > dims[2] - 1:
        return best, face
    n = keys.shape[0]
    for x in range(max(0, int(lo0)), min(dims[0] - 1, int(hi0)) + 1):
        for y in range(max(0, int(lo1)), min(dims[1] - 1, int(hi1)) + 1):
            for z in range(max(0, int(lo2)), min(dims[2] - 1, int(hi2)) + 1):
                key = (x * dims[1] + y) * dims[2] + z
                a = _lower_bound(keys, key)
                while a < n and keys[a] == key:
                    t = tris[a]
                    d = _tri(px, py, pz, V, F, t)
                    if d < best:
                        best, face = d, t
                    a += 1
    return best, face


@jit
def _walk(px, py, pz, f, good, V, F, off, items, nbr):
    """From face ``f``, to a nearer face while one lies nearer, until one lies within
    ``good`` or none nearer: first across the current face's edges (``nbr``: the face across
    each, -1 none), then among the faces around its corners (``off``, ``items``), which an
    edge walk cannot see past. Returns (distance, face), an upper bound of the distance to
    the surface."""
    d = _tri(px, py, pz, V, F, f)
    for _ in range(256):
        if d <= good:
            return d, f
        to, best = -1, d
        for m in range(3):
            g = nbr[f, m]
            if g >= 0:
                e = _tri(px, py, pz, V, F, g)
                if e < best:
                    best, to = e, g
        if to < 0:
            break
        d, f = best, to
    for _ in range(64):
        if d <= good:
            break
        best, to = d, f
        for m in range(3):
            v = F[f, m]
            for k in range(off[v], off[v + 1]):
                g = items[k]
                if g != to:
                    e = _tri(px, py, pz, V, F, g)
                    if e < best:
                        best, to = e, g
                        if e <= good:
                            break
            if best <= good:
                break
        if to == f:
            break
        d, f = best, to
    return d, f


@jit
def _near(px, py, pz, start, good, bound, V, F, off, items, nbr, origin, inv_h, dims, keys, tris, large):
    """The distance to the surface (V, F) as lod needs it: the face ``start``'s distance where
    it is within ``good``; else a walk's upper bound from ``start`` (< 0: from the grid's
    nearest), exact through the grid where the walk ends beyond ``bound``. Returns (distance,
    face, whether the grid was asked); a distance beyond the bound is the point's true
    distance being beyond it."""
    if start >= 0:
        d = _tri(px, py, pz, V, F, start)
        if d <= good:
            return d, start, False
    asked = False
    if start < 0:
        asked = True
        d, f = _grid_nearest(px, py, pz, bound * (1.0 + 1e-6), V, F, origin, inv_h, dims, keys, tris, large)
        if f < 0:
            d, f = _walk(px, py, pz, 0, good, V, F, off, items, nbr)
            return d, f, asked
        start = f
    d, f = _walk(px, py, pz, start, good, V, F, off, items, nbr)
    if d > bound and not asked:
        asked = True
        e, g = _grid_nearest(px, py, pz, bound * (1.0 + 1e-6), V, F, origin, inv_h, dims, keys, tris, large)
        if g >= 0 and e < d:
            d, f = e, g
    return d, f, asked


@jit
def _vertex_walks(V, in_f, first_face, prev_d, prev_f, adj_off, adj, good, bound, G, g_off, g_items, g_nbr, origin, inv_h,
                  dims, keys, tris, large):
    """Each input vertex's distance to the output (V, G) and its nearest face found: 0 on a
    kept vertex; the distance to a face found before (``prev_f`` >= 0, a face of G now) where
    it is within the bound (that face is still there: still an upper bound); the others
    reached breadth first from those, each walk started at the face its neighbour found.
    Returns (distance (n,), face (n,), walks, grid queries)."""
    n = V.shape[0]
    d = np.zeros(n)
    f = np.full(n, -1, np.int64)
    seen = np.zeros(n, np.bool_)
    queue = np.empty(n, np.int64)
    tail = 0
    for v in range(n):
        if not in_f[v]:
            continue
        if first_face[v] >= 0:
            f[v] = first_face[v]
        elif prev_f[v] >= 0 and prev_d[v] <= bound:
            d[v], f[v] = prev_d[v], prev_f[v]
        else:
            continue
        seen[v] = True
        queue[tail] = v
        tail += 1
    walks = n - tail
    head = 0
    asked = 0
    scan = 0
    while True:
        while head < tail:
            u = queue[head]
            head += 1
            for k in range(adj_off[u], adj_off[u + 1]):
                w = adj[k]
                if seen[w] or not in_f[w]:
                    continue
                seen[w] = True
                d[w], f[w], a = _near(V[w, 0], V[w, 1], V[w, 2], f[u], good, bound, V, G, g_off, g_items, g_nbr, origin, inv_h,
                                      dims, keys, tris, large)
                asked += a
                queue[tail] = w
                tail += 1
        # a part of the input with no kept vertex: started from the grid
        more = False
        while scan < n:
            v = scan
            scan += 1
            if in_f[v] and not seen[v]:
                seen[v] = True
                d[v], f[v], a = _near(V[v, 0], V[v, 1], V[v, 2], -1, good, bound, V, G, g_off, g_items, g_nbr, origin, inv_h,
                                      dims, keys, tris, large)
                asked += a
                queue[tail] = v
                tail += 1
                more = True
                break
        if not more:
            break
    for v in range(n):
        if not in_f[v]:
            walks -= 1
    return d, f, walks, asked


@jit
def _certificate(P, f0, f1, f2, SV, SF):
    """The convex certificate of triangle ``P`` (3, 3) against faces f0, f1, f2 of (SV, SF)
    (< 0: none): (the smallest over them of the largest corner distance, that face)."""
    best, bf = np.inf, -1
    for j in range(3):
        c = f0 if j == 0 else (f1 if j == 1 else f2)
        if c < 0 or (j > 0 and c == f0) or (j > 1 and c == f1):
            continue
        w = 0.0
        for m in range(3):
            e = _tri(P[m, 0], P[m, 1], P[m, 2], SV, SF, c)
            if e > w:
                w = e
                if w >= best:
                    break
        if w < best:
            best, bf = w, c
    return best, bf


@jit
def _certify(C, D, Fc, steps, min_edge, depth_max, near, bound, strict, SV, SF, off, items, nbr, origin, inv_h, dims,
             keys, tris, large):
    """Prove triangles ``C`` (n, 3, 3) within ``bound`` of the surface (SV, SF), their corners'
    distances ``D`` (n, 3) and nearest faces ``Fc`` (n, 3) given (module text). A triangle
    the certificate against its corners' faces does not prove is sampled on a barycentric
    grid of ``steps`` (n,) steps an edge and at its centroid; where every sample lies within
    ``near`` x the bound it is left so (sampled); else it is proven by cuts (the certificate,
    the Lipschitz bound, down to ``depth_max`` cuts or pieces no longer than ``min_edge``;
    there, ``strict``: a piece with a sample within ``near`` x the bound counts as beyond).
    Returns per triangle: status (0 proven, 1 a point beyond the bound, 2 partly unproven,
    3 sampled), the largest distance bounded or sampled, the unproven area, the cut at which a point beyond was found
    (0: a given corner), the surface face nearest to it, the depth-0 certificate's face (-1:
    not proven so); and the pieces tried, the points queried, the grid queries, the pieces
    proven by the Lipschitz bound."""
    n = C.shape[0]
    status = np.zeros(n, np.int8)
    worst = np.zeros(n)
    unproven = np.zeros(n)
    level_bad = np.zeros(n, np.int64)
    near_face = np.full(n, -1, np.int64)
    proof_face = np.full(n, -1, np.int64)
    wit = np.full((n, WITNESSES), -1, np.int64)
    cap = 3 * depth_max + 8
    sp = np.empty((cap, 3, 3))
    sd = np.empty((cap, 3))
    sf = np.empty((cap, 3), np.int64)
    sl = np.empty(cap, np.int64)
    pieces = queries = asked = lips = 0
    qp = np.empty((6, 3))
    qd = np.empty(6)
    qf = np.empty(6, np.int64)
    good = near * bound
    for i in range(n):
        P = C[i]
        pieces += 1
        arg = 0
        for m in range(1, 3):
            if D[i, m] > D[i, arg]:
                arg = m
        if D[i, arg] > bound:  # a given corner beyond
            status[i], near_face[i], worst[i] = 1, Fc[i, arg], D[i, arg]
            continue
        best, bf = _certificate(P, Fc[i, 0], Fc[i, 1], Fc[i, 2], SV, SF)
        if best <= bound:
            worst[i], proof_face[i] = best, bf
            wit[i, 0] = bf
            continue
        # the samples: a serpentine barycentric grid (each started at the previous one's face)
        k = max(int(steps[i]), 1)
        ms = max(D[i, 0], D[i, 1], D[i, 2])
        f = Fc[i, 0]
        nw = 3
        for m in range(3):
            wit[i, m] = Fc[i, m]
        for x in range(k + 1):
            for t in range(k + 1 - x):
                y = t if x % 2 == 0 else k - x - t
                if (x == 0 and (y == 0 or y == k)) or (x == k and y == 0):
                    continue
                u, v = x / k, y / k
                px = P[0, 0] + u * (P[1, 0] - P[0, 0]) + v * (P[2, 0] - P[0, 0])
                py = P[0, 1] + u * (P[1, 1] - P[0, 1]) + v * (P[2, 1] - P[0, 1])
                pz = P[0, 2] + u * (P[1, 2] - P[0, 2]) + v * (P[2, 2] - P[0, 2])
                d, f, a = _near(px, py, pz, f, good, bound, SV, SF, off, items, nbr, origin, inv_h, dims, keys, tris,
                                large)
                queries += 1
                asked += a
                if d > bound:
                    status[i], level_bad[i], near_face[i], worst[i] = 1, 1, f, d
                    break
                if d > ms:
                    ms = d
                if nw < WITNESSES:
                    wit[i, nw] = f
                nw += 1
            if status[i] == 1:
                break
        if status[i] == 1:
            continue
        cx = (P[0, 0] + P[1, 0] + P[2, 0]) / 3.0
        cy = (P[0, 1] + P[1, 1] + P[2, 1]) / 3.0
        cz = (P[0, 2] + P[1, 2] + P[2, 2]) / 3.0
        d, f, a = _near(cx, cy, cz, f, good, bound, SV, SF, off, items, nbr, origin, inv_h, dims, keys, tris, large)
        queries += 1
        asked += a
        if d > bound:
            status[i], level_bad[i], near_face[i], worst[i] = 1, 1, f, d
            continue
        ms = max(ms, d)
        if nw < WITNESSES:
            wit[i, nw] = f
        nw += 1
        if nw > WITNESSES:
            wit[i, 0] = -2  # too many samples to keep
        if ms <= good:  # sampled, within the share of the bound that leaves room between samples
            status[i], worst[i] = 3, ms
            continue
        # proven by cuts
        sp[0] = C[i]
        sd[0] = D[i]
        sf[0] = Fc[i]
        sl[0] = 0
        top = 1
        top_worst = 0.0
        while top > 0:
            top -= 1
            P = sp[top]
            lv = sl[top]
            pieces += 1
            md, arg = sd[top, 0], 0
            for m in range(1, 3):
                if sd[top, m] > md:
                    md, arg = sd[top, m], m
            if md > bound:
                status[i], level_bad[i], near_face[i], worst[i] = 1, lv, sf[top, arg], md
                break
            best, bf = _certificate(P, sf[top, 0], sf[top, 1], sf[top, 2], SV, SF)
            if best <= bound:
                if best > top_worst:
                    top_worst = best
                continue
            edge = 0.0
            for m in range(3):
                k = (m + 1) % 3
                e = np.sqrt((P[m, 0] - P[k, 0]) ** 2 + (P[m, 1] - P[k, 1]) ** 2 + (P[m, 2] - P[k, 2]) ** 2)
                if e > edge:
                    edge = e
            if md + edge / _SQRT3 <= bound:
                lips += 1
                if md + edge / _SQRT3 > top_worst:
                    top_worst = md + edge / _SQRT3
                continue
            # strict: a piece near the bound is cut on past ``min_edge``, down to ``depth_max``
            if lv >= depth_max or (edge <= min_edge[i] and not (strict and md > good)):
                # the input's resolution: its centroid sampled too, the rest counted unproven
                cx = (P[0, 0] + P[1, 0] + P[2, 0]) / 3.0
                cy = (P[0, 1] + P[1, 1] + P[2, 1]) / 3.0
                cz = (P[0, 2] + P[1, 2] + P[2, 2]) / 3.0
                dc, fc, a = _near(cx, cy, cz, sf[top, arg], -1.0, bound, SV, SF, off, items, nbr, origin, inv_h, dims, keys,
                                  tris, large)
                queries += 1
                asked += a
                if dc > bound or (strict and max(md, dc) > good):
                    # beyond; or, strict, too near the bound to leave unproven
                    status[i], level_bad[i], near_face[i], worst[i] = 1, lv + 1, fc, max(dc, md)
                    break
                if max(md, dc) > top_worst:
                    top_worst = max(md, dc)
                ux, uy, uz = P[1, 0] - P[0, 0], P[1, 1] - P[0, 1], P[1, 2] - P[0, 2]
                vx, vy, vz = P[2, 0] - P[0, 0], P[2, 1] - P[0, 1], P[2, 2] - P[0, 2]
                unproven[i] += 0.5 * np.sqrt((uy * vz - uz * vy) ** 2 + (uz * vx - ux * vz) ** 2 +
                                             (ux * vy - uy * vx) ** 2)
                continue
            # four quarters: the midpoints measured from their edge's first end's face
            for m in range(3):
                k = (m + 1) % 3
                for x in range(3):
                    qp[m, x] = P[m, x]
                    qp[3 + m, x] = 0.5 * (P[m, x] + P[k, x])
                qd[m], qf[m] = sd[top, m], sf[top, m]
            for m in range(3):
                qd[3 + m], qf[3 + m], a = _near(qp[3 + m, 0], qp[3 + m, 1], qp[3 + m, 2], qf[m], -1.0, bound, SV, SF, off,
                                                items, nbr, origin, inv_h, dims, keys, tris, large)
                queries += 1
                asked += a
            for s in range(4):
                for m in range(3):
                    src = _QUARTERS[s, m]
                    for x in range(3):
                        sp[top, m, x] = qp[src, x]
                    sd[top, m], sf[top, m] = qd[src], qf[src]
                sl[top] = lv + 1
                top += 1
        if status[i] == 0:
            worst[i] = top_worst
            if unproven[i] > 0.0:
                status[i] = 2
    return status, worst, unproven, level_bad, near_face, proof_face, wit, pieces, queries, asked, lips


@jit
def _find_faces(Q, F, off, items):
    """(n,) int64: for each triangle Q[i] (three vertices) the face of F with the same three
    (in any order), found among the faces around its first vertex (``off``, ``items``:
    :func:`vertex_faces` of F), or -1."""
    out = np.full(Q.shape[0], -1, np.int64)
    for i in range(Q.shape[0]):
        a, b, c = Q[i, 0], Q[i, 1], Q[i, 2]
        if a < 0 or a + 1 >= off.shape[0]:
            continue
        for k in range(off[a], off[a + 1]):
            t = items[k]
            x, y, z = F[t, 0], F[t, 1], F[t, 2]
            if (b == x or b == y or b == z) and (c == x or c == y or c == z):
                out[i] = t
                break
    return out


@jit
def nearest_marked(adj_off, adj, marked):
    """(n,) int64: for each vertex the marked vertex fewest edges away (breadth first over
    the CSR neighbours ``adj_off``, ``adj``; itself where marked, or where none is reached)."""
    n = marked.shape[0]
    out = np.arange(n)
    seen = marked.copy()
    queue = np.flatnonzero(marked)
    queue = np.concatenate((queue, np.empty(n - queue.shape[0], np.int64)))
    head, tail = 0, int(marked.sum())
    while head < tail:
        u = queue[head]
        head += 1
        for k in range(adj_off[u], adj_off[u + 1]):
            w = adj[k]
            if not seen[w]:
                seen[w] = True
                out[w] = out[u]
                queue[tail] = w
                tail += 1
    return out


@jit
def _within(P, R, V, F, origin, inv_h, dims, keys, tris, large):
    """(n,) bool: whether a triangle of the grid's surface lies within R[i] of each point P[i]
    (the first one found answers)."""
    out = np.zeros(P.shape[0], np.bool_)
    n = keys.shape[0]
    for i in range(P.shape[0]):
        px, py, pz, r = P[i, 0], P[i, 1], P[i, 2], R[i]
        for t in large:
            if _tri(px, py, pz, V, F, t) <= r:
                out[i] = True
                break
        if out[i]:
            continue
        lo = np.floor((P[i] - r - origin) * inv_h)
        hi = np.floor((P[i] + r - origin) * inv_h)
        if (hi < 0).any() or (lo > dims - 1).any():
            continue
        for x in range(max(0, int(lo[0])), min(dims[0] - 1, int(hi[0])) + 1):
            for y in range(max(0, int(lo[1])), min(dims[1] - 1, int(hi[1])) + 1):
                for z in range(max(0, int(lo[2])), min(dims[2] - 1, int(hi[2])) + 1):
                    key = (x * dims[1] + y) * dims[2] + z
                    a = _lower_bound(keys, key)
                    while a < n and keys[a] == key and not out[i]:
                        if _tri(px, py, pz, V, F, tris[a]) <= r:
                            out[i] = True
                        a += 1
                    if out[i]:
                        break
                if out[i]:
                    break
            if out[i]:
                break
    return out


@jit
def triangle_boxes(V, F, origin):
    """Each triangle's box less ``origin`` (3,): (lo (n, 3), hi (n, 3))."""
    n = F.shape[0]
    lo = np.empty((n, 3))
    hi = np.empty((n, 3))
    for t in range(n):
        for k in range(3):
            a, b, c = V[F[t, 0], k], V[F[t, 1], k], V[F[t, 2], k]
            lo[t, k] = min(a, b, c) - origin[k]
            hi[t, k] = max(a, b, c) - origin[k]
    return lo, hi


@jit
def triangle_spheres(V, F, origin):
    """Each triangle's centroid less ``origin`` (3,) and its farthest corner's distance from
    it: (centroids (n, 3), radii (n,))."""
    n = F.shape[0]
    c = np.empty((n, 3))
    r = np.zeros(n)
    for t in range(n):
        for k in range(3):
            c[t, k] = (V[F[t, 0], k] + V[F[t, 1], k] + V[F[t, 2], k]) / 3.0
        for m in range(3):
            v = F[t, m]
            d = np.sqrt((V[v, 0] - c[t, 0]) ** 2 + (V[v, 1] - c[t, 1]) ** 2 + (V[v, 2] - c[t, 2]) ** 2)
            if d > r[t]:
                r[t] = d
        for k in range(3):
            c[t, k] -= origin[k]
    return c, r


def within(vertices, faces, points, radii):
    """(n,) bool: whether any of the triangles (``vertices`` float64 [m], ``faces``) lies within
    ``radii`` (n,) [m] of each of ``points`` (n, 3) — exact, through a grid of the triangles."""
    V = np.ascontiguousarray(vertices, np.float64)
    R = np.ascontiguousarray(radii, np.float64)
    surface = _Surface(V, faces, float(np.median(R)) if len(R) else 0.0, cell=1.0)  # asked at every point
    return _within(np.ascontiguousarray(points, np.float64), R, *surface.args()[:2], *surface.args()[5:])


class _Surface:
    """One side's triangles for the kernels: vertex-to-face lists (walks) and a grid (exact
    answers within the bound)."""

    def __init__(self, V, F, bound, cell=None):
        self.V, self.F = V, np.ascontiguousarray(F, np.int64)
        self.off, self.items = vertex_faces(self.F, len(V))
        self.nbr = _edge_neighbours(self.F, self.off, self.items)
        lo, hi, ext = _extent(self.V, self.F)
        # cells a few triangles wide (the grid is built for every output measured, and asked
        # seldom), no smaller than the bound (a query spans at most 4 cells an axis), at most
        # 2^20 along the box
        h = max(float(bound), (CELL if cell is None else cell) * ext, float((hi - lo).max()) / 2**20, 1e-9)
        self.origin = lo - h
        self.inv_h = 1.0 / h
        self.dims = (np.floor((hi - self.origin) * self.inv_h) + 2).astype(np.int64)
        self.keys, self.tris, self.large = _grid_build(self.V, self.F, self.origin, self.inv_h, self.dims,
                                                       LARGE_CELLS)

    def args(self):
        return (self.V, self.F, self.off, self.items, self.nbr, self.origin, self.inv_h, self.dims, self.keys, self.tris,
                self.large)


def _areas(T):
    return 0.5 * np.linalg.norm(np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]), axis=1)


class CertifiedDistance:
    """The two-sided distance between a band's input surface (``vertices`` float64 [m],
    ``faces``) and successive simplified versions of it made of its own vertices, certified
    within ``bound`` (module text); the interface of
    :class:`~meshprep.core.distance.BandDistance` (exact queries at samples, which the raw
    path's report uses).

    - input to output: every input vertex (0 where kept), then every input face that is not an
      output face: certified, sampled, or cut down to :data:`DEPTH_IN` times;
    - output to input: every output face that is not an input face: certified, sampled at the
      input's spacing under it (the mean over its corners of the longest input edge at each),
      or cut until its pieces are half that."""

    def __init__(self, vertices, faces, bound):
        self.V = np.ascontiguousarray(vertices, np.float64)
        self.F = np.ascontiguousarray(faces, np.int64).reshape(-1, 3)
        if not len(self.F):
            raise ValueError("CertifiedDistance: no input faces to measure against")
        self.bound = float(bound)
        n = len(self.V)
        # per vertex: its longest input edge [m]; the vertices it shares an edge with (CSR,
        # an edge of two faces twice); the median edge length
        self.step, self.adj_off, self.adj, self.spacing = _edges(self.V, self.F)
        self.in_f = np.zeros(n, bool)
        self.in_f[self.F.reshape(-1)] = True
        self.input = _Surface(self.V, self.F, self.bound)
        self.C_in = np.ascontiguousarray(self.V[self.F])
        self.area_in = _areas(self.C_in)
        # an input face's samples: its edges' midpoints and centroid, or on a finer grid where
        # its edges are longer than SAMPLE_BOUNDS x the bound (a coarse input)
        longest = np.linalg.norm(self.C_in - np.roll(self.C_in, 1, axis=1), axis=2).max(axis=1) \
            if len(self.F) else np.zeros(0)
        self._in_steps = np.clip(np.ceil(longest / (SAMPLE_BOUNDS * max(self.bound, 1e-300))), 2, 64).astype(np.int64)
        self.samples = 0
        # kept between measurements: the output faces each input face was measured to (indices
        # into the last output, -1 pads; only where all of them are kept its distances hold),
        # and the output faces measured (their rows, largest distance, unproven area)
        self._G = None
        self._wit = np.full((len(self.F), WITNESSES), -1, np.int64)
        self._wit_ok = np.zeros(len(self.F), bool)
        self._worst_in = np.zeros(len(self.F))
        self._out_rows = np.zeros((0, 3), np.int64)
        self._out_worst = np.zeros(0)
        self._out_unproven = np.zeros(0)
        self._out_status = np.zeros(0, np.int8)
        self._out_index = None
        self._m = None
        self.vertex_distance = np.zeros(len(self.V))
        self.vertex_face = np.full(len(self.V), -1, np.int64)
        self._status_in = np.zeros(len(self.F), np.int8)
        self._unproven_in = np.zeros(len(self.F))
        self.proof = None

    def measure(self, G, check=None):
        """Measure and prove the output faces ``G`` (k, 3) (indices into the vertices); returns
        a :class:`~meshprep.core.distance.Measurement` (its violations: input vertices, and
        points of input or output faces, beyond the bound). ``check``: only the first
        ``check`` faces are measured to the input (the rest is context: output around a
        piece, which the input's points may lie nearest to); default all."""
        G = np.ascontiguousarray(G, np.int64).reshape(-1, 3)
        check = len(G) if check is None else int(check)
        b = self.bound
        if not len(G):  # nothing left of the input: every vertex of it is beyond
            lock = np.flatnonzero(self.in_f)
            self.proof = None
            self._status_in[:] = 1
            self._wit_ok[:] = False
            self._G = None
            self.vertex_distance = np.full(len(self.V), np.inf)
            self.vertex_face = np.full(len(self.V), -1, np.int64)
            self.G, self.input_status, self.output_status = G, self._status_in.copy(), np.zeros(0, np.int8)
            self._m = Measurement(np.inf, 0.0, lock, len(lock), 0)
            return self._m
        out = _Surface(self.V, G, b)
        # -- input to output: the vertices, then the faces ------------------------------------
        first = np.full(len(self.V), -1, np.int64)
        first[G.reshape(-1)] = np.repeat(np.arange(len(G)), 3)
        # the last output's faces in this one (-1: gone; the last entry maps -1 to -1)
        moved = np.append(_find_faces(self._G, G, out.off, out.items), -1) if self._G is not None else \
            np.full(1, -1, np.int64)
        prev_f = moved[self.vertex_face] if self._G is not None else np.full(len(self.V), -1, np.int64)
        vd, vf, queries, asked = _vertex_walks(self.V, self.in_f, first, self.vertex_distance, prev_f, self.adj_off,
                                               self.adj, NEAR * b, b, *out.args()[1:])
        same = np.full(len(self.F), -1, np.int64)  # an input face the output keeps: at distance 0
        kept = (first[self.F] >= 0).all(axis=1)
        same[kept] = _find_faces(np.ascontiguousarray(self.F[kept]), G, out.off, out.items)
        same_in = same >= 0
        # measured before to output faces all still there: its distances hold
        held = np.zeros(len(self.F), bool)
        if self._G is not None:
            wit = moved[self._wit]
            held = self._wit_ok & ((wit >= 0) | (self._wit == -1)).all(axis=1) & ~same_in
            self._wit = np.where(self._wit >= 0, wit, -1)
        todo = np.flatnonzero(~same_in & ~held)
        at = self.F[todo]
        st, worst, unp, lvl, _, pf, wit, pieces, qn, a, lips = _certify(
            np.ascontiguousarray(self.C_in[todo]), np.ascontiguousarray(vd[at]), np.ascontiguousarray(vf[at]),
            self._in_steps[todo], np.zeros(len(todo)), DEPTH_IN, NEAR, b, False, *out.args())
        queries, asked = queries + qn, asked + a
        self._wit[same_in] = -1
        self._wit[same_in, 0] = same[same_in]  # its own face: while the output keeps it
        self._wit_ok[same_in] = True
        self._wit[todo] = wit
        # kept: a face proven by one output face's certificate, or sampled (its samples' faces);
        # not one proven by cuts (the faces its pieces were proven against are not kept)
        self._wit_ok[todo] = ((pf >= 0) | (st == 3)) & (wit[:, 0] != -2)
        self._G = G
        self._worst_in[same_in] = 0.0
        self._worst_in[todo] = np.where(st == 1, 0.0, worst)
        self._status_in[same_in] = 0
        self._status_in[todo] = st
        self._unproven_in[same_in] = 0.0
        self._unproven_in[todo] = unp
        bad_v = np.flatnonzero(self.in_f & (vd > b))
        bad_f = todo[(st == 1) & (lvl > 0)]  # a point inside beyond (a corner beyond is its vertex's)
        in_to_out = float(max(self._worst_in.max(initial=0.0), vd[bad_v].max(initial=0.0),
                              worst[st == 1].max(initial=0.0)))
        locks = [bad_v, self.F[bad_f].reshape(-1)]
        # -- output to input: the output faces that are not input faces --------------------------
        own = G[:check]
        fresh = _find_faces(own, self.F, self.input.off, self.input.items) < 0  # an input face: on it
        o_worst, o_unp = np.zeros(len(own)), np.zeros(len(own))
        o_status = np.zeros(len(own), np.int8)
        if self._out_index is not None and fresh.any():  # proven before: the input does not change
            idx = np.flatnonzero(fresh)
            back = self._out_index.find(own[idx])
            hit = back >= 0
            o_worst[idx[hit]], o_unp[idx[hit]] = self._out_worst[back[hit]], self._out_unproven[back[hit]]
            o_status[idx[hit]] = self._out_status[back[hit]]
            fresh[idx[hit]] = False
        todo_o = np.flatnonzero(fresh)
        n_bad_o = 0
        out_to_in = float(o_worst.max(initial=0.0))
        if len(todo_o):
            T = own[todo_o]
            inp = self.input
            D0 = np.zeros(T.shape)
            F0 = inp.items[np.minimum(inp.off[T], len(inp.items) - 1)]  # a corner's first input face
            for r, c in zip(*np.nonzero(inp.off[T] == inp.off[T + 1])):  # a corner on no input face
                p = self.V[T[r, c]]
                D0[r, c], F0[r, c], _ = _near(p[0], p[1], p[2], -1, -1.0, b, *inp.args())
                queries += 1
            C = np.ascontiguousarray(self.V[T])
            # the input's spacing under the face, no coarser than SAMPLE_BOUNDS x the bound
            spacing = np.minimum(self.step[T].mean(axis=1), SAMPLE_BOUNDS * b)
            longest = np.linalg.norm(C - np.roll(C, 1, axis=1), axis=2).max(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                steps = np.clip(np.nan_to_num(np.ceil(longest / spacing), nan=1.0, posinf=64.0), 1, 64)
            st_o, w_o, unp_o, _, near_o, _, _, p, qn, a, lp = _certify(
                C, D0, np.ascontiguousarray(F0), steps.astype(np.int64), 0.5 * spacing, DEPTH_OUT, NEAR, b, STRICT_OUT,
                *inp.args())
            pieces, queries, asked, lips = pieces + p, queries + qn, asked + a, lips + lp
            good = st_o != 1
            o_worst[todo_o[good]], o_unp[todo_o[good]] = w_o[good], unp_o[good]
            o_status[todo_o] = st_o
            self._out_status = np.concatenate([self._out_status, st_o[good]])
            self._out_rows = np.concatenate([self._out_rows, T[good]])
            self._out_worst = np.concatenate([self._out_worst, w_o[good]])
            self._out_unproven = np.concatenate([self._out_unproven, unp_o[good]])
            self._out_index = RowIndex(self._out_rows)
            n_bad_o = int((~good).sum())
            locks.append(self.F[near_o[~good & (near_o >= 0)]].reshape(-1))
            out_to_in = float(max(out_to_in, w_o.max(initial=0.0)))
        lock = np.concatenate(locks)
        lock = np.unique(lock[lock >= 0])
        violations = int(len(bad_v) + len(bad_f) + n_bad_o)
        self.samples += queries
        self.G = G
        # the last measurement, per input vertex (distance bound, the output face it is to),
        # per input face and per measured output face (0 proven, 1 beyond, 2 partly
        # unproven, 3 sampled)
        self.vertex_distance, self.vertex_face = vd, vf
        self.input_status, self.output_status = self._status_in.copy(), o_status
        self.proof = {"input_faces_to_prove": int(len(todo)), "output_faces_to_prove": int(len(todo_o)),
                      "not_proven": violations, "beyond": [int(len(bad_v)), int(len(bad_f)), n_bad_o],
                      "triangles_tried": int(pieces), "queries": int(queries),
                      "grid_queries": int(asked), "proven_by_lipschitz": int(lips),
                      "unproven_input_area_m2": float(self._unproven_in.sum()),
                      "unproven_output_area_m2": float(o_unp.sum())}
        self._m = Measurement(in_to_out, out_to_in, lock, violations, int(queries))
        return self._m

    def prove(self, G, check=None):
        """The last measurement of ``G``: :meth:`measure` proves as it measures."""
        return self._m

    def certified_share(self):
        """The share of the input's area proven within the bound of the last output (every
        point of it, not samples), by area."""
        total = float(self.area_in.sum())
        if total <= 0:
            return 1.0
        proven = self.area_in[self._status_in == 0].sum() + (self.area_in - self._unproven_in)[
            self._status_in == 2].sum()
        return float(proven / total)
