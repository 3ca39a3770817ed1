"""lod's measure (:class:`meshprep.core.certified.CertifiedDistance`): walks that bound a
point's distance from above, a grid that answers exactly beyond the bound, certificates that
prove whole triangles — each against brute force; and the violations it must not miss,
planted in a scan and enforced by lod."""

import numpy as np
import pytest
from test_distance import brute_distance, bumpy
from test_lod import BOX, WINDOW, one_sided_distance

from meshprep.core.certified import NEAR, CertifiedDistance
from meshprep.core.normals import vertex_normals
from meshprep.lod.bands import simplify_piece
from meshprep.lod.model import lod


def simplified(V, F, error, rng=None):
    """meshoptimizer's output of (V, F) at ``error`` [m], border locked, not enforced."""
    A = np.full((len(V), 3), 0.5, np.float32)
    attrs = np.hstack([A, vertex_normals(V, F)]).astype(np.float32)
    w = np.array([error / 0.05] * 3 + [error / 0.25] * 3, np.float32)
    return simplify_piece(F, (V - V.mean(axis=0)).astype(np.float32), attrs, w, error, np.zeros(len(V), bool))


def grid_points(T, k):
    """The points of triangle ``T`` (3, 3) on its barycentric grid of ``k`` steps an edge."""
    i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    keep = i + j <= k
    u, v = i[keep][:, None] / k, j[keep][:, None] / k
    return T[0] + u * (T[1] - T[0]) + v * (T[2] - T[0])


def on_faces(V, F, n, rng):
    """``n`` random points on each of faces ``F`` (k, n, 3)."""
    w = rng.dirichlet(np.ones(3), (len(F), n))
    return np.einsum("knj,kjd->knd", w, V[F])


@pytest.fixture
def scene(rng):
    return sheet_and_patch(rng)


def sheet_and_patch(rng):
    """A bumpy sheet simplified at 3 x its bumps, and beside it a patch the output drops
    whole (none of its vertices kept: no walk reaches it), half of it within the bound of the
    sheet and half beyond."""
    bound = 0.01
    V, F = bumpy(24, 0.004, rng)
    G = simplified(V, F, 3 * 0.004)
    s = np.linspace(0.3, 0.7, 6)
    X, Y = np.meshgrid(s, s, indexing="ij")
    lift = np.where(X < 0.5, 0.5 * bound, 3.0 * bound)  # within / beyond the bound over the sheet
    P = np.stack([X, Y, lift], -1).reshape(-1, 3)
    idx = len(V) + np.arange(36).reshape(6, 6)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    FP = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return np.vstack([V, P]), np.vstack([F, FP]), G, bound


def test_each_input_vertex_gets_an_upper_bound_exact_beyond_the_bound(scene):
    V, F, G, bound = scene
    m = CertifiedDistance(V, F, bound)
    r = m.measure(G)
    truth = brute_distance(V, V, G)
    used = np.unique(F)
    d = m.vertex_distance[used]
    assert (d >= truth[used] - 1e-12).all()  # never below the truth (a face's distance)
    # beyond the bound exactly where the truth is: the walks' misses are the grid's to catch
    assert np.array_equal(d > bound, truth[used] > bound)
    assert 0 < (truth > bound).sum() < len(V) - len(np.unique(G))
    assert r.violations >= (truth[used] > bound).sum()
    assert set(np.flatnonzero(truth > bound).tolist()) <= set(r.lock.tolist())
    assert m.proof["grid_queries"] > 0  # the dropped patch is found through the grid only
    # the patch's vertices within the bound are measured to the sheet under them
    patch = np.arange(len(V) - 36, len(V))
    inside = patch[truth[patch] <= bound]
    assert len(inside) and (m.vertex_distance[inside] <= bound).all()


