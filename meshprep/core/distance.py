"""The distance between a surface and a simplified version of it at dense samples
(:class:`BandDistance`, what lod's raw path ``--no-enforce`` reports): exact point-to-triangle
distances through libigl's AABB tree (:class:`SurfaceIndex`), and convex certificates that
prove the bound for whole edges and faces — the kernels (point-triangle distance, the
certificate) that lod's enforced measure, :mod:`meshprep.core.certified`, is built on.

The certificate: for a piece P of a surface (a triangle, or a segment) and any triangle t
of the other surface S, the distance d(p, t) is a convex function of p (the distance to a
convex set), so its largest value over P is at one of P's corners. Hence for every point p
of P,

    d(p, S) <= d(p, t) <= max over P's corners of d(corner, t),

an upper bound from a few exact point-triangle distances; the candidates t are the faces of
S nearest to P's corners (:func:`corner_certificate`). Where it fits the bound, every point
of P is proven within it, with no sample inside P.
"""

from dataclasses import dataclass

import numpy as np

from meshprep.core.tolerance import AREA
from meshprep.infra.compiled import jit


@jit
def _point_segment_distance(px, py, pz, ax, ay, az, bx, by, bz):
    """Exact distance from a point to the segment a-b (a point where a = b)."""
    dx, dy, dz = bx - ax, by - ay, bz - az
    dd = dx * dx + dy * dy + dz * dz
    t = 0.0
    if dd > 0.0:
        t = min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy + (pz - az) * dz) / dd))
    qx, qy, qz = ax + t * dx - px, ay + t * dy - py, az + t * dz - pz
    return np.sqrt(qx * qx + qy * qy + qz * qz)


