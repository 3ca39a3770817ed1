import json

import numpy as np
import pytest
from conftest import shared

from meshprep.core.geometry import boundary_edges
from meshprep.core.mesh import Mesh
from meshprep.core.room import RoomBox, Window
from meshprep.formats.meshio import load_mesh
from meshprep.lod.bands import (
    band_limits,
    new_boundary_edges,
    pixel_angle,
    room_distance,
)
from meshprep.lod.model import lod

BOX = RoomBox(np.array([0.0, 0.0, 0.0]), np.array([4.0, 4.0, 2.5]))
WINDOW = Window(np.array([4.0, 3.0, 0.5]), np.array([0.0, -2.0, 0.0]), np.array([0.0, 0.0, 1.5]), (1024, 768))


def grid(n, size, offset, noise=0.0, rng=None):
    s = np.linspace(0, size, n + 1)
    X, Z = np.meshgrid(s, s, indexing="ij")
    V = np.stack([np.full_like(X, offset), X - size / 2 + 2, Z], -1).reshape(-1, 3)
    if noise:
        V[:, 0] += rng.normal(0, noise, len(V))
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return Mesh(V, F, np.full((len(V), 3), 0.5, np.float32))


def rough_wall(rng):
    """A noisy wall 300 m away (12,800 faces, one band, a bound of 58 mm) with 1 % of its
    vertices pushed 0.1 m out or in: spikes of little area, which meshoptimizer's quadric
    error lets go (its raw output lies up to 1.5x the bound away), so only the measure keeps
    the bound here — a test on it fails when the measure does."""
    wall = grid(80, 40.0, 300.0, noise=0.002, rng=rng)
    spike = rng.random(wall.n_verts) < 0.01
    wall.vertices[spike, 0] += 0.1 * rng.choice([-1.0, 1.0], int(spike.sum()))
    return wall


def one_sided_distance(V_a, F_a, V_b, F_b, n=100_000, rng=None):
    """The largest distance [m] from dense samples of surface a (its vertices and ``n``
    points on its faces) to surface b: pymeshlab's sampled Hausdorff distance, another
    library and another sampling than lod's own measure (libigl's AABB at chosen points)."""
    import pymeshlab

    keep_a, Fa = np.unique(F_a, return_inverse=True)
    keep_b, Fb = np.unique(F_b, return_inverse=True)
    centre = V_a[keep_a].mean(axis=0)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V_a[keep_a] - centre, Fa.reshape(-1, 3)))
    ms.add_mesh(pymeshlab.Mesh(V_b[keep_b] - centre, Fb.reshape(-1, 3)))
    r = ms.get_hausdorff_distance(sampledmesh=0, targetmesh=1, samplevert=True, sampleface=True,
                                  samplenum=int(n))
    return float(r["max"])


def band_of(V, F, limits, box):
    """(n_faces,) band of each face by its nearest corner's distance to ``box`` (the test's own)."""
    gap = np.maximum(np.maximum(box.min - V, V - box.max), 0.0)
    d = np.linalg.norm(gap, axis=1)[F].min(axis=1)
    return np.searchsorted(limits, d, side="right") - 1


def test_room_distance_and_pixel_angle():
    p = np.array([[2, 2, 1], [10, 2, 1], [10, 10, 1], [-3, 2, 6.5]], float)
    assert np.allclose(room_distance(p, BOX), [0, 6, np.hypot(6, 6), np.hypot(3, 4)])
    theta = pixel_angle(BOX, [WINDOW])
    far = max(np.linalg.norm(c - e) for c in WINDOW.corners() for e in BOX.corners())
    assert theta == pytest.approx(min(2.0 / 1024, 1.5 / 768) / far)
    assert list(band_limits(100.0, 10.0)[:5]) == [0, 10, 20, 40, 80] and np.isinf(band_limits(100.0)[-1])


