"""The distance lod enforces its bound with: exact point-triangle distances, the convex
certificate's upper bound, the sampled two-sided measure and its incremental updates —
each against brute force."""

import itertools

import numpy as np
import pytest

from meshprep.core.distance import (
    BandDistance,
    RowIndex,
    SurfaceIndex,
    corner_certificate,
    grid_samples,
    match_rows,
    point_triangle_distances,
)
from meshprep.core.geometry import closest_point_on_triangles


def brute_distance(P, V, F):
    """(n,) exact distance from each point to the nearest of all triangles (V, F), the slow way."""
    T = V[F]
    out = np.full(len(P), np.inf)
    for k in range(len(F)):
        q = closest_point_on_triangles(P, *(np.broadcast_to(T[k, j], P.shape) for j in range(3)))
        out = np.minimum(out, np.linalg.norm(q - P, axis=1))
    return out


def bumpy(n, amplitude, rng, size=1.0):
    """A height field z = amplitude * noise over [0, size]², n x n cells."""
    s = np.linspace(0, size, n + 1)
    X, Y = np.meshgrid(s, s, indexing="ij")
    V = np.stack([X, Y, amplitude * rng.standard_normal(X.shape)], -1).reshape(-1, 3)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return V, F


def test_point_triangle_distance_matches_the_region_by_region_reference(rng):
    P = rng.normal(0, 2, (5000, 3))
    T = rng.normal(0, 1, (5000, 3, 3))
    T[:50, 2] = T[:50, 1]  # degenerate ones: a segment
    T[50:60, 1:] = T[50:60, :1]  # and a point
    ours = point_triangle_distances(P, T)
    q = closest_point_on_triangles(P, T[:, 0], T[:, 1], T[:, 2])
    assert np.allclose(ours, np.linalg.norm(q - P, axis=1), rtol=1e-9, atol=1e-12)


def test_the_nearest_point_query_is_exact(rng):
    V, F = bumpy(6, 0.05, rng)
    P = rng.random((2000, 3)) * [1.2, 1.2, 0.4] - [0.1, 0.1, 0.2]
    d, face = SurfaceIndex(V, F).nearest(P)
    assert np.allclose(d, brute_distance(P, V, F), atol=1e-12)
    assert np.allclose(point_triangle_distances(P, V[F[face]]), d, atol=1e-12)  # the face named is that near


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_certificate_bounds_every_point_of_each_triangle_and_segment(seed):
    """The convex certificate of a triangle (and of a segment) against its corners' nearest
    faces: every point of it, checked at dense random points by brute force, lies within the
    bound of the surface."""
    rng = np.random.default_rng(seed)
    V, F = bumpy(5, 0.03, rng)  # the surface
    A, FA = bumpy(3, 0.08, rng)  # triangles to certify against it
    A[:, 2] += 0.01
    S = SurfaceIndex(V, F)
    C = A[FA]
    _, near = S.nearest(C.reshape(-1, 3))
    ub, face = corner_certificate(np.ascontiguousarray(C), np.ascontiguousarray(near.reshape(-1, 3)), S.V, S.F)
    segments = np.ascontiguousarray(np.concatenate([C[:, :2], C[:, 1:2]], axis=1))
    ub_s, _ = corner_certificate(segments, np.ascontiguousarray(near.reshape(-1, 3)[:, :2]), S.V, S.F)
    for k in range(len(FA)):
        w = rng.dirichlet(np.ones(3), 400)
        pts = np.vstack([w @ C[k], C[k]])
        assert brute_distance(pts, V, F).max() <= ub[k] + 1e-12
        assert point_triangle_distances(pts, np.broadcast_to(V[F[face[k]]], (len(pts), 3, 3)).copy()).max() <= ub[k] + 1e-12
        s = rng.random(200)[:, None]
        on_segment = C[k, 0] + s * (C[k, 1] - C[k, 0])
        assert brute_distance(on_segment, V, F).max() <= ub_s[k] + 1e-12


def test_rows_are_found_in_any_vertex_order(rng):
    rows = rng.integers(0, 40, (3000, 3))
    index = RowIndex(rows)
    queries = np.concatenate([rows[::7][:, [2, 0, 1]], rng.integers(40, 60, (100, 3))])
    found = index.find(queries)
    assert (found[:len(rows[::7])] >= 0).all() and (found[len(rows[::7]):] == -1).all()
    assert (np.sort(rows[found[found >= 0]], 1) == np.sort(queries[found >= 0], 1)).all()
    assert (match_rows(rows[:10], rows[10:20]) >= -1).all()


