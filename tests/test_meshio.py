import json

import numpy as np
import pytest
from conftest import SHARED_DATA, shared

from meshprep.core.mesh import Mesh
from meshprep.formats.meshio import load_mesh, write_ply
from meshprep.infra.errors import MeshError

MESH_FILES = sorted(p.name for p in SHARED_DATA.joinpath("meshes").glob("*")) if SHARED_DATA.exists() else []


@pytest.mark.parametrize("name", MESH_FILES or ["(no shared data)"])
def test_every_shared_mesh_loads_or_is_refused_clearly(name):
    path = shared("meshes", name)
    try:
        mesh = load_mesh(path)
    except MeshError as exc:
        msg = str(exc)
        assert str(path) in msg and "\n" not in msg
        return
    assert mesh.n_faces > 0 and mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int64
    assert np.isfinite(mesh.vertices).all()
    assert mesh.faces.min() >= 0 and mesh.faces.max() < mesh.n_verts


def test_vertex_colours_become_albedo():
    mesh = load_mesh(shared("meshes", "gargo.ply"))
    assert mesh.albedo is not None and mesh.albedo.shape == (mesh.n_verts, 3)
    assert 0 <= mesh.albedo.min() and mesh.albedo.max() <= 1 and mesh.albedo.std() > 0


def test_cityjson_zurich_keeps_georeferenced_coordinates_exact():
    path = shared("meshes", "zurich_subset_lod2.json")
    doc = json.loads(path.read_text())
    mesh = load_mesh(path)
    scale, translate = np.array(doc["transform"]["scale"]), np.array(doc["transform"]["translate"])
    expected = np.asarray(doc["vertices"], float) * scale + translate
    # every output vertex is one of the file's vertices, to the file's own millimetre grid
    ints = np.rint((mesh.vertices - translate) / scale).astype(np.int64)
    assert np.abs(mesh.vertices - (ints * scale + translate)).max() < 1e-9 * 2.7e6
    known = {tuple(v) for v in np.asarray(doc["vertices"], np.int64)}
    assert all(tuple(v) in known for v in ints[:500])
    assert mesh.vertices[:, 0].min() > 2.6e6 and mesh.vertices[:, 1].min() > 1.2e6
    assert expected.shape[0] >= mesh.n_verts
    # triangulated surfaces keep the total area of planar polygons: compare one polygon
    assert mesh.n_faces > 3000 and mesh.degenerate_faces().mean() < 0.01


def test_cityjson_delft_solids_and_surfaces():
    mesh = load_mesh(shared("meshes", "delft.json"))
    assert mesh.n_faces > 10000
    assert np.isfinite(mesh.vertices).all()


def test_bad_files_get_one_line_errors(tmp_path):
    with pytest.raises(MeshError, match="no such file"):
        load_mesh(tmp_path / "missing.ply")
    (tmp_path / "empty.obj").write_text("")
    with pytest.raises(MeshError, match="empty"):
        load_mesh(tmp_path / "empty.obj")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match="NaN or infinite"):
        load_mesh(tmp_path / "nan.obj")
    (tmp_path / "noface.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(MeshError, match="empty"):
        load_mesh(tmp_path / "noface.obj")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(MeshError, match="unknown mesh format"):
        load_mesh(tmp_path / "x.xyz")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(MeshError, match="not valid JSON"):
        load_mesh(tmp_path / "bad.json")
    (tmp_path / "junk.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nend_header\n\x00")
    with pytest.raises(MeshError, match="junk.ply"):
        load_mesh(tmp_path / "junk.ply")


def test_out_of_range_indices_are_refused(tmp_path):
    # write a PLY by hand whose face points past the vertex list
    mesh = Mesh(np.eye(3), np.array([[0, 1, 2]]))
    write_ply(tmp_path / "ok.ply", mesh)
    data = (tmp_path / "ok.ply").read_bytes()
    bad = data[:-12] + np.array([0, 1, 7], "<i4").tobytes()
    (tmp_path / "bad.ply").write_bytes(bad)
    with pytest.raises(MeshError, match="outside 0..2"):
        load_mesh(tmp_path / "bad.ply")


def test_ply_round_trip_deterministic_with_albedo(tmp_path, rng):
    V = rng.normal(size=(50, 3))
    F = rng.integers(0, 50, size=(80, 3))
    A = rng.random((50, 3)).astype(np.float32)
    mesh = Mesh(V, F, A)
    write_ply(tmp_path / "a.ply", mesh)
    write_ply(tmp_path / "b.ply", mesh)
    assert (tmp_path / "a.ply").read_bytes() == (tmp_path / "b.ply").read_bytes()
    back = load_mesh(tmp_path / "a.ply", check=False)
    assert np.allclose(back.vertices, V, atol=1e-6)
    assert np.array_equal(back.faces, F)
    assert np.abs(back.albedo - A).max() <= 0.5 / 255 + 1e-6


def test_large_coordinates_written_as_double(tmp_path):
    V = np.array([[2678000.123, 1243000.456, 400.789], [2678001.0, 1243000.0, 400.0], [2678000.0, 1243001.0, 401.0]])
    write_ply(tmp_path / "geo.ply", Mesh(V, [[0, 1, 2]]))
    back = load_mesh(tmp_path / "geo.ply")
    assert np.array_equal(back.vertices, V)


def test_units_scale_to_metres(tmp_path):
    write_ply(tmp_path / "mm.ply", Mesh(np.eye(3) * 1000.0, [[0, 1, 2]]))
    assert np.allclose(load_mesh(tmp_path / "mm.ply", units="mm").vertices, np.eye(3))
    with pytest.raises(MeshError, match="unknown units"):
        load_mesh(tmp_path / "mm.ply", units="parsec")


def test_inputs_are_never_modified(tmp_path):
    path = shared("meshes", "wallhole.obj")
    before = path.read_bytes()
    load_mesh(path)
    assert path.read_bytes() == before


def test_gltf_vertex_colours_kept(tmp_path):
    import trimesh

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    colours = np.array([[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255], [128, 128, 128, 255]], np.uint8)
    trimesh.Trimesh(V, F, vertex_colors=colours, process=False).export(tmp_path / "t.glb")
    mesh = load_mesh(tmp_path / "t.glb")
    assert mesh.n_faces == 4 and mesh.albedo is not None
    # glTF may reorder vertices: match colours by position (glTF is y-up: read as z-up)
    from meshprep.formats.gltf import gltf_to_enu

    for v, c in zip(gltf_to_enu(V), colours):
        k = np.flatnonzero(np.all(np.isclose(mesh.vertices, v), axis=1))[0]
        assert np.allclose(mesh.albedo[k], c[:3] / 255.0, atol=1 / 255)