def test_tetrahedron_simplifies_to_itself():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) + [500, 2, 1]
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    out, face_src, vert_map, rep = lod(Mesh(V, F), BOX, [WINDOW])
    assert out.n_faces == 4 and np.allclose(np.sort(out.vertices, 0), np.sort(V, 0))


def test_a_rough_wall_far_away_is_reduced_within_its_bound(rng):
    wall = rough_wall(rng)
    out, face_src, vert_map, rep = lod(wall, BOX, [WINDOW])
    assert out.n_faces < 0.5 * wall.n_faces
    # the bound binds: meshoptimizer alone, at the same target, lies beyond it
    raw, _, _, raw_rep = lod(wall, BOX, [WINDOW], enforce=False)
    bound = raw_rep["bands"][-1]["target_error_m"]
    assert max(one_sided_distance(wall.vertices, wall.faces, raw.vertices, raw.faces),
               one_sided_distance(raw.vertices, raw.faces, wall.vertices, wall.faces)) > 1.2 * bound
    # each band's two-sided distance, re-measured: the input band against its output faces
    # (an output face's band is its source face's) and back
    limits = np.array([b["distance_m"][0] for b in rep["bands"]] + [np.inf])
    band_in = band_of(wall.vertices, wall.faces, limits, BOX)
    band_out = band_in[face_src]
    for k, band in enumerate(rep["bands"]):
        a, b = wall.faces[band_in == k], out.faces[band_out == k]
        there = one_sided_distance(wall.vertices, a, out.vertices, b)
        back = one_sided_distance(out.vertices, b, wall.vertices, a)
        assert max(there, back) <= band["target_error_m"], (k, there, back, band["target_error_m"])
    assert len(new_boundary_edges(wall, out)) == 0  # the wall's border is locked
    # kept vertices are input vertices, unmoved, with their albedo
    kept = vert_map >= 0
    assert np.array_equal(out.vertices[vert_map[kept]], wall.vertices[kept])
    assert np.array_equal(out.albedo[vert_map[kept]], wall.albedo[kept])
    assert face_src.min() >= 0 and face_src.max() < wall.n_faces


def test_tiles_simplify_alike_on_any_thread_count_without_cracks(rng):
    """A band cut into tiles — a few, or many (tile borders everywhere): no crack, the band's
    own border kept edge for edge, a large reduction with a few tiles and with many (the
    second pass simplifies the seams), the bound met (re-measured), and the same faces on 1
    and 2 threads. Tiles this small against a reduction this large (30x) leave the seam
    pieces small (a piece holds as many output faces as a tile's input became, its border
    locked): on the smooth wall of the rough one (no spikes) 1,744 and 924 triangles against
    426 for one tile. The spikes make the bound bind (:func:`rough_wall`)."""
    wall = rough_wall(rng)  # 12,800 faces, one band
    runs = {}
    for threads, max_faces in ((1, 600), (2, 600), (2, 2000), (2, 10**6)):
        out, _, vert_map, rep = lod(wall, BOX, [WINDOW], threads=threads, max_faces=max_faces)
        runs[threads, max_faces] = (out, vert_map, rep["bands"][-1])
    (tiled, tiled_map, band), (again, _, _), (few, few_map, band_few), (whole, _, band_whole) = (
        runs[1, 600], runs[2, 600], runs[2, 2000], runs[2, 10**6])
    assert band["tiles"] >= 20 and band_few["tiles"] >= 4 and band_whole["tiles"] == 1
    assert np.array_equal(tiled.faces, again.faces) and np.array_equal(tiled.vertices, again.vertices)
    for out, vert_map in ((tiled, tiled_map), (few, few_map)):
        assert len(new_boundary_edges(wall, out)) == 0
        keep = {tuple(sorted(e)) for e in boundary_edges(out.faces).tolist()}
        border = vert_map[boundary_edges(wall.faces)]
        assert (border >= 0).all()
        assert all(tuple(sorted(e)) in keep for e in border.tolist())  # the border, edge for edge
    assert whole.n_faces < 0.25 * wall.n_faces and few.n_faces < 0.15 * wall.n_faces, (few.n_faces, whole.n_faces)
    assert tiled.n_faces < 0.2 * wall.n_faces, tiled.n_faces
    seam = band_few["seam_pass"]
    assert seam["pieces"] >= 2 and seam["faces_out"] < 0.95 * seam["faces_in"], seam
    bound = band["target_error_m"]
    assert one_sided_distance(wall.vertices, wall.faces, tiled.vertices, tiled.faces) <= bound
    assert one_sided_distance(tiled.vertices, tiled.faces, wall.vertices, wall.faces) <= bound


