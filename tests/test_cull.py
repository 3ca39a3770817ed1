"""cull: exact passes, visibility sampling, validation — against scenes whose answer is known."""

import json

import numpy as np
import pytest
from conftest import shared

from meshprep.core.mesh import Mesh, concatenate
from meshprep.core.room import RoomBox, Window
from meshprep.cull import PASSES, cull
from meshprep.cull import kernels as rk
from meshprep.cull.adjacency import face_neighbours, ring
from meshprep.cull.caster import VisibilityCaster, window_in_frame
from meshprep.cull.exact import backfacing, scale_epsilon
from meshprep.cull.validation import validate

BACKFACE, SHAFT, OCCLUDED = range(3)


def grid(origin, u, v, nu, nv):
    """A rectangle origin + s u + t v cut into nu x nv cells (two triangles each), its
    normal along u x v."""
    origin, u, v = (np.asarray(x, float) for x in (origin, u, v))
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    V = origin + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return Mesh(V, F)


def cube_walls(lo, hi, n):
    """The six outward-facing sides of the box lo..hi, each n x n cells; returns the mesh and
    the side (0 -x, 1 +x, 2 -y, 3 +y, 4 -z, 5 +z) of every face."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dx, dy, dz = np.diag(hi - lo)
    sides = [grid(lo, dz, dy, n, n), grid(lo + dx, dy, dz, n, n),  # -x, +x
             grid(lo, dx, dz, n, n), grid(lo + dy, dz, dx, n, n),  # -y, +y
             grid(lo, dy, dx, n, n), grid(lo + dz, dx, dy, n, n)]  # -z, +z
    side = np.concatenate([np.full(m.n_faces, k) for k, m in enumerate(sides)])
    return concatenate(sides), side


def tri_overlaps_rect(tri2d, lo, hi):
    """Whether a 2-D triangle and an axis-aligned rectangle overlap with positive area
    (separating axis test, strict)."""
    rect = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    axes = [np.array([1.0, 0.0]), np.array([0.0, 1.0])]
    for k in range(3):
        e = tri2d[(k + 1) % 3] - tri2d[k]
        axes.append(np.array([-e[1], e[0]]))
    for a in axes:
        p, q = tri2d @ a, rect @ a
        if p.max() <= q.min() + 1e-12 or q.max() <= p.min() + 1e-12:
            return False
    return True


# the room of the analytic scenes: 1 x 0.5 x 0.5 m, 1 m behind a window in the plane x = 0
BOX = RoomBox(np.array([-2.0, -0.25, 0.75]), np.array([-1.0, 0.25, 1.25]))


def small_window(pixels=(160, 160)):
    # seen from inside (looking +x) right is -y; u x v points back into the room (-x)
    return Window(np.array([0.0, 0.1, 0.9]), np.array([0.0, -0.2, 0.0]), np.array([0.0, 0.0, 0.2]), pixels, "front")


def test_closed_box_seen_through_a_window_matches_the_exact_answer():
    walls, side = cube_walls([5, -4, -3], [9, 4, 5], 16)
    res = cull(walls, BOX, [small_window()], random_rays=400_000, ring=0, seed=3)
    # every side but the one facing the room is back-facing from all of the box: exact pass
    assert (res.removed_by[side != 0] == BACKFACE).all()
    # on the front wall (x = 5) the room sees exactly |y| <= 1.85, -0.85 <= z <= 2.85: the
    # window's edges projected from the opposite, nearest box corners (x = -1)
    front = np.flatnonzero(side == 0)
    tri = walls.triangles()[front][:, :, 1:]
    expected = np.array([tri_overlaps_rect(t, (-1.85, -0.85), (1.85, 2.85)) for t in tri])
    assert 100 < expected.sum() < len(front)
    assert np.array_equal(res.kept[front], expected)
    # the shaft is exact here: it removes the rest of the front wall, sampling removes nothing
    assert (res.removed_by[front[~expected]] == SHAFT).all()
    assert not (res.removed_by == OCCLUDED).any()
    rep = res.report
    assert [p["pass"] for p in rep["passes"]] == list(PASSES)
    assert rep["passes"][0]["removed"] == int((side != 0).sum())
    assert rep["output_triangles"] == int(expected.sum())


def test_safety_ring_adds_only_adjacent_faces_and_is_counted():
    walls, side = cube_walls([5, -4, -3], [9, 4, 5], 16)
    res0 = cull(walls, BOX, [small_window()], random_rays=200_000, ring=0, seed=1)
    res1 = cull(walls, BOX, [small_window()], random_rays=200_000, ring=1, seed=1)
    assert (res1.kept >= res0.kept).all()
    added = res1.kept & ~res0.kept
    assert res1.report["ring"]["added"] == int(added.sum())
    # ring faces share a vertex with a face seen, and never come from an exact pass's removals
    seen_vertices = set(walls.faces[res0.kept].ravel())
    assert all(set(f) & seen_vertices for f in walls.faces[added])
    assert not added[side != 0].any()


def slit_scene(gap=0.02):
    """A wall 4 m beyond the window with a vertical slit ``gap`` wide at y = 0, a back wall,
    and a 2 x 20 cm target patch between them that only the +y corner of the room sees
    (through the slit)."""
    n = -1.0  # every part faces the room (-x)
    left = grid([3, -5, -5], [0, 5 - gap / 2, 0], [0, 0, 11], 10, 22)
    right = grid([3, gap / 2, -5], [0, 5 - gap / 2, 0], [0, 0, 11], 10, 22)
    back = grid([7, -6, -6], [0, 12, 0], [0, 0, 13], 24, 26)
    target = grid([6, -0.19, 0.9], [0, 0.02, 0], [0, 0, 0.2], 1, 1)
    parts = [left, right, back, target]
    for m in parts:  # grid normals point along u x v = +x: flip them to face the room
        if n < 0:
            m.faces = m.faces[:, ::-1].copy()
    mesh = concatenate(parts)
    is_target = np.zeros(mesh.n_faces, bool)
    is_target[-target.n_faces:] = True
    window = Window(np.array([0.0, 0.5, 0.5]), np.array([0.0, -1.0, 0.0]), np.array([0.0, 0.0, 1.0]),
                    (256, 256), "front")
    return mesh, is_target, window


def test_slit_scene_target_is_seen_only_from_one_corner():
    mesh, is_target, window = slit_scene()
    caster = VisibilityCaster(mesh.vertices, mesh.faces, mesh.n_faces, 20.0)
    try:
        eyes = {"+y corner": np.array([-1.0, 0.25, 0.75]), "centre": BOX.center,
                "-y corner": np.array([-1.0, -0.25, 0.75])}
        frame = window_in_frame(window, np.zeros(3))
        res = validate(caster, [~is_target], [frame], np.array(list(eyes.values())), stride=1)
    finally:
        caster.close()
    # the target's pixels are "missing" when it is removed: only the +y corner sees any
    assert res["missing"][0][0] > 0 and res["missing"][0][1] == 0 and res["missing"][0][2] == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_face_seen_only_through_a_thin_gap_from_one_corner_is_kept(seed):
    mesh, is_target, window = slit_scene()
    res = cull(mesh, BOX, [window], random_rays=200_000, ring=0, seed=seed)
    assert res.kept[is_target].any()  # found by sampling (the ring is off)
    assert res.kept[is_target].all() or res.hits[is_target].sum() > 0


def test_face_in_the_window_plane():
    window = small_window()
    # a quad in the window's own plane, exactly covering it, facing the room; and one facing away
    facing = grid(window.origin, window.u, window.v, 2, 2)  # normal u x v: into the room
    away = grid(window.origin, window.u, window.v, 2, 2)
    away.faces = away.faces[:, ::-1].copy()
    res = cull(facing, BOX, [window], random_rays=20_000, ring=0)
    assert res.kept.all()
    res = cull(away, BOX, [window], random_rays=20_000, ring=0)
    assert not res.kept.any() and (res.removed_by == BACKFACE).all()


def test_eyes_exactly_at_box_corners_see_nothing_removed():
    walls, _ = cube_walls([5, -4, -3], [9, 4, 5], 16)
    window = small_window()
    res = cull(walls, BOX, [window], random_rays=100_000, ring=0, seed=5)
    caster = VisibilityCaster(walls.vertices, walls.faces, walls.n_faces, 20.0)
    try:
        v = validate(caster, [res.kept], [window_in_frame(window, np.zeros(3))], BOX.corners(), stride=1)
    finally:
        caster.close()
    assert len(v["missing"][0]) == 8 and v["covered"].min() > 0
    assert v["missing"][0].max() == 0


def test_backfacing_keeps_planes_through_a_corner():
    box = RoomBox(np.zeros(3), np.ones(3))
    # a face whose plane passes exactly through corner (1, 1, 1), facing away from the box
    V = np.array([[2.0, 1.0, 1.0], [1.0, 2.0, 1.0], [1.0, 1.0, 2.0]])
    n = np.ones(3) / np.sqrt(3)
    V = V - ((V[0] - np.ones(3)) @ n) * n  # move the plane through (1, 1, 1)
    F = np.array([[0, 1, 2]])
    eps = scale_epsilon(box, V)
    assert not backfacing(V, F, box, eps)[0]  # seen edge-on from the corner: kept
    assert backfacing(V + 0.01 * n, F, box, eps)[0]  # 1 cm further out: behind every corner
    assert not backfacing(V + 0.01 * n, F[:, ::-1], box, eps)[0]  # facing the box


def test_pixel_rays_aim_at_the_pixel_centres_in_their_order():
    w = Window(np.array([0.0, 0.1, 0.9]), np.array([0.0, -0.2, 0.0]), np.array([0.0, 0.0, 0.2]), (37, 23), "odd")
    eye = np.array([-1.3, 0.05, 1.1])
    for stride in (1, 3):
        centres = w.pixel_centers(stride).reshape(-1, 3)
        n = len(centres)
        R = np.full((n, rk.ROW), np.nan, np.float32)
        start = n // 3  # a task that starts inside the grid, as the corner phase's do
        rk.pixel_rays(rk.window_table([w]), 0, 37, 23, stride, start, n - start, eye, 1e-6, R.reshape(-1))
        O, D = R[:, 0:3], R[:, 4:7]
        assert not np.isnan(R[:n - start]).any() and np.isnan(R[n - start:]).all()  # just the rays asked for
        aim = centres[start:] - eye
        aim /= np.linalg.norm(aim, axis=1, keepdims=True)
        assert np.abs(D[:n - start] - aim).max() < 1e-6
        assert np.abs(O[:n - start] + 1e-6 * D[:n - start] - centres[start:]).max() < 1e-6


@pytest.mark.parametrize("n", [1000, 64 * 64 * 64])  # plain uniform, and a full stratified batch
def test_random_window_rays_pass_the_window_from_eyes_in_the_box(n):
    w = small_window()
    W = rk.window_table([w])
    lo, size = np.asarray(BOX.min), np.asarray(BOX.size)
    eps = 1e-6

    def build(first, count, out):
        return rk.random_window_rays(7, first, count, n, lo, size, W, 0, eps, 1e-9, out.reshape(-1))

    R = np.empty((n, rk.ROW), np.float32)
    m = build(0, n, R)
    assert m == n  # the box lies wholly on the room side of the window
    O, L, D = R[:, 0:3], R[:, 3], R[:, 4:7]
    assert (R[:, 7] == 1).all()
    assert np.allclose(np.linalg.norm(D, axis=1), 1.0, atol=1e-6)
    eyes = O + (eps - L.astype(np.float64))[:, None] * D  # as the sampler derives them
    assert (eyes >= BOX.min - 1e-5).all() and (eyes <= BOX.max + 1e-5).all()
    q = O + eps * D.astype(np.float64) - w.origin  # the window point of each ray
    a, b = q @ w.u / (w.u @ w.u), q @ w.v / (w.v @ w.v)
    assert (a > -1e-5).all() and (a < 1 + 1e-5).all() and (b > -1e-5).all() and (b < 1 + 1e-5).all()
    assert np.abs(q @ w.normal).max() < 1e-5
    # uniform over the window: each quarter gets its share
    counts = np.histogram2d(a, b, bins=2, range=[[0, 1], [0, 1]])[0].ravel()
    assert np.abs(counts / n - 0.25).max() < 0.05
    if n == 64 ** 3:
        # a full batch goes a window row at a time: the 64 rays of a row share one eye, in
        # the row's box cell, and cross the window one column cell apart on one line
        rows = eyes.reshape(-1, 64, 3)
        assert np.abs(rows - rows[:, :1]).max() < 1e-4
        cell = np.arange(len(rows)) // 64
        sub = np.stack([cell & 3, (cell >> 2) & 3, (cell >> 4) & 3], axis=1)
        lo_c = BOX.min + sub * (np.asarray(BOX.size) / 4)
        assert (rows[:, 0] >= lo_c - 1e-5).all() and (rows[:, 0] <= lo_c + np.asarray(BOX.size) / 4 + 1e-5).all()
        a_r, b_r = a.reshape(-1, 64), b.reshape(-1, 64)
        assert np.abs(np.diff(a_r, axis=1) - 1 / 64).max() < 1e-5 and np.ptp(b_r, axis=1).max() < 1e-5
        phase = a_r * 64 - np.arange(64)  # column c's point lies in column cell c
        strip = b_r[:, 0] * 64 - np.arange(len(rows)) % 64  # row r's line in row strip r
        assert (phase > -1e-3).all() and (phase < 1 + 1e-3).all() and (strip > -1e-3).all() and (strip < 1 + 1e-3).all()
    again = np.empty_like(R)
    build(0, n, again)
    assert np.array_equal(R, again)
    # built in pieces (as the sampler casts the phase's last batches), the batch is the same
    pieces = np.empty_like(R)
    k, step = 0, n // 3 + 1
    for s in range(0, n, step):
        k += build(s, min(step, n - s), pieces[k:])
    assert k == m and np.array_equal(R, pieces)


def test_random_window_rays_drop_eyes_behind_the_window_plane():
    w = small_window()
    W = rk.window_table([w])
    n = 4000
    # a box that straddles the window's plane: the eyes beyond it see nothing through it
    lo = np.asarray(BOX.min, np.float64).copy()
    hi = np.asarray(BOX.max, np.float64).copy()
    axis = int(np.argmax(np.abs(w.normal)))
    lo[axis], hi[axis] = w.origin[axis] - 1.0, w.origin[axis] + 1.0
    R = np.empty((n, rk.ROW), np.float32)
    m = rk.random_window_rays(3, 0, n, n, lo, hi - lo, W, 0, 1e-6, 1e-9, R.reshape(-1))
    assert 0.4 * n < m < 0.6 * n  # about half the box lies behind the plane
    O, L, D = R[:m, 0:3], R[:m, 3], R[:m, 4:7]
    eyes = O + (1e-6 - L.astype(np.float64))[:, None] * D
    assert ((eyes - w.origin) @ w.normal > 0).all()  # every eye kept lies on the room side
    assert (R[:m, 7] == 1).all()
    # each ray is kept or dropped on its own: built in pieces, the kept rays are the same, in order
    pieces = np.empty_like(R)
    k = 0
    for s in range(0, n, 999):
        k += rk.random_window_rays(3, s, min(999, n - s), n, lo, hi - lo, W, 0, 1e-6, 1e-9, pieces[k:].reshape(-1))
    assert k == m and np.array_equal(pieces[:m], R[:m])


def test_neighbours_and_ring_on_a_grid():
    m = grid([0, 0, 0], [1, 0, 0], [0, 1, 0], 3, 3)
    nb = face_neighbours(m.faces)
    # 18 faces, 54 half-edges: 12 on the boundary, 42 paired across 21 interior edges
    assert (nb < 0).sum() == 12 and (nb >= 0).sum() == 42
    for f in range(m.n_faces):
        for k, g in enumerate(nb[f]):
            if g >= 0:
                a, b = m.faces[f, k], m.faces[f, (k + 1) % 3]
                assert {a, b} <= set(m.faces[g]) and f in nb[g]
    seed = np.zeros(m.n_faces, bool)
    seed[0] = True
    one = ring(m.faces, seed, 1)
    assert one[0] and one.sum() > 1
    assert all(set(m.faces[f]) & set(m.faces[0]) for f in np.flatnonzero(one))
    assert ring(m.faces, seed, 10).all()


def test_same_seed_same_result_and_offset_by_a_million_metres(small_scene):
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.artefacts import load_scene_meshes

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    chunks, ground, _ = load_scene_meshes(scene)
    mesh = concatenate([chunks, ground])
    kw = dict(random_rays=1_000_000, seed=7)
    a = cull(mesh, scene.room, scene.windows, **kw)
    b = cull(mesh, scene.room, scene.windows, **kw)
    assert np.array_equal(a.kept, b.kept) and np.array_equal(a.hits, b.hits)
    # the time inside Embree is part of the workers' time, and most of it
    s = a.report["sampling"]
    assert 0 < s["embree_thread_seconds"] <= s["threads"] * s["seconds"] + 1e-3
    assert 0.2 < s["embree_share"] <= 1.0, s["embree_share"]
    assert a.report["sampling"]["phases"] == [dict(p, seconds=q["seconds"]) for p, q in
                                               zip(b.report["sampling"]["phases"], a.report["sampling"]["phases"])]
    # a georeferenced copy: the same faces survive (the caster works in the room's frame)
    off = np.array([1e6, 1e6, 0.0])
    moved = Mesh(mesh.vertices + off, mesh.faces)
    box = RoomBox(scene.room.min + off, scene.room.max + off)
    windows = [Window(w.origin + off, w.u, w.v, w.pixels, w.name) for w in scene.windows]
    c = cull(moved, box, windows, **kw)
    differ = int((a.kept != c.kept).sum())
    assert differ <= 1e-4 * mesh.n_faces, differ
    # and most of the model is gone
    assert a.report["removed_fraction"] > 0.5


def _raw_scene(V, F):
    """The test's own Embree scene (robust traversal, as documented), of faces F."""
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh

    scene = rtcore_scene.EmbreeScene(robust=True)
    TriangleMesh(scene, np.ascontiguousarray(V, np.float32), np.ascontiguousarray(F, np.int32))
    return scene


