import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from meshprep.bake.shadows import (
    BITS_PER_FLOAT,
    decode_float23,
    pack_float23,
    pack_uint32,
    shadow_bits,
)
from meshprep.core.mesh import Mesh
from meshprep.core.rays import EmbreeRays, NumpyRays


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**23 - 1), st.integers(0, 22))
def test_float23_decodes_every_bit_exactly(word, bit):
    bits = np.array([[(word >> b) & 1 for b in range(23)]], bool)
    words = pack_float23(bits)
    assert words.dtype == np.float32 and float(words[0, 0]) == word  # exact in float32
    assert decode_float23(words, bit)[0] == ((word >> bit) & 1)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=200))
def test_packings_round_trip(steps):
    bits = np.array([steps, steps[::-1]], bool)
    f = pack_float23(bits)
    u = pack_uint32(bits)
    assert f.shape[1] == -(-len(steps) // BITS_PER_FLOAT) and u.shape[1] == -(-len(steps) // 32)
    for t in range(len(steps)):
        assert np.array_equal(decode_float23(f, t).astype(bool), bits[:, t])
        assert np.array_equal(((u[:, t // 32] >> np.uint32(t % 32)) & 1).astype(bool), bits[:, t])


def test_seed_layout_92_steps_in_one_vec4():
    bits = np.ones((3, 92), bool)
    assert pack_float23(bits).shape == (3, 4)
    assert np.all(pack_float23(bits) == 2**23 - 1)


def _ground_and_block():
    s = np.linspace(-5, 5, 11)
    X, Y = np.meshgrid(s, s)
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    idx = np.arange(121).reshape(11, 11)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    ground = Mesh(V, F)
    import trimesh

    box = trimesh.creation.box(extents=(2, 2, 2))
    block = Mesh(box.vertices + [0, 0, 3], box.faces)  # floats 2..4 m above the centre
    return ground, block


@pytest.mark.parametrize("backend", [EmbreeRays, NumpyRays])
def test_shadow_bits_analytic(backend):
    ground, block = _ground_and_block()
    rays = backend([ground, block])
    normals = np.tile([0.0, 0.0, 1.0], (ground.n_verts, 1))
    sun = np.array([[0, 0, 1.0], [0.6, 0, 0.8], [0, 0, -1.0], [1.0, 0, 0]])  # zenith, 53 deg, down, horizon
    bits, rep = shadow_bits(ground.vertices, normals, sun, rays)
    r = np.hypot(ground.vertices[:, 0], ground.vertices[:, 1])
    under = (np.abs(ground.vertices[:, 0]) < 0.999) & (np.abs(ground.vertices[:, 1]) < 0.999)
    assert not bits[under, 0].any() and bits[~under & (r > 1.5), 0].all()
    # sun at 53 deg from the east: the shadow falls to the west, offset by 3 * tan(36.9 deg) = 2.25 m
    x, y = ground.vertices[:, 0], ground.vertices[:, 1]
    assert not bits[(x == -2) & (y == 0), 1] and bits[(x == 2) & (y == 0), 1]
    assert not bits[:, 2].any() and not bits[:, 3].any()  # sun down; at the horizon n.l = 0
    assert rep["skipped_sun_down"] == 2 * ground.n_verts and rep["skipped_facing_away"] == 0
    assert rep["shadow_rays"] == 2 * ground.n_verts


def test_embree_matches_numpy_reference(rng):
    ground, block = _ground_and_block()
    o = rng.uniform(-4, 4, (300, 3)) + [0, 0, 1.5]
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = EmbreeRays([ground, block]).first_hits(o, d)
    b = NumpyRays([ground, block]).first_hits(o, d)
    assert np.array_equal(a["hit"], b["hit"])
    both = a["hit"]
    assert np.array_equal(a["geom"][both], b["geom"][both]) and np.array_equal(a["prim"][both], b["prim"][both])
    assert np.allclose(a["t"][both], b["t"][both], atol=1e-4)


def test_georeferenced_offset_keeps_precision():
    ground, block = _ground_and_block()
    shift = np.array([4.2e6, 4.5e5, 0.0])
    normals = np.tile([0.0, 0.0, 1.0], (ground.n_verts, 1))
    sun = np.array([[0, 0, 1.0], [0.6, 0, 0.8]])
    a, _ = shadow_bits(ground.vertices, normals, sun, EmbreeRays([ground, block]))
    g2, b2 = Mesh(ground.vertices + shift, ground.faces), Mesh(block.vertices + shift, block.faces)
    b, _ = shadow_bits(g2.vertices, normals, sun, EmbreeRays([g2, b2]))
    assert np.array_equal(a, b)
