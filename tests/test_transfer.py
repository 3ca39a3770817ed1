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


# a non-grey albedo: the bounces use its Rec. 709 luminance (written out here, not imported)
SPHERE_RGB = np.array([0.3, 0.8, 0.5])
SPHERE_RHO = float(SPHERE_RGB @ [0.2126, 0.7152, 0.0722])


def _inside_of_sphere(subdivisions=3, cap_cos=None):
    """The inside of the unit icosphere (faces turned inward), less the faces whose centres
    lie in the cap z / r > ``cap_cos`` where given; the mesh, its normals, the closed sphere."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    keep = np.ones(len(sphere.faces), bool)
    if cap_cos is not None:
        keep = sphere.triangles_center[:, 2] / np.linalg.norm(sphere.triangles_center, axis=1) < cap_cos
    mesh, _, _ = Mesh(sphere.vertices, sphere.faces[keep][:, ::-1]).submesh(np.ones(int(keep.sum()), bool))
    N = vertex_normals(mesh.vertices, mesh.faces)
    assert (np.einsum("ij,ij->i", N, mesh.vertices) < -0.9).all()  # pointing in
    return mesh, N, sphere


def test_inside_a_closed_sphere_each_bounce_is_the_albedo_times_the_last():
    """Every ray from inside a closed sphere meets its inside: the form factor to the whole
    sphere is 1, and a bounce of a uniform light (the direct term D = 1) is exactly rho times
    it — each row of the bounce matrix M sums to rho (barycentric weights times the hit's
    albedo luminance over the ray count). Pins M as sh_transfer builds it and its
    application (M @, sunbounce.bounced) for bounces 1..4, to floating point."""
    from meshprep.bake.sunbounce import bounced

    mesh, N, _ = _inside_of_sphere()
    rays = EmbreeRays([mesh], 2)
    try:
        T, rep, M = sh_transfer(mesh.vertices, N, mesh.faces, np.tile(SPHERE_RGB, (mesh.n_verts, 1)), rays,
                                transfer_rays=64, bounces=4, keep_matrix=True)
    finally:
        rays.close()
    assert rep["sky_fraction"] == 0.0 and rep["back_face_fraction"] == 0.0 and np.abs(T).max() == 0
    assert M.shape == (mesh.n_verts, mesh.n_verts) and M.nnz > 0 and M.min() >= 0
    D = np.ones((mesh.n_verts, 1))
    prev, last = D, np.zeros_like(D)
    for k in range(1, 5):
        prev = M @ prev
        assert np.allclose(prev, SPHERE_RHO**k, rtol=1e-12, atol=0), (k, np.abs(prev / SPHERE_RHO**k - 1).max())
        G = bounced(M, D, k)
        assert np.allclose(G - last, SPHERE_RHO**k, rtol=1e-12, atol=0), (k, np.abs((G - last) / SPHERE_RHO**k - 1).max())
        last = G


def test_inside_an_open_sphere_each_bounce_gathers_the_area_mean_of_the_last():
    """sh_transfer's own bounce loop, bounce by bounce, on the inside of a sphere with a
    cap-shaped opening (about 10 % of its area). From any point of a sphere an element dA of
    it has the form factor dA / A (both cosines are r / 2R): a vertex gathers rho times the
    area mean of the previous bounce over the whole sphere, the opening contributing nothing
    — rho (1 - f) times its area mean over the mesh, f the share of rays leaving through the
    opening (the report's sky fraction). Bounce k is the total with k bounces less the total
    with k - 1 (the same seed casts the same rays). The vertices' mean of every bounce k =
    1..4 is held to that at 5e-4 (seen: 1e-4 over seeds 0-7; the form factor is exact for the
    sphere, what is left is the ray noise and the facets); and the total with four bounces is
    the first pass plus sum_k M^k T0, all four coefficients."""
    from meshprep.bake.sunbounce import bounced

    mesh, N, sphere = _inside_of_sphere(cap_cos=0.8)
    faces_area = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).area_faces
    area = np.zeros(mesh.n_verts)  # a vertex's share of the surface: integrates the barycentric interpolant
    np.add.at(area, mesh.faces.reshape(-1), np.repeat(faces_area / 3, 3))
    albedo = np.tile(SPHERE_RGB, (mesh.n_verts, 1))
    rays = EmbreeRays([mesh], 2)
    try:
        totals = [sh_transfer(mesh.vertices, N, mesh.faces, albedo, rays, transfer_rays=256, bounces=b)[0]
                  for b in range(4)]
        T4, rep, M = sh_transfer(mesh.vertices, N, mesh.faces, albedo, rays, transfer_rays=256, bounces=4,
                                 keep_matrix=True)
        totals.append(T4)
    finally:
        rays.close()
    f = rep["sky_fraction"]
    assert rep["back_face_fraction"] == 0.0
    # the first pass: the opening's form factor is its share of the sphere's area (facets and noise: 1 %)
    assert f == pytest.approx(1 - faces_area.sum() / sphere.area, rel=0.03)
    assert totals[0][:, 0].mean() == pytest.approx(math.pi * C0 * f, rel=1e-5)
    per_bounce = [totals[0][:, 0].astype(np.float64)] + [totals[k][:, 0].astype(np.float64) - totals[k - 1][:, 0]
                                                         for k in range(1, 5)]
    gather = SPHERE_RHO * (1 - f)
    for k in range(1, 5):
        expected = gather * (area @ per_bounce[k - 1]) / area.sum()
        assert per_bounce[k].mean() == pytest.approx(expected, rel=5e-4), (k, per_bounce[k].mean() / expected - 1)
    T0 = totals[0].astype(np.float64)
    assert np.allclose(T4, T0 + bounced(M, T0, 4), rtol=0, atol=1e-6)


def test_noise_estimate_against_two_seeds(small_run):
    """The per-vertex noise bake reports (the spread of four stratum groups) against the noise
    measured independently: the same transfer cast twice with different seeds, whose difference
    is sqrt(2) times one estimate's noise. An upper estimate (the groups are coarser stratified
    sets than the whole), but not by much on a real scene; and the package stores it per vertex."""
    import json

    from meshprep.formats.meshio import load_mesh
    from meshprep.pipelines.bake import mean_sky_luminance

    mesh = load_mesh(small_run / "cull" / "cull.ply")
    w = mean_sky_luminance(json.loads((small_run / "sky" / "lapse.json").read_text()))
    N = vertex_normals(mesh.vertices, mesh.faces)
    rays = EmbreeRays([mesh])
    try:
        runs = [sh_transfer(mesh.vertices, N, mesh.faces, mesh.albedo, rays, 1, 64, 4, seed=s, sky=w) for s in (0, 1)]
    finally:
        rays.close()
    E = [T.astype(np.float64) @ w for T, _ in runs]
    measured = np.sqrt(np.mean((E[0] - E[1]) ** 2) / 2)
    predicted = np.sqrt(np.mean(np.concatenate([r["noise_per_vertex"] for _, r in runs]).astype(np.float64) ** 2))
    assert 0.9 * measured <= predicted <= 1.6 * measured
    rel = runs[0][1]["noise"]["relative_rms"]
    assert rel == pytest.approx(predicted / np.mean(E[0]), rel=0.1)
    # the package keeps it per vertex, per buffer, beside the shadow words
    noise = np.load(small_run / "bake" / "transfer_noise.npz")
    words = np.load(small_run / "bake" / "shadow_uint32.npz")
    assert sorted(noise.files) == sorted(words.files)
    for k in noise.files:
        assert noise[k].shape == (len(words[k]),) and np.isfinite(noise[k]).all() and noise[k].min() >= 0


def test_adaptive_rays_go_where_the_noise_is():
    """A box on a plane: the open plane's sky light is nearly exact with a few rays, the box's
    foot and sides are not. Holding half the rays back and casting them where the estimated
    noise is largest lowers the error against a 4096-ray estimate, at no more rays in all."""
    import trimesh

    from meshprep.core.mesh import concatenate

    box = trimesh.creation.box([2.0, 2.0, 2.0])
    box.apply_translation([0.0, 0.0, 1.0])
    Vb, Fb = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, 0.3)
    mesh = concatenate([_plane(60, 20.0), Mesh(Vb, Fb)])
    N = vertex_normals(mesh.vertices, mesh.faces)
    albedo = np.full((mesh.n_verts, 3), 0.5)
    w = np.array([3.5, 0.0, 1.5, 0.3])  # a sky brighter overhead
    rays = EmbreeRays([mesh])
    try:
        ref = sh_transfer(mesh.vertices, N, mesh.faces, albedo, rays, 1, 4096, 4, seed=99)[0].astype(np.float64) @ w
        (Tu, ru), (Ta, ra) = [sh_transfer(mesh.vertices, N, mesh.faces, albedo, rays, 1, 64, 4, seed=0, sky=w,
                                          adaptive=a) for a in (0.0, 0.5)]
        with pytest.raises(ValueError, match="0 to 0.75"):
            sh_transfer(mesh.vertices, N, mesh.faces, albedo, rays, 1, 64, 4, adaptive=0.8)
        with pytest.raises(ValueError, match="too few to measure the noise"):
            sh_transfer(mesh.vertices, N, mesh.faces, albedo, rays, 1, 4, 4, adaptive=0.5)
    finally:
        rays.close()
    err = [np.sqrt(np.mean((T.astype(np.float64) @ w - ref) ** 2)) for T in (Tu, Ta)]
    assert ra["transfer_rays"] <= ru["transfer_rays"]
    assert ra["noise"]["adaptive"]["vertices_refined"] > 0
    assert err[1] <= 0.85 * err[0]
    refined = ra["noise"]["adaptive"]
    assert refined["rays_left_unused"] >= 0 and 0.4 <= refined["share_held_back"] <= 0.5


def test_noise_estimate_of_an_open_plane_under_a_sloped_sky():
    """Nothing in the way, a sky brighter to one side: the light changes smoothly with
    elevation, which stratification resolves well. Groups tied to fixed places in the grid (the
    lower ring of each pair always in one group) see the slope as noise — 3.8x the noise two seeds
    measure, past the bound; groups drawn per vertex and block 2.5x (an upper estimate, within
    the bound by a small margin)."""
    mesh = _plane(30, 20.0)
    N = vertex_normals(mesh.vertices, mesh.faces)
    w = np.array([3.5, 1.2, 2.0, 0.8])
    rays = EmbreeRays([mesh])
    try:
        runs = [sh_transfer(mesh.vertices, N, mesh.faces, np.full((mesh.n_verts, 3), 0.5), rays, 1, 64, 0, seed=s,
                            sky=w) for s in (0, 1)]
    finally:
        rays.close()
    E = [T.astype(np.float64) @ w for T, _ in runs]
    measured = np.sqrt(np.mean((E[0] - E[1]) ** 2) / 2)
    predicted = np.sqrt(np.mean(np.concatenate([r["noise_per_vertex"] for _, r in runs]).astype(np.float64) ** 2))
    assert measured > 0 and measured <= predicted <= 3.0 * measured


def test_stratum_groups_give_each_group_one_stratum_a_block(rng):
    """Every 2 x 2 block of the grid gives each of the four groups one stratum, in an order that
    varies from vertex to vertex and block to block; a vertex's groups depend on its key alone
    (so blocks of any size, on any worker, draw the same)."""
    from meshprep.bake.transfer import stratum_groups

    keys = rng.integers(0, 2 ** 63, 500, dtype=np.uint64)
    for s in (2, 3, 4, 7, 8):
        g = stratum_groups(keys, s * s).reshape(-1, s, s)
        h = s // 2 * 2
        blocks = g[:, :h, :h].reshape(-1, h // 2, 2, h // 2, 2).transpose(0, 1, 3, 2, 4).reshape(len(keys), -1, 4)
        assert (np.sort(blocks, axis=2) == np.arange(4)).all()
        assert len({tuple(b) for b in blocks.reshape(-1, 4)}) == 24  # every order is drawn
        assert g.min() >= 0 and g.max() <= 3
        assert np.array_equal(stratum_groups(keys[100:200], s * s), stratum_groups(keys, s * s)[100:200])
    assert (stratum_groups(keys, 1) == 0).all()


def test_noise_of_unequal_groups_is_the_spread_of_the_weighted_sum(rng):
    """Groups of 1, 2, 2 and 4 rays (an odd grid's leftovers): over many draws of independent
    rays, the estimate's mean variance is the true variance of the sum (a per-ray variance over
    the rays), not the unweighted groups' spread."""
    from scipy import sparse

    from meshprep.bake.transfer import transfer_noise

    counts = np.array([1, 2, 2, 4])
    R, trials = counts.sum(), 40_000
    group = np.repeat(np.arange(4), counts)
    f = rng.random((trials, R)) < 0.3  # each ray sees the sky with probability 0.3
    X = np.stack([f[:, group == g].sum(axis=1) for g in range(4)], axis=1) / R  # each group's part of the mean
    share = np.broadcast_to(counts / R, (trials, 4))
    est = transfer_noise(X[:, :, None], sparse.csr_matrix((trials * 4, 1)), np.zeros((1, 1)), np.ones(1), share)
    true_var = 0.3 * 0.7 / R
    assert np.mean(est ** 2) == pytest.approx(true_var, rel=0.03)
    assert np.var(X.sum(axis=1)) == pytest.approx(true_var, rel=0.03)