def _eye_window_rays(box, windows, n_eyes, per_window, rng):
    """Rays from random eyes in ``box`` through random points of each window: (O, D) float64."""
    O, D = [], []
    for eye in box.sample(n_eyes, rng=rng):
        for w in windows:
            q = w.points(per_window, rng=rng)
            d = q - eye
            O.append(np.broadcast_to(eye, d.shape))
            D.append(d / np.linalg.norm(d, axis=1, keepdims=True))
    return np.concatenate(O), np.concatenate(D)


def _first_front_hits(scene, O, D, normals, rounds=16):
    """(n,) int64: the face each ray meets first from the front (-1: none), going on
    through faces met from behind, as a single-sided renderer draws; the test's own loop."""
    O = np.asarray(O, np.float64).copy()
    D32 = np.ascontiguousarray(D, np.float32)
    out = np.full(len(O), -1, np.int64)
    live = np.arange(len(O))
    for _ in range(rounds):
        res = scene.run(np.ascontiguousarray(O[live], np.float32), D32[live], query="INTERSECT", output=1)
        prim, tfar = res["primID"].astype(np.int64), res["tfar"].astype(np.float64)
        hit = prim >= 0
        behind = np.zeros(len(live), bool)
        behind[hit] = np.einsum("ij,ij->i", D[live[hit]], normals[prim[hit]]) > 0
        front = hit & ~behind
        out[live[front]] = prim[front]
        step = tfar[behind] * (1 + 1e-5) + 1e-5
        O[live[behind]] += step[:, None] * D[live[behind]]
        live = live[behind]
        if not len(live):
            break
    return out