def test_grid_samples_cover_each_triangle_at_the_spacing(rng):
    T = rng.random((20, 3, 3)) * 3
    spacing = np.full(20, 0.25)
    P, owner = grid_samples(T, spacing)
    for k in range(20):
        mine = P[owner == k]
        w = rng.dirichlet(np.ones(3), 300)
        far = np.linalg.norm((w @ T[k])[:, None] - mine[None], axis=2).min(axis=1).max()
        assert far <= 0.25  # every point of the triangle within one step of a sample
        assert np.linalg.norm(T[k][:, None] - mine[None], axis=2).min(axis=1).max() < 1e-12  # corners included


def test_band_distance_is_the_brute_force_distance_at_its_samples_and_stays_so_incrementally(rng):
    """A simplified-looking output (a subset of the input's faces plus coarse ones over a
    hole), measured once and again after it changes: each sample's kept distance is never
    below the true one, and the violations are the brute-force ones."""
    V, F = bumpy(8, 0.01, rng)
    keep = np.ones(len(F), bool)
    keep[20:60] = False  # a hole in the output...
    G1 = F[keep]
    measure = BandDistance(V, F, bound=0.004)
    m1 = measure.measure(G1)
    truth_a = brute_distance(measure.points(np.arange(measure.n_samples)), V, G1)
    assert (measure.a_dist >= truth_a - 1e-12).all()  # certified or exact: never below the truth
    assert m1.in_to_out == pytest.approx(truth_a.max(), abs=1e-12)
    over = truth_a > 0.004
    assert m1.violations >= over.sum() > 0
    own = measure.owners(np.flatnonzero(over)).reshape(-1)
    assert set(own[own >= 0].tolist()) <= set(m1.lock.tolist())
    # ...filled again: the distances drop to zero where the faces came back
    m2 = measure.measure(F)
    assert m2.in_to_out == pytest.approx(0.0, abs=1e-12) and m2.out_to_in == 0.0 and m2.violations == 0
    assert m2.queries < measure.n_samples  # incremental: the unchanged samples are not asked again


def pit(depth, width=1.0):
    """A square of side 2 at z = 0 whose centre sinks to z = -depth: four triangles, the
    centre vertex ``width`` × the rim's distance in (1: a pyramid)."""
    V = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0], [0, 0, -depth]], float)
    F = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    return V, F


def test_certify_finds_what_lies_between_samples_and_proves_only_what_holds(rng):
    """A flat triangle spanning a pit, its corners on the pit's rim (distance 0 at every
    corner: no sample there sees the pit): beyond the bound somewhere inside, certify fails
    it or leaves it unproven; proven, the brute-force distance at 2,000 points of it is
    within the bound. And a triangle that is the surface itself is proven at once."""
    from meshprep.core.distance import certify

    T = np.array([[[-1, -1, 0], [1, -1, 0], [0, 1, 0]]], float)
    w = rng.dirichlet(np.ones(3), 2000)
    seen = {"failed": 0, "proven": 0}
    for depth in (0.05, 0.1, 0.2, 0.4, 0.8):
        V, F = pit(depth)
        true_max = brute_distance(w @ T[0], V, F).max()
        for bound, cuts in itertools.product((0.05, 0.1, 0.3), (0, 3)):  # 0 cuts: the Lipschitz bound at once
            bad, near, fig = certify(T, np.array([7]), SurfaceIndex(V, F), bound, cuts)
            proven = len(bad) == 0 and fig["unproven"] == 0
            if true_max > bound * (1 + 1e-9):
                assert not proven, (depth, bound, true_max)
            if proven:
                assert true_max <= bound, (depth, bound, true_max)
                seen["proven"] += 1
            if len(bad):
                assert set(bad.tolist()) == {7} and ((0 <= near) & (near < len(F))).all()
                seen["failed"] += 1
    assert seen["failed"] >= 4 and seen["proven"] >= 4  # both outcomes met
    V, F = pit(0.3)
    bad, _, fig = certify(V[F], np.arange(len(F)), SurfaceIndex(V, F), 1e-6, 3)
    assert len(bad) == 0 and fig["unproven"] == 0 and fig["triangles_tried"] == len(F)
