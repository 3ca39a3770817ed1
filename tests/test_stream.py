"""The streamed lod (meshprep.lod.stream): chunks read one at a time, welded across their
borders, simplified a tile at a time within the bound, without holding the model."""

import tracemalloc

import numpy as np
from test_lod import BOX, WINDOW, bands_within

from meshprep.core.chunks import voxel_chunks
from meshprep.core.colour import FILLER_ALBEDO
from meshprep.core.geometry import boundary_edges
from meshprep.core.mesh import Mesh, concatenate, weld
from meshprep.lod.bands import new_boundary_edges, pixel_angle
from meshprep.lod.model import lod
from meshprep.lod.stream import lod_streamed, read_model


def wall(n, width, height, distance, rng, noise=0.0005):
    """A noisy wall facing the room, ``distance`` m beyond it, ``n`` x ``n`` quads."""
    s, t = np.linspace(0, width, n + 1), np.linspace(0, height, n + 1)
    Y, Z = np.meshgrid(s - width / 2 + 2, t, indexing="ij")
    V = np.stack([np.full_like(Y, 4.0 + distance), Y, Z], -1).reshape(-1, 3)
    V[:, 0] += rng.normal(0, noise, len(V)) + 0.3 * np.sin(V[:, 1] / 3.0)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    albedo = (0.4 + 0.2 * (V[:, 2:3] > height / 2)).repeat(3, axis=1).astype(np.float32)
    return Mesh(V, F, albedo, "wall")


def chunked(mesh, size):
    """The mesh as chunk files store it: voxel chunks, border vertices duplicated."""
    return [sub for _, sub, _ in voxel_chunks(mesh, size)]


def streamed(chunks, ground=None, threads=1, max_faces=1500, cache_tiles=2):
    """The streamed lod as the stage runs it: on ``threads`` > 1, the same worker processes
    read the chunks and simplify the tiles."""
    from meshprep.lod.stream import worker_processes

    with worker_processes(threads) as workers, read_model(BOX, iter(chunks), None, ground, max_faces=max_faces,
                                                          cache_tiles=cache_tiles, workers=workers) as store:
        mesh, part, _, report = lod_streamed(store, [WINDOW], 1.0, threads=threads, workers=workers)
        return mesh, part, report, store.n_faces


def _store_figures(store):
    """Everything a finished store holds, arrays as lists, the chunks' spooled arrays too."""
    chunks = [{k: v for k, v in ch.items() if k != "file"} for ch in store.chunks]
    for ch in chunks:
        ch["bands"] = {b: (n, lo.tolist(), hi.tolist(), c.tolist()) for b, (n, lo, hi, c) in ch["bands"].items()}
        ch["atlas"] = None if ch["atlas"] is None else ch["atlas"].tolist()
    loaded = [{k: np.asarray(v).tolist() for k, v in store.load(c).items() if isinstance(k, str)}
              for c in range(len(store.chunks))]
    return {"chunks": chunks, "loaded": loaded, "alias": (store.alias_from.tolist(), store.alias_to.tolist()),
            "boundary": store.boundary.tolist(), "border": (store.border_gid.tolist(), store.border_normal.tolist()),
            "pairs": store.border_pairs.tolist(), "parts": store.parts, "faces": store.part_faces,
            "textures": [t.key() for t in store.textures], "textured": store.textured,
            "limits": store.limits.tolist()}