def test_what_is_proven_holds_at_every_point_and_what_is_beyond_is(scene, rng):
    """Every input face proven (status 0) lies within the bound at 40 random points of it, by
    brute force; every output face proven, likewise back to the input; an input face called
    beyond has points beyond (meshoptimizer's error is no bound: there are some), an output
    face points beyond or within :data:`NEAR` of it (left unproven there, it counts as beyond);
    and a second measurement of the same output measures again only what was not sampled."""
    V, F, G, bound = scene
    sheet = F[:-50]  # the sheet alone
    m = CertifiedDistance(V, sheet, bound)
    r = m.measure(G)
    first = m.proof["input_faces_to_prove"]
    proven_in = sheet[m.input_status == 0]
    proven_out = G[m.output_status == 0]
    assert len(proven_in) > 100 and len(proven_out) > 10
    far_in = brute_distance(on_faces(V, proven_in, 40, rng).reshape(-1, 3), V, G)
    far_out = brute_distance(on_faces(V, proven_out, 40, rng).reshape(-1, 3), V, sheet)
    assert far_in.max() <= bound and far_out.max() <= bound
    beyond_in, beyond_out = sheet[m.input_status == 1], G[m.output_status == 1]
    assert r.violations > 0 and len(beyond_in) + len(beyond_out) > 0
    # the points measured are the corners, midpoints and centroids of its quarters, ... of its
    # quarters: on the barycentric grid of step 1/96 down to five cuts
    for f in beyond_in:  # an input face called beyond has a point beyond
        assert brute_distance(grid_points(V[f], 96), V, G).max() > bound
    for f in beyond_out:  # an output face, a point beyond or one too near the bound to leave unproven
        assert brute_distance(grid_points(V[f], 96), V, sheet).max() > NEAR * bound
    assert r.in_to_out > bound or r.out_to_in > bound
    again = m.measure(G)
    assert again.violations == r.violations
    # measured again: at most the faces not sampled (beyond, partly unproven, proven by cuts),
    # far fewer than the first time
    assert m.proof["input_faces_to_prove"] <= (m.input_status != 3).sum()
    assert m.proof["input_faces_to_prove"] < 0.5 * first
    assert m.proof["output_faces_to_prove"] == len(beyond_out)


def planted(rng, height=0.3, half=0.01):
    """A flat wall 300 m from the room (one band, a bound of about 58 mm) with a thin spike and
    a thin pit: a vertex ``height`` out, and another as far in, each on a footprint 2 ×
    ``half`` wide (grid lines added ``half`` either side of it; the wall's own spacing is
    0.5 m). Their faces have almost no area for meshoptimizer's area-weighted error to weigh:
    it lets both go, 0.3 m out (the test checks). Returns (mesh, the tips' vertices)."""
    from meshprep.core.mesh import Mesh

    tips = ((2.25, 20.25, height), (12.25, 8.25, -height))
    ys = np.r_[np.linspace(-18, 22, 81), [y + o for y, _, _ in tips for o in (-half, 0.0, half)]]
    zs = np.r_[np.linspace(0, 40, 81), [z + o for _, z, _ in tips for o in (-half, 0.0, half)]]
    Y, Z = np.meshgrid(np.sort(ys), np.sort(zs), indexing="ij")
    X = 300.0 + rng.normal(0, 0.0005, Y.shape)
    at = []
    for y, z, h in tips:
        here = np.isclose(Y, y) & np.isclose(Z, z)
        X[here] += h
        at.append(int(np.flatnonzero(here.reshape(-1))[0]))
    idx = np.arange(Y.size).reshape(Y.shape)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    V = np.stack([X, Y, Z], -1).reshape(-1, 3)
    return Mesh(V, F, np.full((len(V), 3), 0.5, np.float32)), np.array(at)


