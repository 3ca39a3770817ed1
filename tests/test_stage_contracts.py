"""Contracts every geometry stage keeps: the input is not modified, odd input is handled."""

import hashlib

import numpy as np
import pytest
from conftest import shared

from meshprep.buffers.cut import make_buffers
from meshprep.core.mesh import Mesh
from meshprep.core.room import RoomBox, Window
from meshprep.formats.meshio import load_mesh
from meshprep.lod.model import lod
from meshprep.split.repair import split_filler

BOX = RoomBox(np.array([0.0, 0.0, 0.0]), np.array([4.0, 4.0, 2.5]))
WINDOW = Window(np.array([4.0, 3.0, 0.5]), np.array([0.0, -2.0, 0.0]), np.array([0.0, 0.0, 1.5]), (1024, 768))


def fingerprint(mesh):
    h = hashlib.sha256()
    for a in (mesh.vertices, mesh.faces, mesh.albedo):
        if a is not None:
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


STAGES = {
    "split": lambda m: split_filler(m, 0.5 * float(np.ptp(m.vertices, axis=0).max())),
    "lod": lambda m: lod(Mesh(m.vertices + [40, 2, 1], m.faces, m.albedo), BOX, [WINDOW], measure=False),
    "buffers": lambda m: make_buffers(m, max_triangles=500),
}


@pytest.mark.parametrize("stage", sorted(STAGES))
@pytest.mark.parametrize("name", ["boxNotManifold.obj", "wallhole.obj", "soup.stl", "fandisk.obj"])
def test_stage_leaves_input_alone_and_handles_odd_meshes(stage, name):
    mesh = load_mesh(shared("meshes", name))
    before = fingerprint(mesh)
    STAGES[stage](mesh)
    assert fingerprint(mesh) == before


def test_degenerate_faces_are_handled():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [0, 0, 1]], float)
    F = np.array([[0, 1, 2], [0, 1, 3], [1, 1, 2], [0, 2, 4]])  # a zero-area and a repeated-index face
    out, face_src, _, _, rep = split_filler(Mesh(V, F), 0.4)
    assert rep["degenerate_faces_removed"] == 2
    assert set(np.unique(face_src)) == {0, 3}
    buffers, brep = make_buffers(Mesh(V, F), max_triangles=2)
    assert brep["output_triangles"] == 4  # buffers keep every face, degenerate or not