def test_chunks_read_on_worker_processes_make_the_store_read_here(rng, tmp_path, monkeypatch):
    """The worker processes weld, band and spool the chunks at the same time, files or
    meshes, and the ground cut into voxel chunks; textured chunks among them (two atlases,
    one of them on two chunks) send their atlases back. The store is the one this process
    makes alone: every chunk's numbers, bands, spooled arrays and atlases, the weld across
    chunks, the boundary; and each textured chunk reads back on its own atlas."""
    from meshprep.core.texture import Texture
    from meshprep.formats.meshio import write_mesh
    from meshprep.lod.stream import worker_processes
    from meshprep.pipelines.artefacts import MeshFiles

    chunks = chunked(wall(40, 20.0, 10.0, 14.0, rng), 4.0)
    atlases = [Texture(name, rng.integers(0, 255, (4, 4, 3), dtype=np.uint8)) for name in "AB"]
    painted = {3: 0, 5: 1, 7: 0}  # chunk -> its atlas
    for k, a in painted.items():
        m = chunks[k]
        chunks[k] = Mesh(m.vertices, m.faces, m.albedo, m.name, uv=rng.random((m.n_verts, 2)).astype(np.float32),
                         material=np.zeros(m.n_verts, np.int32), textures=[atlases[a]])
    import meshprep.lod.stream as stream

    monkeypatch.setattr(stream, "PART_CHUNK_FACES", 200)  # the ground in nine voxel chunks or so
    x, y = np.meshgrid(np.linspace(-30, 30, 31), np.linspace(-30, 30, 31), indexing="ij")
    idx = np.arange(31 * 31).reshape(31, 31)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    ground = Mesh(np.stack([x, y, np.full_like(x, -0.5)], -1).reshape(-1, 3),
                  np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]),
                  None, "ground")
    paths = []
    for k, c in enumerate(chunks):
        paths.append(tmp_path / f"c{k:02d}.ply")
        write_mesh(paths[-1], c)  # a textured chunk: its atlas beside it
    files = MeshFiles(paths)
    with read_model(BOX, iter(chunks), None, ground) as here:
        expected = _store_figures(here)
    with read_model(BOX, files, None, ground) as files_here:
        expected_files = _store_figures(files_here)
    with worker_processes(2) as workers:
        with read_model(BOX, iter(chunks), None, ground, workers=workers) as there:
            assert _store_figures(there) == expected
            assert len(there.chunks) > len(chunks) + 5  # the ground's voxel chunks too
        with read_model(BOX, files, None, ground, workers=workers) as there:
            assert _store_figures(there) == expected_files
            # two atlases, the one on two chunks kept once; each chunk on its own
            assert there.textured and len(there.textures) == 2
            assert there.textured_faces == sum(chunks[k].n_faces for k in painted)
            for k, a in painted.items():
                m = there.load(k)["material"]
                assert (m >= 0).all() and len(np.unique(m)) == 1
                assert np.array_equal(there.textures[m[0]].image, atlases[a].image)
            assert all((there.load(k)["material"] == -1).all() for k in range(len(chunks)) if k not in painted)


