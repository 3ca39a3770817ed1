import math

import numpy as np
import pytest
import trimesh

from meshprep.bake.transfer import sh_transfer, stratified_cosine
from meshprep.core.mesh import Mesh
from meshprep.core.normals import vertex_normals
from meshprep.core.rays import EmbreeRays

C0, C1 = 0.5 / math.sqrt(math.pi), math.sqrt(3 / (4 * math.pi))


def _plane(n=10, size=20.0):
    s = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(s, s)
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    return Mesh(V, np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)]))


def _run(mesh, albedo=0.5, bounces=4, order=1, rays=256):
    N = vertex_normals(mesh.vertices, mesh.faces)
    return sh_transfer(mesh.vertices, N, mesh.faces, np.full((mesh.n_verts, 3), albedo), EmbreeRays([mesh]),
                       order=order, transfer_rays=rays, bounces=bounces)


def test_cosine_samples_are_cosine_distributed(rng):
    d = stratified_cosine(4096, rng)
    assert np.allclose(np.linalg.norm(d, axis=1), 1) and d[:, 2].min() >= 0
    assert d[:, 2].mean() == pytest.approx(2 / 3, abs=0.01)  # E[cos] under cos/pi


def test_unoccluded_plane():
    T, rep = _run(_plane())
    # ∫ cos Y00 = pi C0; ∫ cos Y10 = 2 pi / 3 C1; the others vanish
    assert np.allclose(T[:, 0], math.pi * C0, rtol=1e-6)
    assert np.allclose(T[:, 2], 2 * math.pi / 3 * C1, rtol=0.015)
    assert np.abs(T[:, [1, 3]]).max() < 0.02
    assert rep["sky_fraction"] == 1.0 and rep["bounce_change"] == [0.0] * 4


def test_bottom_of_a_hemispherical_bowl():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    keep = sphere.triangles_center[:, 2] < 0
    bowl, _, _ = Mesh(sphere.vertices, sphere.faces[keep][:, ::-1]).submesh(np.ones(int(keep.sum()), bool))
    k = int(np.argmin(bowl.vertices[:, 2]))
    T, _ = _run(bowl, albedo=0.0, bounces=0)
    # from the bottom the rim is 45 deg off the zenith: the sky is the cone theta < 45 deg
    assert T[k, 0] == pytest.approx(math.pi * C0 * math.sin(math.pi / 4) ** 2, rel=0.015)
    assert T[k, 2] == pytest.approx(C1 * 2 * math.pi * (1 - math.cos(math.pi / 4) ** 3) / 3, rel=0.015)
    # interreflections: more light with a brighter bowl, and each bounce smaller than the last
    T5, rep5 = _run(bowl, albedo=0.5)
    T9, rep9 = _run(bowl, albedo=0.9)
    assert T[k, 0] < T5[k, 0] < T9[k, 0]
    for rep in (rep5, rep9):
        c = rep["bounce_change"]
        assert all(b < a for a, b in zip(c, c[1:])) and c[-1] < 0.1


def test_closed_box_sees_no_sky_and_open_box_converges():
    box = trimesh.creation.box(extents=(4, 4, 4))
    inside = Mesh(box.vertices, box.faces[:, ::-1])  # faces turned inward
    fine = trimesh.Trimesh(inside.vertices, inside.faces).subdivide().subdivide()
    closed = Mesh(fine.vertices, fine.faces)
    T, rep = _run(closed, albedo=0.9)
    assert np.abs(T).max() == 0 and rep["sky_fraction"] == 0.0
    top = fine.triangles_center[:, 2] > 1.999
    open_box, _, _ = Mesh(fine.vertices, fine.faces).submesh(~top)
    results = [_run(open_box, albedo=a, bounces=6) for a in (0.2, 0.5, 0.8)]
    floor = open_box.vertices[:, 2] < -1.999
    energy = [T[floor, 0].mean() for T, _ in results]
    assert energy[0] < energy[1] < energy[2]
    for _, rep in results:
        c = rep["bounce_change"]
        assert all(b < a for a, b in zip(c, c[1:]))
    # a geometric series: with albedo 0.8 the sixth bounce is under 0.8**6 of the first pass
    assert results[2][1]["bounce_change"][-1] < 0.8**6


def test_order_2_has_nine_coefficients():
    T, rep = _run(_plane(4, 4.0), order=2, rays=64)
    assert T.shape[1] == 9 and rep["sh_order"] == 2
