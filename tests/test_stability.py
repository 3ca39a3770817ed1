"""Numerical stability: georeferenced offsets, a grazing sun, float32 against float64,
degenerate triangles, very small and very large scenes."""

import numpy as np
import pytest
from test_cull import BOX, cube_walls, grid, small_window

from meshprep.bake.shadows import shadow_bits
from meshprep.core.mesh import Mesh, concatenate
from meshprep.core.rays import EmbreeRays
from meshprep.core.room import RoomBox, Window
from meshprep.cull import cull

UTM = np.array([4.2e6, 4.5e5, 0.0])  # a UTM-sized offset


def small_model(small_scene):
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.artefacts import load_scene_meshes

    folder, _ = small_scene
    scene = load_scene(folder / "scene.toml")
    chunks, ground, _ = load_scene_meshes(scene)
    return scene, chunks, ground


def moved(scene, offset):
    box = RoomBox(scene.room.min + offset, scene.room.max + offset)
    return box, [Window(w.origin + offset, w.u, w.v, w.pixels, w.name) for w in scene.windows]


def test_cull_faces_survive_a_utm_offset(small_scene):
    scene, chunks, ground = small_model(small_scene)
    mesh = concatenate([chunks, ground])
    a = cull(mesh, scene.room, scene.windows, random_rays=500_000, seed=4)
    box, windows = moved(scene, UTM)
    b = cull(Mesh(mesh.vertices + UTM, mesh.faces), box, windows, random_rays=500_000, seed=4)
    differ = int((a.kept != b.kept).sum())
    # tolerance: 1 face in 10^4 (float rounding of the shifted frame can tip a grazing ray)
    assert differ <= 1e-4 * mesh.n_faces, differ
    assert (a.removed_by[a.removed_by < 2] == b.removed_by[a.removed_by < 2]).all()  # exact passes: identical


def test_shadow_masks_survive_a_utm_offset(small_scene):
    from meshprep.core.normals import vertex_normals

    _, chunks, ground = small_model(small_scene)
    N = vertex_normals(chunks.vertices, chunks.faces)
    el = np.radians([5.0, 30.0, 70.0])
    az = np.radians([80.0, 160.0, 250.0])
    L = np.stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)], 1)
    a, _ = shadow_bits(chunks.vertices, N, L, EmbreeRays([chunks, ground]))
    shifted = [Mesh(m.vertices + UTM, m.faces) for m in (chunks, ground)]
    b, _ = shadow_bits(chunks.vertices + UTM, N, L, EmbreeRays(shifted))
    assert (a != b).mean() <= 1e-4, int((a != b).sum())


def test_grazing_sun_shadow_length_is_analytic():
    # flat ground, a 0.2 m high wall along y at x = 0, the sun in the west at 0.5 degrees
    ground = grid([0.05, -5, 0], [40, 0, 0], [0, 10, 0], 400, 20)  # 0.1 m cells, normal +z
    wall = grid([0, -20, 0], [0, 40, 0], [0, 0, 0.2], 4, 1)
    wall.faces = wall.faces[:, ::-1].copy()  # face the sun (-x)
    el = np.radians(0.5)
    sun = np.array([[-np.cos(el), 0.0, np.sin(el)]])
    N = np.tile([0.0, 0.0, 1.0], (ground.n_verts, 1))
    bits, rep = shadow_bits(ground.vertices, N, sun, EmbreeRays([ground, wall]))
    x = ground.vertices[:, 0]
    length = 0.2 / np.tan(el)  # 22.9 m
    lit = bits[:, 0]
    assert not lit[(x > 0.2) & (x < length - 0.2)].any()  # in the wall's shadow
    assert lit[x > length + 0.2].all()  # beyond it: the flat ground does not shadow itself
    assert rep["ray_offset_m"] > 0


def test_float32_evaluator_against_float64_reference(rng):
    from test_runtime import lapse, random_vertices

    from meshprep.runtime.evaluate import evaluate, evaluate_reference, step_constants

    v = random_vertices(rng, 20000)
    worst = 0.0
    for e in lapse()["entries"]:
        c = step_constants(e)
        worst = max(worst, float(np.abs(evaluate(v["albedo"], v["normal"], v["mask"], v["transfer"], c)
                                        - evaluate_reference(v["albedo"], v["normal"], v["mask"], v["transfer"], c)).max()))
    assert worst < 1e-4  # float32 arithmetic and the sRGB table: far under 1/255


def test_degenerate_triangles_change_nothing_else():
    walls, _ = cube_walls([5, -4, -3], [9, 4, 5], 16)
    a = cull(walls, BOX, [small_window()], random_rays=200_000, ring=0, seed=2)
    # add slivers: a repeated corner, three collinear points, a zero-area face on the front wall
    V = np.vstack([walls.vertices, [[5.0, 0.0, 1.0], [5.0, 0.5, 1.0], [5.0, 1.0, 1.0]]])
    n = len(walls.vertices)
    extra = np.array([[0, 0, 1], [n, n + 1, n + 2], [n, n, n + 1]])
    b = cull(Mesh(V, np.vstack([walls.faces, extra])), BOX, [small_window()], random_rays=200_000, ring=0, seed=2)
    assert np.array_equal(a.kept, b.kept[:walls.n_faces])
    assert not b.kept[walls.n_faces:].any()  # nothing to see on a face without area


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_very_small_and_very_large_scenes_cull_alike(scale):
    walls, _ = cube_walls([5, -4, -3], [9, 4, 5], 16)
    w = small_window()
    a = cull(walls, BOX, [w], random_rays=200_000, ring=0, seed=1)
    box = RoomBox(BOX.min * scale, BOX.max * scale)
    ws = Window(w.origin * scale, w.u * scale, w.v * scale, w.pixels, w.name)
    b = cull(Mesh(walls.vertices * scale, walls.faces), box, [ws], random_rays=200_000, ring=0, seed=1)
    assert np.array_equal(a.kept, b.kept) and np.array_equal(a.removed_by, b.removed_by)