def test_the_exact_passes_remove_only_faces_no_eye_can_see(small_scene):
    """The back-face and shaft passes, checked by computations of the test's own: every
    face the back-face pass removed has the 8 box corners behind its plane, and rays from
    random eyes through the windows meet it from behind only; no such ray meets a face the
    shaft pass removed at all."""
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.artefacts import load_scene_meshes

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    chunks, ground, _ = load_scene_meshes(scene)
    mesh = concatenate([chunks, ground])
    res = cull(mesh, scene.room, scene.windows, random_rays=2_000_000, seed=2, ring=0)
    back, shaft_out = res.removed_by == BACKFACE, res.removed_by == SHAFT
    assert back.sum() > 10_000 and shaft_out.sum() > 1_000
    # the plane test, in float64 here: signed distances of the 8 corners to each face's plane
    shift = scene.room.center
    V = mesh.vertices - shift
    tri = V[mesh.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    side = (scene.room.corners() - shift)[None] - tri[:, :1]  # (n_faces, 8, 3)
    dist = np.einsum("fkj,fj->fk", side, n)
    assert (dist[back] < 0).all()  # every corner behind every removed face
    assert not back[(dist > 1e-3).any(axis=1)].any()  # a face some corner sees from 1 mm in front stays
    # rays from random eyes through random window points: the test's own scenes of the removed faces
    rng = np.random.default_rng(11)
    O, D = _eye_window_rays(scene.room, scene.windows, 400, 2000, rng)
    O = O - shift
    only_back = _raw_scene(V, mesh.faces[back])
    r = only_back.run(O.astype(np.float32), D.astype(np.float32), query="INTERSECT", output=1)
    prim = r["primID"]
    assert (prim >= 0).sum() > 1000  # the rays do reach back faces...
    nb = n[back]
    assert (np.einsum("ij,ij->i", D[prim >= 0], nb[prim[prim >= 0]]) > 0).all()  # ...from behind only
    only_shaft = _raw_scene(V, mesh.faces[shaft_out])
    assert (only_shaft.run(O.astype(np.float32), D.astype(np.float32)) == -1).all()


def test_small_scene_cull_meets_its_error_targets(small_scene):
    """mean <= 1 and max <= 50 missing pixels a view (docs/design.md's measure), with the
    validation's counts recomputed for some views by the test's own single-sided render."""
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.artefacts import load_scene_meshes

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    chunks, ground, _ = load_scene_meshes(scene)
    mesh = concatenate([chunks, ground])
    res = cull(mesh, scene.room, scene.windows, random_rays=4_000_000, seed=2, validate=12,
               pixel_stride=4)
    v = res.report["validation"]
    assert v["views"] == 24 and v["mean_model_px"] > 1e5
    assert v["mean_missing_px"] <= 1.0 and v["max_missing_px"] <= 50, v
    # the same measure, by the test's own render: first front hit per pixel centre (stride 4)
    # from the validation's eyes; a pixel is missing where that face was removed
    from meshprep.cull.validation import validation_eyes

    shift = scene.room.center
    V = mesh.vertices - shift
    tri = V[mesh.faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    raw = _raw_scene(V, mesh.faces)
    box_l = RoomBox(scene.room.min - shift, scene.room.max - shift)
    eyes = validation_eyes(box_l, 12, 2)
    ours, covered = [], []
    for eye in eyes[:4]:
        for w in scene.windows:
            centres = w.pixel_centers(4).reshape(-1, 3) - shift
            d = centres - eye
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            hit = _first_front_hits(raw, np.broadcast_to(eye, d.shape), d, normals)
            ours.append(16 * int((~res.kept[hit[hit >= 0]]).sum()))
            covered.append(16 * int((hit >= 0).sum()))
    # the validation's views go eye by eye, each through every window
    assert np.abs(np.array(covered) - res.validation["covered"][:8]).max() <= 1e-3 * max(covered)
    assert np.abs(np.array(ours) - res.validation["missing"][0][:8]).max() <= 16 * 2, ours


def test_zurich_buildings_from_a_room_in_a_street():
    from meshprep.formats.meshio import load_mesh

    city = load_mesh(shared("meshes", "zurich_subset_lod2.json"))
    centre = np.array([2682080.25, 1246050.66, 434.0])  # an open spot among sheds and houses
    box = RoomBox(centre - [0.5, 0.5, 0.3], centre + [0.5, 0.5, 0.3])
    # a window on the box's west side, looking west (-x) along the street
    window = Window(centre + [-0.6, -0.6, -0.4], np.array([0.0, 1.2, 0.0]), np.array([0.0, 0.0, 0.8]),
                    (192, 128), "west")
    # CityJSON surfaces here are not consistently oriented: two-sided
    res = cull(city, box, [window], double_sided=True, random_rays=400_000, seed=0, validate=16)
    rep = res.report
    assert rep["passes"][0]["removed"] == 0  # no back-face pass when double-sided
    assert rep["removed_fraction"] > 0.8 and rep["output_triangles"] > 10
    v = rep["validation"]
    assert v["views"] == 16 and v["mean_model_px"] > 1000
    assert v["mean_missing_share"] < 1e-3
    # faces removed by the shaft are never seen
    caster = VisibilityCaster(city.vertices - box.center, city.faces, city.n_faces, 1e4, double_sided=True)
    try:
        eyes = box.sample(16, rng=3) - box.center
        check = validate(caster, [res.removed_by != SHAFT], [window_in_frame(window, box.center)], eyes)
    finally:
        caster.close()
    assert check["missing"][0].max() == 0


def test_cull_command(small_scene, tmp_path):
    from meshprep.cli import main
    from meshprep.formats.meshio import load_mesh

    folder, _ = small_scene
    scene = folder / "scene.toml"
    chunk = min((folder / "temple").glob("*.ply"))
    out, report, picture = tmp_path / "c.ply", tmp_path / "c.json", tmp_path / "c.png"
    rc = main(["cull", str(chunk), "--scene", str(scene), "-o", str(out), "--occluders", str(folder / "ground.ply"),
               "--rays", "300000", "--validate", "3", "--pixel-stride", "8", "--picture", str(picture),
               "--report", str(report)])
    assert rc == 0
    rep = json.loads(report.read_text())
    kept = load_mesh(out)
    assert kept.n_faces == rep["output_triangles"] < rep["input_triangles"]
    assert rep["validation"]["views"] == 6 and picture.stat().st_size > 10_000
    for key in ("stage", "input_triangles", "output_triangles", "seconds"):
        assert key in rep
    # bad input: one line, exit 2, nothing written
    bad = tmp_path / "bad.ply"
    assert main(["cull", str(tmp_path / "missing.ply"), "--scene", str(scene), "-o", str(bad)]) == 2
    assert main(["cull", str(chunk), "--scene", str(scene), "-o", str(tmp_path / "x.stl")]) == 2
    assert main(["cull", str(chunk), "--scene", str(scene), "-o", str(bad), "--ring", "-1"]) == 2
    assert not bad.exists()