def test_bands_in_worker_processes_give_the_one_process_faces(rng):
    """A wall across four bands: enforced on two threads the bands' tiles run at the same
    time in two worker processes, and give the faces and figures of one thread, band by band."""
    wall = grid(90, 80.0, 20.0, noise=0.002, rng=rng)
    wall.vertices = wall.vertices[:, [1, 0, 2]] * [1.0, 1.0, 0.3] + [0.0, 4.0, 0.0]  # from 4 to 84 m away
    (one, src1, _, rep1), (two, src2, _, rep2) = [lod(wall, BOX, [WINDOW], threads=t, max_faces=2000)
                                                  for t in (1, 2)]
    assert len([b for b in rep1["bands"] if b["target_error_m"] > 0]) >= 3  # several bands to run at once
    assert np.array_equal(one.faces, two.faces) and np.array_equal(one.vertices, two.vertices)
    assert np.array_equal(src1, src2)
    strip = [{k: v for k, v in b.items() if not k.endswith("seconds")} for b in rep1["bands"]]
    assert strip == [{k: v for k, v in b.items() if not k.endswith("seconds")} for b in rep2["bands"]]
    assert one.n_faces < 0.8 * wall.n_faces  # simplified: the comparison means something


def test_a_non_manifold_edge_cut_by_tiles_opens_no_crack(rng):
    """Three noisy pages sharing their spine (each spine edge has three faces), far from the
    room, two pages in one tile and the third in another: the spine stays closed."""
    from meshprep.core.mesh import concatenate

    pages = []
    for angle in (0.0, 2.1, 4.2):
        page = grid(40, 20.0, 0.0)  # in the plane x = 0, y from -8 (the spine) to 12
        r = page.vertices[:, 1] + 8.0  # distance from the spine
        bump = np.where(r > 0, rng.normal(0, 0.001, len(r)), 0.0)  # noise off the spine only
        page.vertices = np.stack([300.0 + r * np.cos(angle) - bump * np.sin(angle),
                                  r * np.sin(angle) + bump * np.cos(angle) - 8.0, page.vertices[:, 2]], 1)
        pages.append(page)
    # the second page turned the other way: in the tile of the first two, the spine is an inner,
    # manifold edge (two opposite half-edges) that a simplifier may collapse
    pages[1].faces = pages[1].faces[:, ::-1].copy()
    book = concatenate(pages)
    from meshprep.core.mesh import weld

    book, _ = weld(book)  # the spines' vertices coincide: one spine
    from meshprep.core.geometry import _edge_keys

    keys, _ = _edge_keys(book.faces)
    assert (np.unique(keys, return_counts=True)[1] == 3).sum() >= 30  # a non-manifold spine
    from meshprep.lod.bands import BandSimplifier

    n = pages[0].n_faces
    V32 = book.vertices.astype(np.float32)
    attrs = np.zeros((book.n_verts, 6), np.float32)
    error = 0.01
    simplifier = BandSimplifier(book.vertices, V32, book.faces, attrs, np.ones(6, np.float32), error, None,
                                pieces=[np.arange(2 * n), np.arange(2 * n, 3 * n)])
    faces = simplifier(np.zeros(book.n_verts, bool))
    assert len(faces) < 0.5 * book.n_faces
    assert len(new_boundary_edges(book, Mesh(book.vertices, faces))) == 0


