"""Refinement where the light changes (meshprep/bake/refine.py, the refine stage): the split
is conforming (no cracks, no new borders, the same surface), it goes where the light
changes, within its budget, and bake's package from it keeps its buffers within their limit."""

import json
import subprocess
import sys

import numpy as np
from test_cull import cube_walls, grid

from meshprep.bake import refine as rf
from meshprep.core.geometry import unique_edges
from meshprep.core.mesh import concatenate


def border_length(V, F):
    """The total length of the edges used by one face (the mesh's borders), and of those used
    by more than two (non-manifold: a scan has a few; splitting one makes two halves)."""
    edges, face_edges = unique_edges(F)
    count = np.bincount(face_edges.ravel(), minlength=len(edges))
    length = np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1)
    return float(length[count == 1].sum()), round(float(length[count > 2].sum()), 6)


def face_normals(V, F):
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def test_splitting_edges_is_conforming(rng):
    """Random edges of a surface with borders split: the same area, every child facing as its
    parent, the same border length, no edge shared by three faces, no index out of range."""
    box, _ = cube_walls([0, 0, 0], [2, 1, 1], 5)
    sheet = grid([3, 0, 0], [2, 0, 0], [0, 2, 0], 7, 7)  # an open sheet: its border must stay as it is
    mesh = concatenate([box, sheet])
    from meshprep.core.mesh import weld

    mesh, _ = weld(mesh)
    mesh.albedo = rng.uniform(0, 1, (mesh.n_verts, 3)).astype(np.float32)
    edges, face_edges = unique_edges(mesh.faces)
    for share in (0.05, 0.3, 1.0):
        split = rng.random(len(edges)) < share
        out, k = rf.split_edges(mesh, split, edges, face_edges)
        assert k == split.sum() and out.n_verts == mesh.n_verts + k and out.faces.max() < out.n_verts
        assert out.n_faces == mesh.n_faces + np.bincount(face_edges.ravel(), minlength=len(edges))[split].sum()
        assert abs(out.face_areas().sum() - mesh.face_areas().sum()) < 1e-9
        # every child lies in its parent's plane, facing the same way
        n_out = face_normals(out.vertices, out.faces)
        n_out /= np.linalg.norm(n_out, axis=1, keepdims=True)
        parents = face_normals(mesh.vertices, mesh.faces)
        parents /= np.linalg.norm(parents, axis=1, keepdims=True)
        assert np.isin(np.round(n_out, 9).view([("", n_out.dtype)] * 3),
                       np.round(parents, 9).view([("", parents.dtype)] * 3)).all()
        assert border_length(out.vertices, out.faces) == pytest_approx(border_length(mesh.vertices, mesh.faces))
        # the new vertices' albedo is their edge's midpoint's
        a, b = edges[split, 0], edges[split, 1]
        assert np.allclose(out.albedo[mesh.n_verts:], 0.5 * (mesh.albedo[a] + mesh.albedo[b]), atol=1e-6)


def pytest_approx(x):
    import pytest

    return pytest.approx(x, rel=1e-12, abs=1e-9)


def test_refinement_goes_where_the_light_changes():
    """A flat grid with a straight shadow edge across it, the same at every step: the split
    edges all cross the edge, the budget is kept, the predicted error falls."""
    g = grid([0, 0, 0], [10, 0, 0], [0, 10, 0], 20, 20)
    steps = np.array([[0.3, -0.4, 0.866], [0.0, -0.5, 0.866], [-0.3, -0.4, 0.866]])
    sun = np.full((3, 3), 100.0)
    line = 3.3  # the shadow edge at x = 3.3 m, between grid lines

    def cast(V, N):
        return np.repeat((V[:, 0] < line)[:, None], 3, axis=1)

    out, rep = rf.refine(g, steps, sun, cast, budget=0.2, rounds=3)
    assert 0 < rep["triangles_added"] <= 0.2 * g.n_faces and out.n_faces == g.n_faces + rep["triangles_added"]
    assert rep["predicted_error_after"] < 0.75 * rep["predicted_error_before"]
    new = out.vertices[g.n_verts:]
    assert len(new) == rep["vertices_added"] > 0
    # every new vertex lies on an edge crossing the shadow line: within a cell of it
    assert np.abs(new[:, 0] - line).max() < 0.5 + 1e-9
    # the predicted error, recomputed: the area of faces whose corners straddle the line, times the light
    from meshprep.core.normals import vertex_normals

    def straddle_area(m):
        x = m.vertices[m.faces][:, :, 0]
        return m.face_areas()[(x.min(axis=1) < line) & (x.max(axis=1) >= line)].sum()

    assert straddle_area(out) < straddle_area(g)
    N = vertex_normals(out.vertices, out.faces)
    D = rf.direct_light(N, cast(out.vertices, N), steps, sun @ np.array([0.2126, 0.7152, 0.0722]))
    assert abs(rf.face_errors(out, D).sum() - rep["predicted_error_after"]) < 1e-6 * rep[
        "predicted_error_after"]
    # a second, weaker change (a shadow over y > 6.7 at one step of three): a budget too small for
    # both lines goes to the stronger one first
    def cast2(V, N):
        bits = cast(V, N)
        bits[V[:, 1] > 6.7, 0] = False
        return bits

    out, rep = rf.refine(g, steps, sun, cast2, budget=0.04, rounds=1)
    new = out.vertices[g.n_verts:]
    assert len(new) > 5 and np.abs(new[:, 0] - line).max() < 0.5 + 1e-9