def test_chunks_are_welded_across_their_borders_as_the_joined_model_is(rng):
    scan = wall(60, 24.0, 12.0, 16.0, rng)
    chunks = chunked(scan, 3.0)
    assert len(chunks) > 20
    joined, _ = weld(concatenate(chunks))
    with read_model(BOX, iter(chunks)) as store:
        assert store.n_faces == joined.n_faces == scan.n_faces
        numbers = np.unique(np.concatenate([store.load(c)["gid"] for c in range(len(store.chunks))]))
        assert len(numbers) == joined.n_verts == scan.n_verts  # every border copy is one vertex
        assert len(store.boundary) == len(boundary_edges(joined.faces)) == len(boundary_edges(scan.faces))
        # a vertex's normal is the joined model's, border vertices included
        from meshprep.core.normals import vertex_normals

        N = vertex_normals(scan.vertices, scan.faces)
        for c in (0, len(chunks) // 2):
            d = store.load(c)
            k = np.array([np.flatnonzero((scan.vertices == v).all(axis=1))[0] for v in d["V"]])
            assert np.abs(d["attrs"][:, 3:6] - N[k]).max() < 1e-5


def test_points_two_chunks_share_inside_one_of_them_are_welded_too(rng):
    """Fins standing on a wall along its grid columns, each fin a chunk of its own: its foot's
    vertices lie on its boundary, but inside the wall's chunk. Welded as the joined chunks
    are (one vertex each, the foot's edges shared by three faces), small tiles (the fins and
    the wall in different tiles) open no gap between them: 0 new boundary edges by position."""
    n = 60
    scan = wall(n, 20.0, 10.0, 14.0, rng)
    grid = scan.vertices.reshape(n + 1, n + 1, 3)
    fins = []
    for col in (10, 25, 40):
        P = (grid[col][None] + np.linspace(0, 1.5, 8)[:, None, None] * np.array([1.0, 0.0, 0.0])).reshape(-1, 3)
        idx = np.arange(len(P)).reshape(8, n + 1)
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
        fins.append(Mesh(P, F, np.full((len(P), 3), 0.5, np.float32), f"fin {col}"))
    chunks = chunked(scan, 5.0) + fins
    joined, _ = weld(concatenate(chunks))
    with read_model(BOX, iter(chunks)) as store:
        numbers = np.unique(np.concatenate([store.load(c)["gid"] for c in range(len(store.chunks))]))
        assert len(numbers) == joined.n_verts  # a fin's foot is the wall's vertices
        assert len(store.boundary) == len(boundary_edges(joined.faces))
    out, _, rep, _ = streamed(chunks, max_faces=3000)
    assert out.n_faces < 0.3 * joined.n_faces
    assert len(new_boundary_edges(joined, out)) == 0 == rep["new_boundary_edges"]


def test_streamed_lod_meets_the_bound_across_tiles_and_chunks_without_cracks(rng):
    """Small tiles, so that bands are cut into tiles of several chunks, chunks larger than a
    tile are cut again and the seams are simplified a second time; the bound re-measured with
    pymeshlab against the joined input, the cracks by position against it."""
    scan = wall(90, 30.0, 14.0, 14.0, rng)
    chunks = chunked(scan, 4.0) + chunked(wall(40, 30.0, 4.0, 40.0, rng), 50.0)  # a far wall in one big chunk
    ground = Mesh(np.array([[-40, -40, 0], [60, -40, 0], [60, 60, 0], [-40, 60, 0]], float),
                  np.array([[0, 1, 2], [0, 2, 3]]))
    out, part, rep, n_in = streamed(chunks, ground)
    full, _ = weld(concatenate(chunks))
    whole = concatenate([full, ground], default_albedo=FILLER_ALBEDO)  # as the lod stage joins them
    assert n_in == whole.n_faces == rep["input_triangles"]
    assert out.n_faces == rep["output_triangles"] < 0.5 * whole.n_faces
    assert set(part.tolist()) == {0, 1} and int((part == 1).sum()) == 2  # the ground's two faces kept
    cut = [b for b in rep["bands"] if b.get("tiles", 0) > 1]
    assert cut and all(b["seam_pass"]["pieces"] >= 1 for b in cut)
    assert any(b["triangles_in"] > 1500 and b["tiles"] >= 2 for b in rep["bands"])
    assert len(new_boundary_edges(whole, out)) == 0 == rep["new_boundary_edges"]
    # kept vertices keep their positions and colours
    key = {tuple(v): k for k, v in enumerate(whole.vertices.tolist())}
    src = np.array([key[tuple(v)] for v in out.vertices.tolist()])
    assert np.array_equal(out.albedo, whole.albedo[src])
    assert all(b["distance_m"][0] in (0.0, 10.0, 20.0, 40.0, 80.0) for b in rep["bands"])
    checked = bands_within(rep, whole, out, BOX, pixel_angle(BOX, [WINDOW]), 1.0, 60_000)  # 1 px at the floor
    assert checked >= 2


def test_streamed_lod_is_the_same_on_one_and_two_worker_processes(rng):
    chunks = chunked(wall(50, 20.0, 10.0, 14.0, rng), 4.0)
    one, _, r1, _ = streamed(chunks, threads=1)
    two, _, r2, _ = streamed(chunks, threads=2)
    assert np.array_equal(one.vertices, two.vertices) and np.array_equal(one.faces, two.faces)
    assert [b["triangles_out"] for b in r1["bands"]] == [b["triangles_out"] for b in r2["bands"]]


def test_a_mesh_in_memory_is_the_streamed_lod_of_one_chunk(rng):
    """One enforced lod: ``lod(mesh)`` is the streamed lod over a store holding the mesh as its
    one chunk, face for face, and it maps every input vertex it keeps to itself; the same model
    in chunk files goes through the same code, tiled along its chunks instead."""
    chunks = chunked(wall(50, 20.0, 10.0, 14.0, rng), 4.0)
    whole, weld_map = weld(concatenate(chunks))
    out, face_src, vert_map, rep = lod(whole, BOX, [WINDOW], threads=1, max_faces=1500)
    assert rep["enforced"] and rep["stream"]["chunks"] == 1 and rep["new_boundary_edges"] == 0
    with read_model(BOX, iter([whole]), max_faces=1500) as store:
        ref, _, _, ref_rep = lod_streamed(store, [WINDOW], 1.0, threads=1)
    assert np.array_equal(out.faces, ref.faces) and np.array_equal(out.vertices, ref.vertices)
    assert out.n_faces < 0.5 * whole.n_faces  # simplified: the comparison means something
    kept = vert_map >= 0
    assert np.array_equal(out.vertices[vert_map[kept]], whole.vertices[kept])
    assert kept.sum() == out.n_verts and face_src.max() < whole.n_faces
    chunked_out, _, chunked_rep, _ = streamed(chunks)
    assert chunked_rep["stream"]["chunks"] > 1 and chunked_out.n_faces != out.n_faces  # tiled otherwise


def _traced_peak(fn):
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        result = fn()
        return tracemalloc.get_traced_memory()[1], result
    finally:
        tracemalloc.stop()


def ring(k, per=60, rows=60, radius=45.0, height=9.0, seed=7):
    """A noisy cylindrical wall around the room, ``k`` times 15 degrees of it, in 3 m voxel
    chunks: every scale at the same distances (one band, one reduction), only more of it."""
    rng = np.random.default_rng(seed)
    n = int(per * k)
    A, Z = np.meshgrid(np.linspace(0, np.radians(15.0) * k, n + 1), np.linspace(0, height, rows + 1), indexing="ij")
    r = radius + rng.normal(0, 0.0005, A.shape) + 0.05 * np.sin(Z * 1.3)
    V = np.stack([2 + r * np.cos(A), 2 + r * np.sin(A), Z], -1).reshape(-1, 3)
    idx = np.arange((n + 1) * (rows + 1)).reshape(n + 1, rows + 1)
    a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return chunked(Mesh(V, F, np.full((len(V), 3), 0.5, np.float32), "ring"), 3.0)


def test_streamed_lod_memory_grows_with_the_tile_not_the_input():
    """One scene at two scales (the larger four times the faces, in five times the chunks, at
    the same distances): the peak of the Python heap (tracemalloc, numpy's arrays included)
    of the streamed lod grows by a small part of what lod's grows by when the model is held
    in memory (one mesh, the store's one chunk) — a few tiles and seam pieces are held (and
    chunks read back, two tiles' worth here), and the output (a tenth of the input), not the
    input. Measured: the streamed 1.7 -> 2.9 MB, the mesh in memory 5.2 -> 21.0 MB (growths
    0.071 of each other); holding every chunk read back (a cache without a bound) gave 0.18."""
    warm = ring(0.2, per=20, rows=10)  # the libraries' imports and first calls, before anything is traced
    streamed(warm)
    lod(weld(concatenate(warm))[0], BOX, [WINDOW], threads=1)
    peaks = {}
    for k in (1, 4):
        chunks = ring(k)
        stream_peak, (out, _, rep, n_in) = _traced_peak(lambda: streamed(iter(chunks), max_faces=1500))
        assert out.n_faces < n_in / 8 and rep["new_boundary_edges"] == 0 and len(rep["bands"]) == 1
        joined = concatenate(chunks)
        whole_peak, _ = _traced_peak(lambda: lod(weld(joined)[0], BOX, [WINDOW], threads=1, measure=False))
        peaks[k] = (n_in, stream_peak, whole_peak)
    (n1, s1, w1), (n4, s4, w4) = peaks[1], peaks[4]
    assert n4 >= 3.9 * n1
    assert w4 > 3 * w1, peaks  # the whole model in memory: it grows with the input
    assert s4 - s1 < 0.12 * (w4 - w1), peaks  # the streamed lod: a few tiles, and the output
    assert s4 < 0.3 * w4, peaks


def test_streamed_lod_on_a_cluster_is_the_one_process_lod(rng):
    """The streamed tiles and seam pieces as a cluster's tasks (read from the spool here, the
    enforcement on the workers): the faces of one process, a task a tile or piece."""
    from meshprep.infra import cluster
    from meshprep.lod.tasks import PieceTasks

    chunks = chunked(wall(50, 20.0, 10.0, 14.0, rng), 4.0)
    want, _, rep, _ = streamed(chunks)
    with cluster.Cluster("local:2") as c, read_model(BOX, iter(chunks), max_faces=1500) as store:
        got, _, _, crep = lod_streamed(store, [WINDOW], 1.0, tasks=PieceTasks(c))
    assert np.array_equal(got.vertices, want.vertices) and np.array_equal(got.faces, want.faces)
    tasks = sum(b.get("tiles", 0) + b.get("seam_pass", {}).get("pieces", 0) for b in rep["bands"] if b.get("tiles"))
    assert crep["cluster"]["tasks"] == tasks >= 4