def test_budget_is_met_with_equal_projected_error():
    mesh = load_mesh(shared("meshes", "gargo.ply"))
    mesh.vertices = mesh.vertices / 100.0 + [60.0, 2.0, 1.0]  # a 2 m statue 56 m from the room
    out, _, _, rep = lod(mesh, BOX, [WINDOW], budget=10_000, measure=False)
    assert out.n_faces <= 10_000 and out.n_faces > 8_000
    assert rep["pixel_error"] > 0 and rep["budget"] == 10_000
    # one pixel error for every band: target error proportional to the band's near distance
    for b in rep["bands"]:
        assert b["target_error_m"] == pytest.approx(rep["pixel_error"] * rep["pixel_angle_rad"] * b["distance_m"][0])
    assert len(new_boundary_edges(mesh, out)) == 0


def test_new_boundary_edges_finds_a_crack():
    wall = grid(4, 4.0, 10.0)
    holed = Mesh(wall.vertices, np.delete(wall.faces, 10, axis=0))
    assert len(new_boundary_edges(wall, holed)) == 3
    assert len(new_boundary_edges(wall, wall)) == 0
    assert len(boundary_edges(holed.faces)) == len(boundary_edges(wall.faces)) + 3


def bands_within(rep, full, out, box, pixel_angle_rad, pixel_error=1.0, samples=50_000):
    """Assert each band of lod's report ``rep`` within its bound, re-measured: dense samples
    of the band's faces of the input ``full`` lie within the bound of ``out``, and samples of
    ``out`` within the bound of the band its face falls in by its nearest corner (its source
    band or a farther one: a lenient but independent assignment), of ``full``; the bound is
    ``pixel_error`` pixels of ``pixel_angle_rad`` at the band's floor. Returns the bands checked."""
    limits = np.array([b["distance_m"][0] for b in rep["bands"]] + [np.inf])
    band_in = band_of(full.vertices, full.faces, limits, box)
    band_out = band_of(out.vertices, out.faces, limits, box)
    checked = 0
    for k, b in enumerate(rep["bands"]):
        bound = b["target_error_m"]
        assert bound == pytest.approx(pixel_error * pixel_angle_rad * b["distance_m"][0])
        if bound == 0 or not (band_in == k).any():
            continue
        there = one_sided_distance(full.vertices, full.faces[band_in == k], out.vertices, out.faces, samples)
        assert there <= bound, (k, there, bound)
        if (band_out == k).any():
            back = one_sided_distance(out.vertices, out.faces[band_out == k], full.vertices, full.faces, samples)
            assert back <= bound, (k, back, bound)
        checked += 1
    return checked