@jit
def _point_triangle_distance(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Exact distance from a point to a triangle (Ericson, Real-Time Collision Detection,
    2005, 5.1.5); a degenerate triangle (zero area within
    :data:`~meshprep.core.tolerance.AREA` of its edges) is the union of its edges."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    nx, ny, nz = aby * acz - abz * acy, abz * acx - abx * acz, abx * acy - aby * acx
    if nx * nx + ny * ny + nz * nz <= (AREA * AREA) * (abx * abx + aby * aby + abz * abz) * (
            acx * acx + acy * acy + acz * acz):
        return min(_point_segment_distance(px, py, pz, ax, ay, az, bx, by, bz),
                   _point_segment_distance(px, py, pz, bx, by, bz, cx, cy, cz),
                   _point_segment_distance(px, py, pz, cx, cy, cz, ax, ay, az))
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = ax, ay, az
    else:
        bpx, bpy, bpz = px - bx, py - by, pz - bz
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - cx, py - cy, pz - cz
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = bx, by, bz
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = cx, cy, cz
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            t = d1 / (d1 - d3)
            qx, qy, qz = ax + t * abx, ay + t * aby, az + t * abz
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            t = d2 / (d2 - d6)
            qx, qy, qz = ax + t * acx, ay + t * acy, az + t * acz
        elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            qx, qy, qz = bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
        else:
            s = va + vb + vc
            v, w = vb / s, vc / s
            qx, qy, qz = ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w
    dx, dy, dz = px - qx, py - qy, pz - qz
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@jit
def point_triangle_distances(P, T):
    """(n,) float64: the exact distance from each point P[i] (n, 3) to triangle T[i] (n, 3, 3)."""
    out = np.empty(P.shape[0])
    for i in range(P.shape[0]):
        out[i] = _point_triangle_distance(P[i, 0], P[i, 1], P[i, 2], T[i, 0, 0], T[i, 0, 1], T[i, 0, 2],
                                          T[i, 1, 0], T[i, 1, 1], T[i, 1, 2], T[i, 2, 0], T[i, 2, 1], T[i, 2, 2])
    return out


@jit
def corner_certificate(C, cand, SV, SF):
    """The convex certificate of pieces with corners ``C`` (n, 3, 3) [m] (a segment: its
    second end twice) against candidate triangles ``cand`` (n, k) of the surface (SV, SF):
    for each piece the smallest over its candidates of the largest corner distance — every
    point of the piece lies within it of the surface (module text) — and the candidate that
    gives it. Returns (bounds (n,), faces (n,) int64)."""
    n, k = cand.shape
    out = np.empty(n)
    face = np.empty(n, np.int64)
    for i in range(n):
        best = np.inf
        arg = cand[i, 0]
        for j in range(k):
            f = cand[i, j]
            a, b, c = SF[f, 0], SF[f, 1], SF[f, 2]
            worst = 0.0
            for m in range(3):
                d = _point_triangle_distance(C[i, m, 0], C[i, m, 1], C[i, m, 2], SV[a, 0], SV[a, 1], SV[a, 2],
                                             SV[b, 0], SV[b, 1], SV[b, 2], SV[c, 0], SV[c, 1], SV[c, 2])
                if d > worst:
                    worst = d
                if worst >= best:
                    break
            if worst < best:
                best, arg = worst, f
        out[i] = best
        face[i] = arg
    return out, face


class SurfaceIndex:
    """A triangle surface (vertices (n, 3) float64 [m], faces (m, 3)) behind libigl's AABB
    tree: nearest points and the faces they lie on, for many points at once (libigl runs the
    queries on every core)."""

    def __init__(self, vertices, faces):
        import igl

        self.V = np.ascontiguousarray(vertices, np.float64)
        self.F = np.ascontiguousarray(faces, np.int64)
        self.tree = igl.AABB()
        self.tree.init(self.V, self.F)

    def nearest(self, points):
        """(distance (n,) [m], face (n,) int64) of the nearest point of the surface. Many
        points are queried in Morton order (the tree's walks then share their cache lines:
        several times faster than a scattered order) and returned in the order given."""
        points = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
        if not len(points):
            return np.zeros(0), np.zeros(0, np.int64)
        order = morton_order(points) if len(points) > 50_000 else None
        if order is not None:
            points = np.ascontiguousarray(points[order])
        d2, face, _ = self.tree.squared_distance(self.V, self.F, points)
        d, face = np.sqrt(np.maximum(d2, 0.0)), np.asarray(face, np.int64)
        if order is not None:
            back = np.empty_like(order)
            back[order] = np.arange(len(order))
            d, face = d[back], face[back]
        return d, face


def _spread(x):
    """Spread the low 21 bits of ``x`` (uint64) to every third bit."""
    x = x & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        x = (x | (x << np.uint64(shift))) & np.uint64(mask)
    return x


def morton_order(points):
    """(n,) int64: an order of ``points`` (n, 3) along a Morton (Z-order) curve of their box."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    q = ((points - lo) / np.maximum(hi - lo, 1e-300) * (2**21 - 1)).astype(np.uint64)
    code = _spread(q[:, 0]) | (_spread(q[:, 1]) << np.uint64(1)) | (_spread(q[:, 2]) << np.uint64(2))
    return np.argsort(code, kind="stable")


def _row_keys(rows):
    """uint64 keys of triangles (n, 3): their sorted vertex triple mixed into one word (equal
    triangles, in any vertex order, get equal keys; different ones may collide, and
    :class:`RowIndex` checks)."""
    s = np.sort(np.asarray(rows, np.int64), axis=1).astype(np.uint64)
    with np.errstate(over="ignore"):
        return (s[:, 0] * np.uint64(0x9E3779B97F4A7C15)) ^ (s[:, 1] * np.uint64(0xC2B2AE3D27D4EB4F)) ^ \
            (s[:, 2] * np.uint64(0x165667B19E3779F9))


@jit
def _lower_bound(keys, key):
    """The first index of sorted ``keys`` not below ``key``."""
    a, b = 0, keys.shape[0]
    while a < b:
        mid = (a + b) // 2
        if keys[mid] < key:
            a = mid + 1
        else:
            b = mid
    return a


@jit
def _find_rows(keys, order, sorted_rows, qkeys, qrows, out):
    """For each query: the index of an equal row among the indexed ones, or -1 (a binary
    search on the keys, then the run of equal keys compared row by row)."""
    n = keys.shape[0]
    for i in range(qkeys.shape[0]):
        k = qkeys[i]
        out[i] = -1
        j = _lower_bound(keys, k)
        while j < n and keys[j] == k:
            r = order[j]
            if (sorted_rows[r, 0] == qrows[i, 0] and sorted_rows[r, 1] == qrows[i, 1]
                    and sorted_rows[r, 2] == qrows[i, 2]):
                out[i] = r
                break
            j += 1


class RowIndex:
    """Triangles (n, 3) indexed for finding equal triangles (the same three vertices, any
    order) among them, fast: built once, queried many times."""

    def __init__(self, rows):
        self.rows = np.ascontiguousarray(np.sort(np.asarray(rows, np.int64).reshape(-1, 3), axis=1))
        keys = _row_keys(self.rows)
        self.order = np.argsort(keys, kind="stable")
        self.keys = np.ascontiguousarray(keys[self.order])

    def find(self, rows):
        """(m,) int64: for each of ``rows`` (m, 3) the index of an equal indexed row, or -1."""
        rows = np.ascontiguousarray(np.sort(np.asarray(rows, np.int64).reshape(-1, 3), axis=1))
        out = np.empty(len(rows), np.int64)
        if len(rows):
            _find_rows(self.keys, self.order, self.rows, _row_keys(rows), rows, out)
        return out


def match_rows(old, new):
    """For each triangle of ``old`` (n, 3) the index of the same triangle (the same three
    vertices, any order) in ``new`` (m, 3), or -1."""
    if not len(old) or not len(new):
        return np.full(len(old), -1, np.int64)
    return RowIndex(new).find(old)


def grid_samples(T, spacing, max_per_edge=64):
    """Points on triangles ``T`` (n, 3, 3) [m] on a barycentric grid with no edge step
    longer than ``spacing`` [m] (a number, or one per triangle; corners included), and the
    triangle each belongs to."""
    L = np.linalg.norm(T - np.roll(T, 1, axis=1), axis=2).max(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.nan_to_num(L / np.asarray(spacing, np.float64), nan=1.0, posinf=max_per_edge)
    steps = np.clip(np.ceil(ratio).astype(np.int64), 1, max_per_edge)
    points, owner = [], []
    for k in np.unique(steps):
        sel = np.flatnonzero(steps == k)
        i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
        keep = (i + j) <= k
        w = np.stack([i[keep], j[keep]], axis=1) / k  # (s, 2) barycentrics of corners 1 and 2
        a = T[sel, 0]
        P = a[:, None] + w[None, :, :1] * (T[sel, 1] - a)[:, None] + w[None, :, 1:] * (T[sel, 2] - a)[:, None]
        points.append(P.reshape(-1, 3))
        owner.append(np.repeat(sel, len(w)))
    if not points:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    return np.concatenate(points), np.concatenate(owner)


def quarter(T):
    """(4n, 3, 3): each triangle of ``T`` (n, 3, 3) cut at its edges' midpoints into four."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    ab, bc, ca = 0.5 * (a + b), 0.5 * (b + c), 0.5 * (c + a)
    return np.stack([np.stack([a, ab, ca], 1), np.stack([ab, b, bc], 1), np.stack([ca, bc, c], 1),
                     np.stack([ab, bc, ca], 1)], 1).reshape(-1, 3, 3)


def certify(T, owner, index, bound, depth):
    """Prove every point of triangles ``T`` (n, 3, 3) [m] within ``bound`` of the surface behind
    ``index`` (a :class:`SurfaceIndex`), or find where it is not: each triangle's corners
    and centroid are measured exactly; where one is beyond the bound the triangle fails (a point
    beyond it); else the convex certificate against their nearest faces (module text) proves
    it, or it is cut in four and its quarters are tried, down to ``depth`` cuts (their corners
    are so many more exact samples). A quarter still unproven at the last depth is proven by
    the distance's Lipschitz bound — no point is farther from its nearest corner than the
    longest edge / √3 — or left unproven: sampled at its corners, not proven between them
    (counted, with its area).

    Returns (owners of the failing triangles (k,) int64, the face of the surface nearest to
    each one's farthest corner (k,), figures: triangles tried, queries, proven by the
    Lipschitz bound, unproven and their area [m²])."""
    bad, near = [], []
    tried = queries = by_lipschitz = 0
    unproven = np.zeros((0, 3, 3))
    T = np.ascontiguousarray(T, np.float64)
    owner = np.asarray(owner, np.int64)
    for level in range(depth + 1):
        if not len(T):
            break
        tried += len(T)
        P = np.ascontiguousarray(T.reshape(-1, 3))
        # corners shared by neighbouring quarters are one query (midpoints are bit for bit alike)
        _, first, inverse = np.unique(P.view(np.dtype((np.void, 24))).ravel(), return_index=True,
                                      return_inverse=True)
        d, f = index.nearest(np.concatenate([P[first], T.mean(axis=1)]))
        queries += len(first) + len(T)
        dc, fc = d[len(first):], f[len(first):]  # the centroids' (a candidate, and a sample)
        d, f = d[:len(first)][inverse].reshape(-1, 3), f[:len(first)][inverse].reshape(-1, 3)
        d, f = np.column_stack([d, dc]), np.column_stack([f, fc])
        worst = np.argmax(d, axis=1)
        over = d[np.arange(len(d)), worst] > bound
        bad.append(owner[over])
        near.append(f[over, worst[over]])
        T, owner, d, f = T[~over], owner[~over], d[~over, :3], f[~over]
        ub, _ = corner_certificate(T, np.ascontiguousarray(f), index.V, index.F)
        left = ub > bound
        T, owner, d = T[left], owner[left], d[left]
        if level == depth and len(T):
            edge = np.linalg.norm(T - np.roll(T, 1, axis=1), axis=2).max(axis=1)
            fail = d.max(axis=1) + edge / np.sqrt(3.0) > bound
            by_lipschitz += int((~fail).sum())
            unproven = T[fail]
            break
        T, owner = quarter(T), np.repeat(owner, 4)
    area = 0.5 * np.linalg.norm(np.cross(unproven[:, 1] - unproven[:, 0], unproven[:, 2] - unproven[:, 0]), axis=1)
    figures = {"triangles_tried": int(tried), "queries": int(queries), "proven_by_lipschitz": by_lipschitz,
               "unproven": int(len(unproven)), "unproven_area_m2": float(area.sum())}
    return np.concatenate(bad) if bad else np.zeros(0, np.int64), \
        np.concatenate(near) if near else np.zeros(0, np.int64), figures


@dataclass
class Measurement:
    """One measurement of :class:`BandDistance`: the largest sampled distance each way [m],
    the input vertices to lock where the bound is exceeded, and the work done."""

    in_to_out: float
    out_to_in: float
    lock: np.ndarray  # (k,) int64 input vertices near samples beyond the bound
    violations: int  # samples beyond the bound
    queries: int  # nearest-point queries this measurement made


class BandDistance:
    """The two-sided distance between a band's input surface and successive simplified
    versions of it (each made of the input's own vertices), measured by exact
    point-to-triangle distances (libigl's AABB) at samples:

    - input to output: every input vertex, every input edge's midpoint and every input face's
      centroid — the corners and centroids of each input face's quarters;
    - output to input: every output face on a barycentric grid whose step is the input's own
      spacing there (the mean over the face's corners of the longest input edge at each:
      each output face is sampled as densely as the input surface under it).

    Between samples the distance cannot exceed the sampled one by more than the distance to
    the nearest sample (it is 1-Lipschitz): half an input edge one way, the step / √3 the
    other — the input's own resolution, below which it holds no shape to lose. Measurements are incremental: a sample within the bound whose nearest
    output face is still there keeps its distance (the true one can only be smaller), and an
    output face that was measured before keeps its own (the input does not change).
    """

    def __init__(self, vertices, faces, bound):
        from meshprep.core.geometry import unique_edges

        self.V = np.ascontiguousarray(vertices, np.float64)
        self.F = np.ascontiguousarray(faces, np.int64)
        self.bound = float(bound)
        self.input = SurfaceIndex(self.V, self.F)
        used = np.unique(self.F)
        E, self.face_edge = unique_edges(self.F)
        length = np.linalg.norm(self.V[E[:, 0]] - self.V[E[:, 1]], axis=1)
        self.step = np.zeros(len(self.V))  # per vertex: its longest input edge [m]
        np.maximum.at(self.step, E[:, 0], length)
        np.maximum.at(self.step, E[:, 1], length)
        self.spacing = float(np.median(length)) if len(length) else 0.0
        # the samples: the used vertices, the edges' midpoints, the faces' centroids, in that
        # order (made on demand: :meth:`points`, :meth:`owners`)
        self.used = used
        self.n_v, self.n_e = len(used), len(E)
        self.n_samples = len(used) + len(E) + len(self.F)
        self.E = E
        self.vpos = np.full(len(self.V), -1, np.int64)  # vertex -> its sample
        self.vpos[used] = np.arange(len(used))
        self.a_dist = None
        self.a_face = None
        self.G = None
        self.G_index = None
        self.F_index = RowIndex(self.F)
        self.b_dist = None  # per face of G: the largest sampled distance
        self.b_worst = None  # per face of G: the input face nearest to that sample
        self.out = None  # the last measured output's index
        self.proven_out = None  # output faces proven within the bound of the input (prove)
        self.samples = self.n_samples

    def measure(self, G, check=None):
        """Measure the output faces ``G`` (k, 3) (indices into the vertices); returns a
        :class:`Measurement`. ``check``: only the first ``check`` faces are measured to the
        input (the rest is context: output around a piece measured against the input around
        it, which the input's samples may lie nearest to); default all."""
        G = np.ascontiguousarray(G, np.int64)
        check = len(G) if check is None else int(check)
        out = SurfaceIndex(self.V, G)
        G_index = RowIndex(G)
        self.out = out
        b_dist, b_worst = np.zeros(len(G)), np.zeros(len(G), np.int64)
        if self.G is None:
            self.a_dist, self.a_face = np.zeros(self.n_samples), np.zeros(self.n_samples, np.int64)
            redo = np.ones(self.n_samples, bool)
            fresh = np.ones(len(G), bool)
        else:
            moved = G_index.find(self.G)
            self.a_face = moved[self.a_face]
            # a kept distance is an upper bound (a new face may lie nearer): samples beyond the
            # bound, and those whose nearest face is gone, are measured again
            redo = (self.a_face < 0) | (self.a_dist > self.bound)
            back = self.G_index.find(G)
            fresh = back < 0
            b_dist[~fresh], b_worst[~fresh] = self.b_dist[back[~fresh]], self.b_worst[back[~fresh]]
        fresh[check:] = False  # context: not measured to the input (its distances stay 0)
        queries = self._measure_inputs(G, out, redo)
        # an output face that is an input face lies on the input
        found = self.F_index.find(G[fresh])
        same = np.zeros(len(G), bool)
        same[np.flatnonzero(fresh)[found >= 0]] = True
        b_worst[same] = found[found >= 0]
        fresh &= ~same
        if fresh.any():
            P, owner = grid_samples(self.V[G[fresh]], self.step[G[fresh]].mean(axis=1))
            d, f = self.input.nearest(P)
            queries += len(P)
            self.samples += len(P)
            idx = np.flatnonzero(fresh)[owner]
            order = np.lexsort((d, idx))  # per face, its samples by distance: the last is the worst
            last = np.r_[idx[order][1:] != idx[order][:-1], True]
            b_dist[idx[order][last]] = d[order][last]
            b_worst[idx[order][last]] = f[order][last]
        self.G, self.b_dist, self.b_worst = G, b_dist, b_worst
        self.G_index = G_index
        over_a = self.a_dist > self.bound
        over_b = b_dist > self.bound
        lock = np.concatenate([self.owners(np.flatnonzero(over_a)).reshape(-1), self.F[b_worst[over_b]].reshape(-1)])
        lock = np.unique(lock[lock >= 0])
        return Measurement(float(self.a_dist.max(initial=0.0)), float(b_dist.max(initial=0.0)), lock,
                           int(over_a.sum() + over_b.sum()), queries)

    def prove(self, G, check=None, depth_in=2, depth_out=3, near=0.7):
        """Prove the last measured output ``G`` within the bound everywhere, not only at the
        samples (:func:`certify`): each input face whose convex certificate from its samples'
        nearest output faces fails is cut into quarters down to ``depth_in`` times; each of the
        first ``check`` output faces that is not an input face, down to ``depth_out`` times
        (an output face spans several input faces; one proven in an earlier call is not
        proven again). Only faces whose samples come within ``near`` × the bound are proven:
        below it, the rest of the bound stands for the distance between samples, which the
        input's spacing limits (the area left so is counted as unproven only where tried).
        Returns a :class:`Measurement`: its
        violations are the triangles not proven (a corner beyond the bound, or beyond the
        Lipschitz bound at the last depth), its lock the input vertices next to them; the
        figures of the proof in :attr:`proof`."""
        G = np.ascontiguousarray(G, np.int64)
        check = len(G) if check is None else int(check)
        C = self.V[self.F]
        at = self.vpos
        ub = self._face_bounds(G)
        nv, ne = self.n_v, self.n_e
        face_max = np.maximum(np.maximum(self.a_dist[at[self.F]].max(axis=1),
                                         self.a_dist[nv + self.face_edge].max(axis=1)), self.a_dist[nv + ne:])
        todo = np.flatnonzero((ub > self.bound) & (face_max > near * self.bound))
        out = self.out if self.out is not None and self.G is not None and np.array_equal(self.G, G) else \
            SurfaceIndex(self.V, G)
        bad_in, _, fig_in = certify(C[todo], todo, out, self.bound, depth_in)
        own = G[:check]
        new = (self.F_index.find(own) < 0) & (self.b_dist[:check] > near * self.bound)
        if self.proven_out is not None:  # proven before: the input does not change, it holds
            new &= self.proven_out.find(own) < 0
        new = np.flatnonzero(new)
        bad_out, near, fig_out = certify(self.V[own[new]], new, self.input, self.bound, depth_out)
        held = np.setdiff1d(new, bad_out)
        rows = own[held] if self.proven_out is None else np.concatenate([self.proven_out.rows, own[held]])
        self.proven_out = RowIndex(rows)
        lock = np.unique(np.concatenate([self.F[bad_in].reshape(-1), self.F[near].reshape(-1)]))
        self.proof = {"input_faces_to_prove": int(len(todo)), "output_faces_to_prove": int(len(new)),
                      "not_proven": int(len(bad_in) + len(bad_out)),
                      "triangles_tried": fig_in["triangles_tried"] + fig_out["triangles_tried"],
                      "queries": fig_in["queries"] + fig_out["queries"],
                      "proven_by_lipschitz": fig_in["proven_by_lipschitz"] + fig_out["proven_by_lipschitz"],
                      "unproven_input_area_m2": fig_in["unproven_area_m2"],
                      "unproven_output_area_m2": fig_out["unproven_area_m2"]}
        return Measurement(float(self.a_dist.max(initial=0.0)), float(self.b_dist[:check].max(initial=0.0)), lock,
                           int(len(bad_in) + len(bad_out)), self.proof["queries"])

    def owners(self, idx):
        """(k, 3) int64: the input vertices samples ``idx`` belong to (-1 pads): a vertex's
        own, an edge's two ends, a face's three corners."""
        idx = np.asarray(idx, np.int64)
        out = np.full((len(idx), 3), -1, np.int64)
        v, e = idx < self.n_v, (idx >= self.n_v) & (idx < self.n_v + self.n_e)
        f = idx >= self.n_v + self.n_e
        out[v, 0] = self.used[idx[v]]
        out[e, :2] = self.E[idx[e] - self.n_v]
        out[f] = self.F[idx[f] - self.n_v - self.n_e]
        return out

    def points(self, idx):
        """(k, 3) float64: the samples ``idx`` — a vertex, an edge's midpoint, a face's centroid."""
        own = self.owners(idx)
        count = (own >= 0).sum(axis=1)[:, None]
        return np.where(own[..., None] >= 0, self.V[np.maximum(own, 0)], 0.0).sum(axis=1) / count

    def _measure_inputs(self, G, out, redo):
        """Distances of the input's samples ``redo`` (bool mask) to the output ``G`` (its
        index ``out``), into ``a_dist`` / ``a_face``; returns the queries made. A vertex the
        output keeps lies on it; an edge midpoint or a face centroid is first given the convex
        certificate of its edge or face from its corners' nearest output faces (module text) —
        where that certifies the bound, it stands for the sample's distance (an upper bound of
        it) and no query is made."""
        queries = 0
        nv, ne = self.n_v, self.n_e
        # vertices: on the output where kept, else queried
        v = np.flatnonzero(redo[:nv])
        incident = np.full(len(self.V), -1, np.int64)
        incident[G.reshape(-1)] = np.repeat(np.arange(len(G)), 3)
        vid = self.used[v]
        kept = incident[vid] >= 0
        self.a_dist[v[kept]], self.a_face[v[kept]] = 0.0, incident[vid[kept]]
        ask = v[~kept]
        if len(ask):
            self.a_dist[ask], self.a_face[ask] = out.nearest(self.points(ask))
            queries += len(ask)
        # edge midpoints and centroids: certified from their corners' faces where possible
        for start, count, width in ((nv, ne, 2), (nv + ne, len(self.F), 3)):
            s = start + np.flatnonzero(redo[start:start + count])
            if not len(s):
                continue
            corners = self.owners(s)[:, :width]
            cand = np.ascontiguousarray(self.a_face[self.vpos[corners]])  # (k, width)
            C = np.ascontiguousarray(self.V[corners])
            if width == 2:  # a segment: its two ends, the second one twice
                C = np.ascontiguousarray(np.concatenate([C, C[:, 1:]], axis=1))
            ub, best = corner_certificate(C, cand, self.V, G)
            ok = ub <= self.bound
            self.a_dist[s[ok]], self.a_face[s[ok]] = ub[ok], best[ok]
            ask = s[~ok]
            if len(ask):
                self.a_dist[ask], self.a_face[ask] = out.nearest(self.points(ask))
                queries += len(ask)
        return queries

    def _face_bounds(self, G):
        """(n_faces,): each input face's convex certificate against the last measured output
        ``G``, its candidates the output faces nearest to its corners' and centroid's samples."""
        at = self.vpos
        cand = np.column_stack([self.a_face[self.n_v + self.n_e:], self.a_face[at[self.F[:, 0]]],
                                self.a_face[at[self.F[:, 1]]], self.a_face[at[self.F[:, 2]]]])
        ub, _ = corner_certificate(np.ascontiguousarray(self.V[self.F]), np.ascontiguousarray(cand), self.V, G)
        return ub

    def certified_share(self):
        """The share of the input's area proven within the bound of the last output: input
        faces whose convex certificate (the module's text) holds, by area."""
        C = self.V[self.F]
        ub = self._face_bounds(self.G)
        area = 0.5 * np.linalg.norm(np.cross(C[:, 1] - C[:, 0], C[:, 2] - C[:, 0]), axis=1)
        total = float(area.sum())
        return float(area[ub <= self.bound].sum() / total) if total > 0 else 1.0
