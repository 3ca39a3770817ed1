"""Vectorised geometric kernels: edges, angles, point-triangle distance, triangle-triangle
intersection. Shapes are named in each docstring; all float64."""

import numpy as np

from meshprep.core import tolerance


def unique_edges(faces):
    """Edges of ``faces`` (n_faces, 3).

    Returns
    -------
    edges : (n_edges, 2) int64 — sorted vertex pairs
    face_edge : (n_faces, 3) int64 — edge id of edge j = (f[j], f[(j+1) % 3])
    """
    F = np.asarray(faces, np.int64)
    keys, n = _edge_keys(F)
    uniq, inverse = np.unique(keys, return_inverse=True)
    return np.stack([uniq // n, uniq % n], axis=1), inverse.reshape(-1, 3)


def split_edges(V, F, edges, face_edge, marked):
    """Faces after splitting the ``marked`` edges at their midpoints, conformingly (red-green):
    a face with one marked edge becomes two triangles, with two three (the quad cut along its
    shorter diagonal), with three four, so no T-junction appears and every face keeps its
    winding. The midpoint of the k-th marked edge is vertex ``len(V) + k``; the caller appends
    the midpoints (and their attributes) in that order.

    Parameters
    ----------
    V : (n_verts, 3) float64; F : (n_faces, 3) int64
    edges, face_edge : :func:`unique_edges` of F; marked : (n_edges,) bool

    Returns
    -------
    faces : (n_new, 3) int64; parent : (n_new,) int64 — the face each new face lies in
    """
    V, F = np.asarray(V, np.float64), np.asarray(F, np.int64)
    mid = np.full(len(edges), -1, np.int64)
    mid[marked] = len(V) + np.arange(int(np.count_nonzero(marked)))
    P = np.vstack([V, 0.5 * (V[edges[marked, 0]] + V[edges[marked, 1]])])
    m = marked[face_edge]  # (n_faces, 3)
    count = m.sum(1)
    # rotate: one marked edge -> edge 0; two -> the unmarked one is edge 2
    r = np.zeros(len(F), np.int64)
    r[count == 1] = np.argmax(m[count == 1], axis=1)
    r[count == 2] = (np.argmin(m[count == 2], axis=1) + 1) % 3
    j = (np.arange(3)[None, :] + r[:, None]) % 3
    g = np.take_along_axis(F, j, axis=1)
    M = mid[np.take_along_axis(face_edge, j, axis=1)]
    faces, parent = [], []
    index = np.arange(len(F))

    def emit(sel, *tris):
        for t in tris:
            faces.append(np.stack(t, axis=1)[sel])
            parent.append(index[sel])

    g0, g1, g2, M0, M1, M2 = g[:, 0], g[:, 1], g[:, 2], M[:, 0], M[:, 1], M[:, 2]
    emit(count == 0, (g0, g1, g2))
    emit(count == 1, (g0, M0, g2), (M0, g1, g2))
    two = count == 2
    short = np.linalg.norm(P[g0] - P[np.maximum(M1, 0)], axis=1) <= np.linalg.norm(
        P[np.maximum(M0, 0)] - P[g2], axis=1)
    emit(two, (M0, g1, M1))
    emit(two & short, (g0, M0, M1), (g0, M1, g2))
    emit(two & ~short, (g0, M0, g2), (M0, M1, g2))
    emit(count == 3, (g0, M0, M2), (M0, g1, M1), (M2, M1, g2), (M0, M1, M2))
    return np.concatenate(faces), np.concatenate(parent)


def _edge_keys(F):
    """(3 n_faces,) int64 keys lo * n + hi of each face's edges (j, j+1), and n: keys sort as
    the sorted vertex pairs do, so one 1-D sort stands for a row sort (many times faster)."""
    a, b = F.reshape(-1), np.roll(F, -1, axis=1).reshape(-1)
    n = int(F.max()) + 1 if F.size else 1
    return np.minimum(a, b) * n + np.maximum(a, b), n


def boundary_edges(faces):
    """(n_boundary, 2) int64: sorted vertex pairs of edges used by exactly one face."""
    keys, n = _edge_keys(np.asarray(faces, np.int64))
    uniq, counts = np.unique(keys, return_counts=True)
    once = uniq[counts == 1]
    return np.stack([once // n, once % n], axis=1)


def min_angles_deg(V, F):
    """(n_faces,) float64 [degrees]: each triangle's smallest angle (0 for degenerate)."""
    tri = np.asarray(V)[np.asarray(F)]
    a = np.linalg.norm(tri[:, 1] - tri[:, 2], axis=1)
    b = np.linalg.norm(tri[:, 2] - tri[:, 0], axis=1)
    c = np.linalg.norm(tri[:, 0] - tri[:, 1], axis=1)
    out = np.zeros(len(tri))
    ok = (a > 0) & (b > 0) & (c > 0)
    with np.errstate(invalid="ignore"):
        A = np.arccos(np.clip((b**2 + c**2 - a**2) / (2 * b * c), -1, 1))
        B = np.arccos(np.clip((a**2 + c**2 - b**2) / (2 * a * c), -1, 1))
    C = np.pi - A - B
    out[ok] = np.degrees(np.minimum(np.minimum(A, B), C))[ok]
    return out


def closest_point_on_triangles(p, a, b, c):
    """Closest points (n, 3) on triangles (a, b, c) (n, 3 each) to points ``p`` (n, 3).

    Ericson, Real-Time Collision Detection (2005), 5.1.5, vectorised over regions.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = 1.0 / (va + vb + vc)
        v = vb * denom
        w = vc * denom
        out = a + ab * v[:, None] + ac * w[:, None]  # inside the face
        # edge regions
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    region_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    region_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    region_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(region_bc[:, None], b + (c - b) * t_bc[:, None], out)
    out = np.where(region_ac[:, None], a + ac * t_ac[:, None], out)
    out = np.where(region_ab[:, None], a + ab * t_ab[:, None], out)
    # vertex regions last: they take precedence
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    # degenerate triangles: nearest of the three vertices
    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        cand = np.stack([a[bad], b[bad], c[bad]], 1)
        k = np.argmin(np.linalg.norm(cand - p[bad, None], axis=2), axis=1)
        out[bad] = cand[np.arange(len(k)), k]
    return out


def _segments_cross_triangles(p, q, a, b, c, eps):
    """(n,) bool: segment p->q crosses the interior of triangle (a, b, c) (not coplanar)."""
    d = q - p
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1) * np.linalg.norm(d, axis=1)
    ok = np.abs(det) > tolerance.AREA * scale
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = 1.0 / det
        s = p - a
        u = np.einsum("ij,ij->i", s, h) * inv
        qv = np.cross(s, e1)
        v = np.einsum("ij,ij->i", d, qv) * inv
        t = np.einsum("ij,ij->i", e2, qv) * inv
        return ok & (u > eps) & (v > eps) & (u + v < 1 - eps) & (t > eps) & (t < 1 - eps)


def _coplanar_overlap(A, B, eps):
    """(n,) bool: coplanar triangles A, B (n, 3, 3) overlap with positive area."""
    n = np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
    axis = np.argmax(np.abs(n), axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # (n, 2): drop the dominant axis
    rows = np.arange(len(A))[:, None, None]
    a2 = A[rows, np.arange(3)[None, :, None], keep[:, None, :]]  # (n, 3, 2)
    b2 = B[rows, np.arange(3)[None, :, None], keep[:, None, :]]
    hit = np.zeros(len(A), bool)

    def cross2(u, v):
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    for i in range(3):  # proper edge crossings
        p, r = a2[:, i], a2[:, (i + 1) % 3] - a2[:, i]
        for j in range(3):
            q, s = b2[:, j], b2[:, (j + 1) % 3] - b2[:, j]
            den = cross2(r, s)
            with np.errstate(invalid="ignore", divide="ignore"):
                t = cross2(q - p, s) / den
                u = cross2(q - p, r) / den
            hit |= (np.abs(den) > 0) & (t > eps) & (t < 1 - eps) & (u > eps) & (u < 1 - eps)

    def inside(pt, tri):  # strictly inside, either orientation
        s = [cross2(tri[:, (k + 1) % 3] - tri[:, k], pt - tri[:, k]) for k in range(3)]
        area = np.abs(cross2(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
        tol = eps * area
        return ((s[0] > tol) & (s[1] > tol) & (s[2] > tol)) | ((s[0] < -tol) & (s[1] < -tol) & (s[2] < -tol))

    for k in range(3):
        hit |= inside(a2[:, k], b2) | inside(b2[:, k], a2)
    hit |= inside(a2.mean(1), b2) | inside(b2.mean(1), a2)  # identical triangles
    return hit


def triangles_intersect(A, B, eps=tolerance.TRIANGLE):
    """(n,) bool: triangles A[i] and B[i] (n, 3, 3) intersect other than at shared boundary.

    Non-coplanar pairs: an edge of one crosses the other's interior (Möller-Trumbore with
    strict bounds, so touching at an edge or a vertex does not count). Coplanar pairs
    (within ``eps`` relative to their size): their interiors overlap.
    """
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    hit = np.zeros(len(A), bool)
    for i in range(3):
        p, q = A[:, i], A[:, (i + 1) % 3]
        hit |= _segments_cross_triangles(p, q, B[:, 0], B[:, 1], B[:, 2], eps)
        p, q = B[:, i], B[:, (i + 1) % 3]
        hit |= _segments_cross_triangles(p, q, A[:, 0], A[:, 1], A[:, 2], eps)
    na = np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
    size = np.linalg.norm(na, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        dist = np.abs(np.einsum("ikj,ij->ik", B - A[:, :1], na)) / size[:, None]
    extent = np.linalg.norm(A.max(1) - A.min(1), axis=1)
    coplanar = (size > 0) & np.all(dist <= tolerance.COPLANAR * extent[:, None], axis=1)
    if coplanar.any():
        hit[coplanar] |= _coplanar_overlap(A[coplanar], B[coplanar], eps)
    return hit