def test_lod_on_the_synthetic_scene(small_scene, tmp_path):
    import subprocess
    import sys

    out_dir, _ = small_scene
    r = subprocess.run([sys.executable, "-m", "meshprep", "lod", str(out_dir / "scene.toml"), "-o",
                        str(tmp_path / "lod.ply"), "--pixel-error", "4", "--report", str(tmp_path / "r.json"),
                        "--picture", str(tmp_path / "lod.png")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["new_boundary_edges"] == 0
    assert rep["output_triangles"] < rep["input_triangles"]
    assert set(rep["parts"]) == {"scan", "filler", "ground"} and rep["upstream"]["split"]["intersecting_pairs_after"] == 0
    out = load_mesh(tmp_path / "lod.ply")
    assert out.n_faces == rep["output_triangles"] and out.albedo is not None
    # the bound re-measured against lod's input, made again here: the welded chunks, the
    # repaired filler, the ground. Dense samples of each band of the input lie within the
    # band's bound of the output; samples of the output within the bound of the band its face
    # falls in by its nearest corner (its source band or a farther one: a lenient but
    # independent assignment), of the input
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.artefacts import load_scene_meshes
    from meshprep.pipelines.lod import scene_model
    from meshprep.pipelines.stages import REGISTRY

    scene = load_scene(out_dir / "scene.toml")
    chunks, ground, filler = load_scene_meshes(scene)
    fixed, _ = REGISTRY["split"]({"filler": filler, "scan": [chunks]})
    full, _, _ = scene_model(scene, [chunks], ground, fixed["filler"])
    assert full.n_faces == rep["input_triangles"]
    checked = bands_within(rep, full, out, scene.room, rep["pixel_angle_rad"], 4.0)
    assert checked >= 4
    assert (tmp_path / "lod.png").stat().st_size > 20_000
    # --no-stream: the scan's chunks joined, read as one chunk, through the same enforced lod
    r = subprocess.run([sys.executable, "-m", "meshprep", "lod", str(out_dir / "scene.toml"), "-o",
                        str(tmp_path / "joined.ply"), "--pixel-error", "4", "--no-stream", "--report",
                        str(tmp_path / "j.json")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    joined_rep = json.loads((tmp_path / "j.json").read_text())
    assert joined_rep["enforced"] and not joined_rep["streamed"] and joined_rep["new_boundary_edges"] == 0
    assert joined_rep["stream"]["chunks"] < rep["stream"]["chunks"] and joined_rep["parts"] == rep["parts"]
    joined = load_mesh(tmp_path / "joined.ply")
    assert joined.n_faces == joined_rep["output_triangles"] < full.n_faces
    assert bands_within(joined_rep, full, joined, scene.room, joined_rep["pixel_angle_rad"], 4.0) >= 4


def test_seam_pieces_that_each_lean_on_the_others_old_faces_are_taken_back():
    """Two seam pieces side by side, each simplified as if the other stayed as it was: each
    drops the column of faces next to their common border, so each alone keeps every input
    point within the bound (half a column of the other's old faces), but together they leave
    a gap a column wide on each side of the border. Joining them must find it and take a
    piece back to its tiles' faces; the joined faces then keep every input point within the
    bound (re-measured with pymeshlab)."""
    from meshprep.lod.bands import take_back
    from meshprep.lod.stream import ChunkStore, StreamedBand, _rows

    c = 0.1  # column width [m]
    wall = grid(8, 8 * c, 0.0)  # x = 0 plane, y from -0.4 + 2 to 0.4 + 2 (the grid's own frame)
    V, F = wall.vertices, wall.faces
    y = V[F].mean(axis=1)[:, 1] - 2.0  # the faces' position across the border at y = 0
    A, B = F[y < 0], F[y > 0]
    A_new, B_new = F[y < -c], F[y > c]  # each without its column next to the border
    bound = 0.75 * c
    with ChunkStore(BOX) as store:  # the wall as the one chunk of a store, its vertices numbered as they are
        store.add("model", [wall])
        store.finish()
        band = StreamedBand(store, 0, bound, np.ones(6, np.float32))
        band.out = _rows(store.gather([(0, None)], 0), slice(None))
        every = np.arange(len(F))  # each piece measured every input face: all shared

        def check(G):  # the streamed band's own check where pieces meet
            bad = band._check(G, every)
            return np.array([np.isin(every, bad).any()] * 2) if bad.size else None

        joined, _, back, checks = take_back([A, B], [A_new, B_new], F[:0], check)
    figures = {"pieces_reverted": int(back.sum())}
    assert figures["pieces_reverted"] >= 1
    assert one_sided_distance(V, F, V, joined) <= bound
    # each piece alone, with the other's old faces, was within the bound: the test means something
    assert one_sided_distance(V, F, V, np.concatenate([A_new, B])) <= bound
    assert one_sided_distance(V, F, V, np.concatenate([A, B_new])) <= bound
    assert one_sided_distance(V, F, V, np.concatenate([A_new, B_new])) > bound
