import json

import numpy as np
import pytest
from conftest import shared
from hypothesis import given, settings
from hypothesis import strategies as st

from meshprep.core.geometry import (
    boundary_edges,
    closest_point_on_triangles,
    triangles_intersect,
    unique_edges,
)
from meshprep.core.mesh import Mesh, concatenate
from meshprep.formats.meshio import load_mesh
from meshprep.split.repair import (
    cover_pairs,
    duplicate_faces,
    intersecting_pairs,
    scan_resolution,
    split_filler,
    subdivide,
)


def pymeshlab_self_intersections(mesh):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(mesh.vertices, mesh.faces))
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().selected_face_number()


def _no_t_junctions(mesh):
    """No vertex lies in the interior of an edge it is not an end of (brute force, small meshes)."""
    E, _ = unique_edges(mesh.faces)
    a, b = mesh.vertices[E[:, 0]], mesh.vertices[E[:, 1]]
    for v in range(mesh.n_verts):
        p = mesh.vertices[v]
        ab = b - a
        t = np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab)
        d = np.linalg.norm(a + t[:, None] * ab - p, axis=1)
        inner = (t > 1e-9) & (t < 1 - 1e-9) & (d < 1e-9) & (E[:, 0] != v) & (E[:, 1] != v)
        if inner.any():
            return False
    return True


def test_subdivide_tetrahedron_exact():
    V = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 4]], float)
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    mesh = Mesh(V, F)
    fine, src, it = subdivide(mesh, 1.0)
    E, _ = unique_edges(fine.faces)
    assert np.linalg.norm(fine.vertices[E[:, 0]] - fine.vertices[E[:, 1]], axis=1).max() <= 1.0
    assert len(boundary_edges(fine.faces)) == 0  # still closed: conforming
    assert np.allclose(fine.vertices[:4], V)  # no vertex moves
    # the surface is unchanged: per source face, areas add up and normals agree
    for f in range(4):
        mine = fine.faces[src == f]
        assert fine.face_areas()[src == f].sum() == pytest.approx(mesh.face_areas()[f])
        n = np.cross(*(fine.vertices[mine[:, k]] - fine.vertices[mine[:, 0]] for k in (1, 2)))
        n0 = np.cross(V[F[f, 1]] - V[F[f, 0]], V[F[f, 2]] - V[F[f, 0]])
        assert np.all(n @ n0 > 0)
    assert _no_t_junctions(fine)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.05, 0.6))
def test_subdivide_random_meshes_conforming(seed, max_edge):
    rng = np.random.default_rng(seed)
    import trimesh

    base = trimesh.creation.icosphere(subdivisions=0, radius=1.0)
    V = base.vertices * rng.uniform(0.5, 2.0, 3)
    fine, src, _ = subdivide(Mesh(V, base.faces), max_edge)
    E, _ = unique_edges(fine.faces)
    assert np.linalg.norm(fine.vertices[E[:, 0]] - fine.vertices[E[:, 1]], axis=1).max() <= max_edge + 1e-12
    assert len(boundary_edges(fine.faces)) == 0
    assert fine.face_areas().sum() == pytest.approx(Mesh(V, base.faces).face_areas().sum())


def test_triangle_intersection_cases():
    A = np.array([[[0, 0, 0], [2, 0, 0], [0, 2, 0]]], float)
    crossing = np.array([[[0.5, 0.5, -1], [0.5, 0.5, 1], [1.5, 1.5, 0.5]]], float)
    apart = crossing + [0, 0, 5]
    touching_edge = np.array([[[2, 0, 0], [0, 2, 0], [2, 2, 1]]], float)
    coplanar_overlap = np.array([[[0.5, 0.5, 0], [3, 0.5, 0], [0.5, 3, 0]]], float)
    coplanar_apart = coplanar_overlap + [5, 0, 0]
    assert triangles_intersect(A, crossing)[0]
    assert not triangles_intersect(A, apart)[0]
    assert not triangles_intersect(A, touching_edge)[0]
    assert triangles_intersect(A, coplanar_overlap)[0]
    assert not triangles_intersect(A, coplanar_apart)[0]
    assert triangles_intersect(A, A)[0]