def test_a_thin_spike_and_pit_the_simplifier_lets_go_are_kept_within_the_bound(rng):
    wall, tips = planted(rng)
    out, _, vert_map, rep = lod(wall, BOX, [WINDOW])
    raw, _, raw_map, raw_rep = lod(wall, BOX, [WINDOW], enforce=False)
    bound = rep["bands"][-1]["target_error_m"]
    assert out.n_faces < 0.1 * wall.n_faces  # still reduced, about as much as the raw pass
    assert out.n_faces < 1.2 * raw.n_faces
    assert (raw_map[tips] < 0).all()  # the raw pass lets both go ...
    assert one_sided_distance(wall.vertices, wall.faces, raw.vertices, raw.faces) > 4 * bound  # ... 0.3 m off
    assert (vert_map[tips] >= 0).all()  # enforced: both tips kept
    for a, b in ((wall, out), (out, wall)):
        assert one_sided_distance(a.vertices, a.faces, b.vertices, b.faces) <= bound
    assert rep["bands"][-1]["locked_vertices"] > 0


def test_an_incremental_measurement_misses_nothing_a_fresh_one_finds(rng):
    """Measured after other outputs — the input itself (every face kept), meshoptimizer's
    output, that output with a hole cut in it, the output again — a measure must find what a
    fresh one finds: the same input vertices beyond the bound, every input face with a sample
    (corner, edge midpoint, centroid) beyond it called beyond or left unproven, and every face
    it calls proven within the bound at 40 random points (brute force). A face kept by one
    output and dropped by the next, or proven by cuts against faces the next drops, must be
    measured again."""
    V, F = bumpy(24, 0.004, rng)
    bound = 0.01
    G = simplified(V, F, 3 * 0.004)
    centre = V[F[27]].mean(axis=0)
    hole = G[np.linalg.norm(V[G].mean(axis=1) - centre, axis=1) > 0.12]
    m = CertifiedDistance(V, F, bound)
    for out in (F, G, hole, G, F, hole):
        r = m.measure(out)
        fresh = CertifiedDistance(V, F, bound)
        f = fresh.measure(out)
        truth = brute_distance(V, V, out)
        used = np.unique(F)
        assert np.array_equal(m.vertex_distance[used] > bound, truth[used] > bound)
        assert np.array_equal(m.vertex_distance[used] > bound, fresh.vertex_distance[used] > bound)
        T = V[F]
        samples = np.concatenate([T, 0.5 * (T + np.roll(T, 1, axis=1)), T.mean(axis=1)[:, None]], axis=1)
        far = brute_distance(samples.reshape(-1, 3), V, out).reshape(len(F), -1).max(axis=1)
        assert (m.input_status[far > bound] != 0).all() and (m.input_status[far > bound] != 3).all()
        proven = F[m.input_status == 0]
        if len(proven):
            assert brute_distance(on_faces(V, proven, 40, rng).reshape(-1, 3), V, out).max() <= bound
        assert (r.violations > 0) == (f.violations > 0)


def test_a_face_proven_by_cuts_is_measured_again_when_the_output_changes_around_it():
    """An input face proven only by cutting it (its pieces against faces its samples did not
    find) stays proven only while those faces are kept: the output faces near it are dropped
    but for those its samples were measured to (the measure's witnesses), and it is measured
    again — beyond the bound there by brute force, it must not stay proven."""
    rng = np.random.default_rng(3)
    V, F = bumpy(24, 0.004, rng)
    bound = 0.01
    G = simplified(V, F, 3 * 0.004)
    m = CertifiedDistance(V, F, bound)
    m.measure(G)
    witnesses = m._wit[27][m._wit[27] >= 0]
    T = V[F[27]]
    keep = np.linalg.norm(V[G].mean(axis=1) - T.mean(axis=0), axis=1) > 0.12
    keep[witnesses] = True
    changed = G[keep]
    m.measure(changed)
    true_max = brute_distance(grid_points(T, 48), V, changed).max()
    assert true_max > bound  # the case: beyond, though every witness is kept
    assert m.input_status[27] != 0 and m.input_status[27] != 3