def test_refine_then_buffers_then_bake(small_scene, tmp_path):
    """`meshprep refine` on a scanned chunk, then buffers and bake on its mesh: more triangles
    within the budget, the buffers within their limit and baked as cut (bake cuts nothing), the
    same border length (no crack opened) and area."""
    from meshprep.cli import main
    from meshprep.formats.gltf import read_glb
    from meshprep.formats.meshio import load_mesh

    def cli(*args):
        return main([str(a) for a in args])

    out, _ = small_scene
    chunk = max((out / "temple").glob("*.ply"), key=lambda p: p.stat().st_size)
    assert cli("refine", chunk, "--scene", out / "scene.toml", "-o", tmp_path / "refined.ply", "--refine-budget",
               "0.15", "--report", tmp_path / "r.json") == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    assert cli("buffers", tmp_path / "refined.ply", "-o", tmp_path / "buf", "--max-triangles", "3000") == 0
    assert cli("bake", tmp_path / "refined.ply", "--scene", out / "scene.toml", "--buffers", tmp_path / "buf",
               "-o", tmp_path / "baked", "--rays", "16", "--report", tmp_path / "b.json") == 0
    assert "refine" not in json.loads((tmp_path / "b.json").read_text())
    assert [len(m["indices"]) for m in read_glb(tmp_path / "baked" / "baked.glb")] == \
        [len(m["indices"]) for m in read_glb(tmp_path / "buf" / "buffers.glb")]
    help_text = subprocess.run([sys.executable, "-m", "meshprep", "bake", "--help"], capture_output=True, text=True)
    assert help_text.returncode == 0 and "--refine" not in help_text.stdout
    mesh = load_mesh(chunk)
    meshes = read_glb(tmp_path / "baked" / "baked.glb")
    faces = sum(len(m["indices"]) for m in meshes)
    assert faces == rep["output_triangles"] and rep["stage"] == "refine"
    assert mesh.n_faces < faces <= 1.15 * mesh.n_faces and rep["predicted_error_reduction"] > 0.05
    assert max(len(m["indices"]) for m in meshes) <= 3000
    # weld the buffers back by position: the surface's border and area are the chunk's
    P = np.concatenate([np.asarray(m["attributes"]["POSITION"], np.float64) for m in meshes])
    offsets = np.cumsum([0] + [len(m["attributes"]["POSITION"]) for m in meshes[:-1]])
    F = np.concatenate([np.asarray(m["indices"]).reshape(-1, 3) + o for m, o in zip(meshes, offsets)])
    _, first, inverse = np.unique(np.round(P, 5), axis=0, return_index=True, return_inverse=True)
    V, F = P[first], inverse.reshape(-1)[F]
    from meshprep.core.mesh import weld

    src, _ = weld(mesh)
    got, bad = border_length(V, F)
    want, bad_before = border_length(src.vertices, src.faces)
    assert abs(bad - bad_before) < 1e-4 and abs(got - want) < 1e-3 * max(want, 1.0), (got, want, bad, bad_before)
    area = 0.5 * np.linalg.norm(face_normals(V, F), axis=1).sum()
    assert abs(area - src.face_areas().sum()) < 1e-4 * area