def test_closest_point_matches_brute_force(rng):
    tri = rng.normal(size=(200, 3, 3))
    p = rng.normal(size=(200, 3)) * 2
    q = closest_point_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])
    # brute force: dense barycentric samples
    s = np.linspace(0, 1, 81)
    U, W = np.meshgrid(s, s)
    ok = U + W <= 1
    bary = np.stack([1 - U[ok] - W[ok], U[ok], W[ok]], 1)  # (k, 3)
    pts = np.einsum("kj,njd->nkd", bary, tri)
    brute = np.linalg.norm(pts - p[:, None], axis=2).min(1)
    mine = np.linalg.norm(q - p, axis=1)
    assert np.all(mine <= brute + 1e-12) and np.all(brute - mine < 0.05)


def test_cover_pairs_is_a_cover():
    pairs = np.array([[0, 1], [0, 2], [0, 3], [4, 5]])
    removed = set(cover_pairs(pairs, np.ones(6)).tolist())
    assert removed & {0} and (removed & {4, 5}) and all(a in removed or b in removed for a, b in pairs)
    assert len(removed) == 2


@pytest.mark.parametrize("name", ["self_intersectA.obj", "self_intersectB.obj"])
def test_self_intersecting_meshes_repaired(name):
    mesh = load_mesh(shared("meshes", name))
    assert pymeshlab_self_intersections(mesh) > 0
    before = mesh.vertices.copy()
    out, face_src, vert_map, labels, rep = split_filler(mesh, 0.05)
    assert np.array_equal(mesh.vertices, before)  # the input is not modified
    assert rep["intersecting_pairs"] > 0 and rep["intersecting_pairs_after"] == 0
    assert len(intersecting_pairs(out.vertices, out.faces)) == 0
    assert pymeshlab_self_intersections(out) == 0  # independent check
    E, _ = unique_edges(out.faces)
    assert np.linalg.norm(out.vertices[E[:, 0]] - out.vertices[E[:, 1]], axis=1).max() <= 0.05
    assert rep["intersection_area_m2"] < 0.02 * rep["area_in_m2"]
    # index maps: output faces lie on their source faces
    tri = out.triangles().mean(1)
    src = mesh.triangles()[face_src]
    n = np.cross(src[:, 1] - src[:, 0], src[:, 2] - src[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", tri - src[:, 0], n)).max() < 1e-9
    kept = vert_map >= 0
    assert np.allclose(out.vertices[vert_map[kept]], mesh.vertices[kept])


def test_synthetic_filler_repaired_against_the_scan(small_scene):
    from meshprep.formats.manifest import load_scene

    out_dir, _ = small_scene
    scene = load_scene(out_dir / "scene.toml")
    scan = concatenate([load_mesh(p) for p in scene.model.chunks])
    filler = load_mesh(scene.model.filler)
    h = scan_resolution([scan])
    assert 0.3 < h < 0.8
    assert pymeshlab_self_intersections(filler) > 0
    out, face_src, _, labels, rep = split_filler(filler, h, scan)
    assert rep["intersecting_pairs_after"] == 0 and pymeshlab_self_intersections(out) == 0
    E, _ = unique_edges(out.faces)
    assert np.linalg.norm(out.vertices[E[:, 0]] - out.vertices[E[:, 1]], axis=1).max() <= h
    facts = json.loads((out_dir / "truth" / "scene.json").read_text())
    names, truth = facts["filler"]["labels"], np.array(facts["filler"]["face_label"])
    kind = truth[face_src]
    assert not np.any(kind == names.index("buried_block"))  # buried: all gone
    assert not np.any(kind == names.index("duplicate"))
    blocks = np.isin(truth[face_src], [names.index("intersecting_block")])
    assert blocks.sum() > 1000  # the blocks themselves stay, less their intersection and their bases
    assert rep["duplicate_faces_removed"] == 2
    # patch faces left are off the scanned surface: they cover holes
    from meshprep.split.repair import ScanSurface

    patches = out.triangles()[kind == names.index("hole_patch")]
    surface = ScanSurface(scan)
    corners = surface.distance(patches.reshape(-1, 3)).reshape(-1, 3)
    centroid = surface.distance(patches.mean(axis=1))
    tol = rep["scan_tolerance_m"]
    assert len(patches) > 0 and not np.any((corners.max(axis=1) <= tol) & (centroid <= tol))
    assert rep["on_scan_removed"] > 0 and rep["inside_scan_removed"] > 0


def test_the_scan_in_groups_of_chunks_answers_as_the_joined_scan(small_scene):
    """split reads the scan a group of chunks at a time (ChunkedScan): the same distances
    wherever they decide (within the tolerance), the same first hits, the same repair as
    against the joined scan, with the groups a few chunks each; its box culling of rays and
    points is what lets a group be skipped, so a cull that drops a needed group shows here."""
    from meshprep.formats.manifest import load_scene
    from meshprep.split.repair import INSIDE_DIRECTIONS, ChunkedScan, ScanSurface

    out_dir, _ = small_scene
    scene = load_scene(out_dir / "scene.toml")
    chunks = [load_mesh(p) for p in scene.model.chunks]
    joined = concatenate(chunks)
    filler = load_mesh(scene.model.filler)
    h = scan_resolution([joined])
    grouped = ChunkedScan(chunks, group_faces=max(m.n_faces for m in chunks))
    assert len(grouped.groups) >= 4 and grouped.resolution() == h
    # points near the scan and far from it; rays from around the model in every direction
    rng = np.random.default_rng(7)
    lo, hi = joined.bounds()
    on = joined.triangles()[rng.integers(0, joined.n_faces, 3000)].mean(axis=1) + rng.normal(0, 0.4 * h, (3000, 3))
    points = np.concatenate([on, rng.uniform(lo - 1, hi + 1, (3000, 3))])
    dirs = INSIDE_DIRECTIONS / np.linalg.norm(INSIDE_DIRECTIONS, axis=1)[:, None]
    surface = ScanSurface(joined)
    try:
        d0, hit0, back0 = surface.query(points, h, points, dirs)
    finally:
        surface.close()
    d1, hit1, back1 = grouped.query(points, h, points, dirs)
    near = d0 <= h
    assert near.sum() > 2000 and (~near).sum() > 1000
    assert np.array_equal(d1[near], d0[near]) and np.all(d1[~near] > h)
    assert hit0.sum() > 10_000 and np.array_equal(hit1, hit0) and np.array_equal(back1, back0)
    # several groups answer: the groups' hits are not one group's
    assert sum(q["rays"] > 0 for q in grouped.group_queries) >= 3
    a = split_filler(filler, h, joined)
    b = split_filler(filler, h, grouped)
    assert np.array_equal(a[3], b[3]) and np.array_equal(a[0].faces, b[0].faces)
    assert b[4]["scan_groups"]["groups"] == len(grouped.groups)


def test_duplicate_faces_either_winding():
    F = np.array([[0, 1, 2], [2, 1, 0], [1, 2, 0], [0, 1, 3]])
    assert duplicate_faces(F).tolist() == [False, True, True, False]


def test_split_cli(small_scene, tmp_path):
    import subprocess
    import sys

    out_dir, _ = small_scene
    chunks = sorted(str(p) for p in (out_dir / "temple").glob("*.ply"))
    r = subprocess.run([sys.executable, "-m", "meshprep", "split", str(out_dir / "filler.ply"), "-o",
                        str(tmp_path / "f.ply"), "--report", str(tmp_path / "r.json"), "--picture",
                        str(tmp_path / "f.png"), "--scan", *chunks], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["stage"] == "split" and rep["intersecting_pairs_after"] == 0 and "min_angle_histogram" in rep
    assert (tmp_path / "f.png").stat().st_size > 10_000
    bad = subprocess.run([sys.executable, "-m", "meshprep", "split", str(out_dir / "filler.ply"), "-o",
                          str(tmp_path / "g.ply")], capture_output=True, text=True)
    assert bad.returncode == 2 and "--max-edge" in bad.stderr and not (tmp_path / "g.ply").exists()
