import json

import numpy as np
import pytest
from conftest import shared

from meshprep.buffers.cut import acmr, make_buffers, partition_faces
from meshprep.core.mesh import Mesh, concatenate
from meshprep.formats.meshio import load_mesh


def _check_exact(mesh, buffers, max_triangles, max_vertices=65535):
    face_src = np.concatenate([b.face_src for b in buffers])
    assert len(face_src) == mesh.n_faces and len(np.unique(face_src)) == mesh.n_faces  # none lost or duplicated
    for b in buffers:
        assert b.mesh.n_faces <= max_triangles and b.mesh.n_verts <= max_vertices
        assert np.array_equal(b.mesh.vertices, mesh.vertices[b.vert_src])
        # each face is its source face: same vertices, same winding (a rotation at most)
        mine, theirs = b.vert_src[b.mesh.faces], mesh.faces[b.face_src]
        rot = [np.roll(theirs, k, axis=1) for k in range(3)]
        assert np.all(np.any([np.all(mine == r, axis=1) for r in rot], axis=0))
        if mesh.albedo is not None:
            assert np.array_equal(b.mesh.albedo, mesh.albedo[b.vert_src])


def test_buffers_partition_real_scan():
    mesh = load_mesh(shared("meshes", "gargo.ply"))
    buffers, rep = make_buffers(mesh, max_triangles=5000)
    _check_exact(mesh, buffers, 5000)
    assert rep["buffers"] >= 10 and rep["vertex_duplication"] < 0.08


def test_buffers_respect_vertex_limit():
    mesh = load_mesh(shared("meshes", "stanford-bunny.obj"))
    buffers, rep = make_buffers(mesh, max_triangles=20000, max_vertices=3000)
    _check_exact(mesh, buffers, 20000, 3000)


def test_vertex_cache_optimisation_helps(small_scene):
    from meshprep.formats.manifest import load_scene

    out, _ = small_scene
    mesh = concatenate([load_mesh(p) for p in load_scene(out / "scene.toml").model.chunks])
    buffers, rep = make_buffers(mesh)
    _check_exact(mesh, buffers, 20000)
    assert rep["vertex_duplication"] < 0.05
    b = buffers[0]
    inverse = np.full(mesh.n_verts, -1)
    inverse[b.vert_src] = np.arange(len(b.vert_src))
    before = acmr(inverse[mesh.faces[np.sort(b.face_src)]][:6000])  # the input's face order
    after = acmr(b.mesh.faces[:6000])
    assert after < before and after < 0.9
    # spatially compact: each buffer's box is far smaller than the scene's
    size = np.ptp(mesh.vertices, axis=0)
    assert np.mean([np.ptp(b.mesh.vertices, axis=0).prod() for b in buffers]) < 0.5 * size.prod()


def test_tiny_and_empty():
    tet = Mesh(np.eye(4)[:, :3], np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]]))
    buffers, rep = make_buffers(tet, max_triangles=1)
    _check_exact(tet, buffers, 1)
    assert rep["buffers"] == 4
    assert partition_faces(Mesh(np.zeros((0, 3)), np.zeros((0, 3), int))) == []
    with pytest.raises(ValueError):
        make_buffers(tet, max_vertices=70000)


def test_buffers_cli_writes_obj_and_gltf(small_scene, tmp_path):
    import subprocess
    import sys

    import trimesh

    out, _ = small_scene
    chunk = max((out / "temple").glob("*.ply"), key=lambda p: p.stat().st_size)
    r = subprocess.run([sys.executable, "-m", "meshprep", "buffers", str(chunk), "-o", str(tmp_path / "b"),
                        "--max-triangles", "3000", "--report", str(tmp_path / "r.json")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    objs = sorted((tmp_path / "b").glob("buffer_*.obj"))
    assert len(objs) == rep["buffers"] > 1
    mesh = load_mesh(chunk)
    total = sum(load_mesh(p).n_faces for p in objs)
    assert total == mesh.n_faces
    scene = trimesh.load(tmp_path / "b" / "buffers.glb")
    assert len(scene.geometry) == rep["buffers"]
    assert sum(len(g.faces) for g in scene.geometry.values()) == mesh.n_faces
    g = next(iter(scene.geometry.values()))
    assert g.visual.kind == "vertex"  # COLOR_0 carried along
    assert (tmp_path / "b" / "buffers.png").stat().st_size > 10_000


def test_a_layout_matches_its_mesh_whatever_corner_its_triangles_start_at(rng):
    """bake lays its data out by the buffers stage's layout and refuses one cut from another
    mesh; a triangle the vertex-cache optimiser starts at another corner is the same one, a
    flipped or another triangle is not."""
    from meshprep.buffers.cut import BufferLayout

    V = rng.random((30, 3))
    F = np.array([[0, 1, 2], [2, 1, 3], [3, 4, 2], [5, 6, 7]])
    mesh = Mesh(V, F)
    vert_src = np.array([3, 2, 1, 0, 4])  # local -> source
    local = np.full(30, -1)
    local[vert_src] = np.arange(5)
    faces = local[F[:3]]
    layout = BufferLayout("buffer_0000", np.roll(faces, 1, axis=1), np.arange(3), vert_src)
    assert layout.matches(mesh)
    assert not BufferLayout("b", faces[:, ::-1], np.arange(3), vert_src).matches(mesh)  # flipped
    assert not BufferLayout("b", faces, np.array([0, 1, 3]), vert_src).matches(mesh)  # another face
    assert not BufferLayout("b", faces, np.arange(3), vert_src[::-1]).matches(mesh)
    # and a real cut, through the vertex-cache optimiser, matches its mesh
    from meshprep.pipelines.artefacts import KINDS

    real = load_mesh(shared("meshes", "fandisk.obj"))
    buffers, _ = make_buffers(real, max_triangles=2000)
    assert all(b.matches(real) for b in KINDS["buffers"].as_stored(buffers))


def test_a_face_and_its_flipped_twin_keep_their_windings():
    """Two faces on the same three vertices with opposite windings (a two-sided patch in a
    scan): each buffer face is traced back to the face with its own winding."""
    rng = np.random.default_rng(5)
    V = rng.uniform(0, 10, (400, 3))
    F = rng.integers(0, 400, (600, 3))
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    F = np.vstack([F, F[:50, ::-1], F[50:60]])  # 50 flipped twins, 10 plain duplicates
    mesh = Mesh(V, F)
    buffers, _ = make_buffers(mesh, max_triangles=200)
    _check_exact(mesh, buffers, 200)
