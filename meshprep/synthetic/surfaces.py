"""Surface builders that tessellate like a range scan: dense, near-uniform triangles.

A :class:`Builder` collects parametric grids with a target edge length ``h`` [m]. With
``count_only`` it only counts triangles, so a scale's edge length can be solved for its
triangle budget before any array is made.
"""

import math

import numpy as np


class Builder:
    """Accumulates triangle parts. ``h`` [m] is the target edge length."""

    def __init__(self, h, count_only=False):
        self.h = float(h)
        self.count_only = count_only
        self.count = 0
        self.vertices = []  # list of (n, 3) float64
        self.faces = []  # list of (m, 3) int64, local to the matching vertices
        self.part = []  # part name per entry

    def n(self, length, minimum=1):
        """Segments for an edge of ``length`` [m]: the fewest with length/segments <= h."""
        return max(minimum, math.ceil(length / self.h - 1e-9))

    def add(self, V, F, part):
        self.count += len(F)
        if not self.count_only:
            self.vertices.append(np.asarray(V, np.float64).reshape(-1, 3))
            self.faces.append(np.asarray(F, np.int64).reshape(-1, 3))
            self.part.append(part)

    def grid(self, fn, us, vs, part, outward=None, cell_mask=None):
        """Tessellate ``fn(U, V) -> (..., 3)`` over the tensor grid ``us`` x ``vs``.

        Faces are oriented along ``dP/du x dP/dv``, or flipped to agree with ``outward``
        (3,) when given. ``cell_mask`` (len(us)-1, len(vs)-1) bool keeps only some cells.
        """
        nu, nv = len(us) - 1, len(vs) - 1
        n_cells = nu * nv if cell_mask is None else int(np.count_nonzero(cell_mask))
        if self.count_only:
            self.count += 2 * n_cells
            return
        U, V = np.meshgrid(np.asarray(us, float), np.asarray(vs, float), indexing="ij")
        P = fn(U, V).reshape(-1, 3)  # ((nu+1)*(nv+1), 3)
        idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]  # (nu, nv) each
        if cell_mask is not None:
            a, b, c, d = a[cell_mask], b[cell_mask], c[cell_mask], d[cell_mask]
        # alternate the diagonal like a scanner's grid triangulation does not: keep it
        # uniform so the mesh is regular
        F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
        if outward is not None:
            F = _orient(P, F, outward)
        self.add(P, F, part)

    def rect(self, origin, eu, ev, part, outward=None):
        """A planar parallelogram ``origin + s*eu + t*ev``, s, t in [0, 1]."""
        o, eu, ev = (np.asarray(x, float) for x in (origin, eu, ev))
        us = np.linspace(0, 1, self.n(np.linalg.norm(eu)) + 1)
        vs = np.linspace(0, 1, self.n(np.linalg.norm(ev)) + 1)
        self.grid(lambda U, V: o + U[..., None] * eu + V[..., None] * ev, us, vs, part,
                  outward=np.cross(eu, ev) if outward is None else outward)

    def breaks(self, points):
        """Grid coordinates through every break point, spaced <= h between them."""
        out = [points[0]]
        for a, b in zip(points[:-1], points[1:]):
            out += list(np.linspace(a, b, self.n(b - a) + 1)[1:])
        return np.array(out)

    def coords(self, lo, hi, breakpoints=()):
        """Grid coordinates from ``lo`` to ``hi`` through every break point between them.

        Parts of one structure that pass the same break points get identical coordinates
        along shared edges (the same ``linspace`` calls), so they weld without T-junctions.
        """
        inner = sorted({float(b) for b in breakpoints if lo < b < hi})
        return self.breaks([lo] + inner + [hi])

    def plan_ring(self, outer, inner, z, part, up=True, xb=(), yb=()):
        """Horizontal rectangle ``outer`` minus rectangle ``inner`` (or None) at height z.

        Rectangles are (x0, y0, x1, y1). The tensor grid passes through the inner
        rectangle's edges and the break points ``xb``, ``yb``, so walls standing on its edges
        share its vertices.
        """
        X0, Y0, X1, Y1 = outer
        if inner is None:
            xs, ys = self.coords(X0, X1, xb), self.coords(Y0, Y1, yb)
            mask = None
        else:
            x0, y0, x1, y1 = inner
            xs = self.coords(X0, X1, list(xb) + [x0, x1])
            ys = self.coords(Y0, Y1, list(yb) + [y0, y1])
            cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
            mask = ~((cx[:, None] > x0) & (cx[:, None] < x1) & (cy[None, :] > y0) & (cy[None, :] < y1))
        self.grid(lambda U, V: np.stack([U, V, np.full_like(U, z)], -1), xs, ys, part,
                  outward=(0, 0, 1 if up else -1), cell_mask=mask)

    def walls(self, rect, z0, z1, part, inward=False, xb=(), yb=()):
        """The four vertical faces of the box ``rect`` x [z0, z1], facing out (or in); their
        horizontal coordinates pass the break points ``xb``, ``yb``."""
        x0, y0, x1, y1 = rect
        sign = -1.0 if inward else 1.0
        xs, ys = self.coords(x0, x1, xb), self.coords(y0, y1, yb)
        zs = np.linspace(z0, z1, self.n(z1 - z0) + 1)
        for x, facing in ((x1, sign), (x0, -sign)):
            self.grid(lambda Y, Z, x=x: np.stack([np.full_like(Y, x), Y, Z], -1), ys, zs, part,
                      outward=(facing, 0, 0))
        for y, facing in ((y1, sign), (y0, -sign)):
            self.grid(lambda X, Z, y=y: np.stack([X, np.full_like(X, y), Z], -1), xs, zs, part,
                      outward=(0, facing, 0))

    def box(self, lo, hi, part, top=True, bottom=True):
        x0, y0, z0 = lo
        x1, y1, z1 = hi
        self.walls((x0, y0, x1, y1), z0, z1, part)
        if top:
            self.plan_ring((x0, y0, x1, y1), None, z1, part, up=True)
        if bottom:
            self.plan_ring((x0, y0, x1, y1), None, z0, part, up=False)

    def rows(self, rows, part, outward):
        """Triangulate between consecutive polylines (a list of (k_j, 3) arrays).

        Each pair of rows is zipped by arc-length parameter, so rows with different point
        counts join with near-uniform triangles and no T-junctions.
        """
        tris = []
        offsets = np.cumsum([0] + [len(r) for r in rows[:-1]])
        for j in range(len(rows) - 1):
            A, B = rows[j], rows[j + 1]
            sa, sb = _arc_param(A), _arc_param(B)
            na = len(A) - 1
            events = np.argsort(np.concatenate([sa[1:] - 1e-12, sb[1:]]), kind="stable")
            is_a = events < na  # (na + nb,)
            i = np.cumsum(is_a) - is_a  # index into A before the event
            k = np.cumsum(~is_a) - ~is_a  # index into B before the event
            oa, ob = offsets[j], offsets[j + 1]
            t = np.where(is_a[:, None],
                         np.stack([oa + i, oa + i + 1, ob + k], -1),
                         np.stack([oa + i, ob + k + 1, ob + k], -1))
            tris.append(t)
        if self.count_only:
            self.count += sum(len(t) for t in tris)
            return
        V = np.concatenate(rows)
        F = np.concatenate(tris)
        area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
        F = F[area2 > 1e-12]  # rows that end in one point give empty triangles at the tip
        self.add(V, _orient(V, F, outward), part)


def _arc_param(P):
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return s / s[-1] if s[-1] > 0 else np.linspace(0, 1, len(P))


def _orient(P, F, outward):
    """Flip all faces if their area-weighted normal disagrees with ``outward`` (3,)."""
    n = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]]).sum(axis=0)
    return F[:, ::-1].copy() if float(n @ np.asarray(outward, float)) < 0 else F


def weld(V, F, tol):
    """Merge vertices within about ``tol`` [m] (grid snapping); returns ``(V, F)``.
    Unused vertices are kept (the caller drops them)."""
    from meshprep.core.mesh import weld_arrays

    V, F, _ = weld_arrays(V, F, tol)
    return V, F
