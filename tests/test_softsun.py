"""A soft sun (meshprep/bake/softsun.py, bake --sun-samples): the disc's sample pattern,
the penumbra behind a wall against the analytic one, the runtimes' decoding (numpy,
compiled, GLSL), and the bake command's package."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from test_cull import cube_walls, grid

from meshprep.bake import softsun
from meshprep.bake.shadows import decode_float23, pack_float23, shadow_bits
from meshprep.core.rays import EmbreeRays
from meshprep.pipelines.bake import _sun_shadows
from meshprep.runtime.evaluate import (
    evaluate,
    evaluate_reference,
    shadow_state,
    step_constants,
)
from meshprep.runtime.shaders import HEADERS

H = 3.0
#: the sun's mean apparent radius: 959.63 arcsec at 1 au (Allen's Astrophysical Quantities, 4th ed.,
#: 14.7), a diameter of 0.533 deg (0.524 to 0.542 over the year) — the literature's, not the code's
R = math.radians(959.63 / 3600)
ELEVATIONS = (15.0, 30.0, 50.0)


def south(elevation_deg):
    e = math.radians(elevation_deg)
    return np.array([0.0, -math.cos(e), math.sin(e)])


def test_the_disc_pattern_is_even_and_centred():
    for k in (4, 16, 64):
        o = softsun.disc_offsets(k)
        r = np.hypot(o[:, 0], o[:, 1])
        assert r.max() < R and abs(o.mean(axis=0)).max() < 0.15 * R
        assert abs((r < R / math.sqrt(2)).mean() - 0.5) <= 1 / k + 1e-9  # area-uniform: half inside R/sqrt(2)
    d = softsun.disc_directions(np.array([south(30.0), [0.0, 0.0, 1.0]]), 16)
    assert d.shape == (16, 2, 3) and np.allclose(np.linalg.norm(d, axis=2), 1)
    angle = np.degrees(np.arccos(np.clip(d @ np.array([south(30.0), [0.0, 0.0, 1.0]]).T, -1, 1)))
    assert angle[:, 0, 0].max() < math.degrees(R) and angle[:, 1, 1].max() < math.degrees(R)
    assert angle[:, 0, 0].max() > 0.8 * math.degrees(R)  # the pattern fills the disc: not a smaller sun


def test_the_edge_share_is_a_disc_segment():
    assert softsun.edge_share(-1) == 1 and softsun.edge_share(1) == 0 and abs(softsun.edge_share(0) - 0.5) < 1e-15
    rng = np.random.default_rng(1)  # against points drawn in the unit disc
    p = rng.uniform(-1, 1, (400_000, 2))
    p = p[np.hypot(p[:, 0], p[:, 1]) < 1]
    for x in (-0.7, -0.2, 0.3, 0.8):
        assert abs(softsun.edge_share(x) - (p[:, 1] > x).mean()) < 0.005


@pytest.fixture(scope="module")
def penumbra():
    """A 3 m wall along x (y in [-0.2, 0]) and a strip of ground points north of it at 5 mm
    spacing, the sun due south at three elevations, 64 rays a vertex and step."""
    wall, _ = cube_walls([-1000, -0.2, 0], [1000, 0, H], 2)
    y = np.arange(0.5, 14.0, 0.005)
    V = np.stack([np.zeros_like(y), y, np.zeros_like(y)], axis=1)
    N = np.tile([0.0, 0.0, 1.0], (len(y), 1))
    rays = EmbreeRays([wall], 2)
    steps = np.array([south(e) for e in ELEVATIONS])
    bits, rep, soft = _sun_shadows(lambda d: shadow_bits(V, N, d, rays), steps, 64)
    rays.close()
    return {"y": y, "bits": bits, "soft": soft, "report": rep, "offset": rep["ray_offset_m"]}


def analytic_share(y, elevation_deg, offset):
    """The visible share of the disc from a ground point (its ray origin ``offset`` above it):
    the wall's top edge at elevation atan((H - offset) / y), the disc's centre at the sun's."""
    edge = np.arctan((H - offset) / y)
    return softsun.edge_share((edge - math.radians(elevation_deg)) / R)


def test_the_penumbra_behind_a_wall_is_the_analytic_one(penumbra):
    """Levels equal round(3 f) of the analytic visible share f, except within 0.15 of a level
    boundary; the band of partial levels is as wide as the analytic band of 1/6 < f < 5/6."""
    p = penumbra
    share = softsun.visible_share(p["bits"], p["soft"])
    assert p["report"]["soft_sun"]["samples"] == 64 and p["report"]["shadow_rays"] > 64 * len(p["y"])
    for j, e in enumerate(ELEVATIONS):
        f = analytic_share(p["y"], e, p["offset"])
        want = np.floor(3 * f + 0.5) / 3
        clear = np.abs(3 * f - np.floor(3 * f) - 0.5) > 0.15
        assert np.array_equal(np.abs(share[:, j] - want)[clear] < 1e-6, np.ones(clear.sum(), bool)), e
        partial = (share[:, j] > 0) & (share[:, j] < 1)
        measured = np.ptp(p["y"][partial]) + 0.005
        band = (f > 1 / 6) & (f < 5 / 6)
        analytic = np.ptp(p["y"][band]) + 0.005
        # the whole penumbra (0 < f < 1): H (cot(e - r) - cot(e + r)), about 2 H r / sin^2 e
        full = (H - p["offset"]) * (1 / math.tan(math.radians(e) - R) - 1 / math.tan(math.radians(e) + R))
        assert abs(measured - analytic) <= 0.015 + 0.1 * analytic, (e, measured, analytic)
        assert analytic < full and measured > 0.4 * full, (e, measured, full)
        # the hard bit is "at least half of the disc": the centre ray's shadow edge
        assert np.array_equal(p["bits"][:, j], share[:, j] >= 0.5)


def soft_arrays(rng, n=3000, steps=24):
    level = rng.integers(0, 4, (n, steps))
    hard, soft = softsun.planes(level)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    pad = lambda w: np.hstack([w, np.zeros((n, 4 - w.shape[1]), np.float32)])  # noqa: E731
    return {"level": level, "mask": pad(pack_float23(hard)), "soft": pad(pack_float23(soft)),
            "albedo": rng.uniform(0.1, 0.9, (n, 3)).astype(np.float32), "normal": normals.astype(np.float32),
            "transfer": rng.uniform(0.0, 0.6, (n, 4)).astype(np.float32)}


def test_the_runtimes_decode_the_share(rng):
    """numpy, compiled and GLSL: the decoded state is level / 3 at every step, and the
    colours agree; a continuous package with a soft sun blends between the steps' shares."""
    from test_shadowtimes import day_lapse

    from meshprep.runtime.renderer import BakedPackage, Renderer

    A = soft_arrays(rng)
    lapse = day_lapse(n_steps=24)
    n = len(A["mask"])
    t12 = np.zeros((n, 12), np.float32)
    t12[:, :4] = A["transfer"]
    V = rng.uniform(-5, 5, (n, 3))
    pkg = BakedPackage([{"name": "b0", "indices": np.arange(n - n % 3).reshape(-1, 3), "position": V,
                         "normal": A["normal"], "albedo": A["albedo"], "mask": A["mask"], "transfer": t12,
                         "texture": None, "times": None, "soft": A["soft"]}], lapse, ".")
    assert pkg.soft and not pkg.continuous
    r = Renderer(pkg, (32, 24), shadows="baked")  # the vertex shader alone: no map to draw
    try:
        for k in (0, 9, 30, 47):
            c = step_constants(lapse["entries"][k], stops=-3.0)
            state = shadow_state(A["mask"], None, c, A["soft"])
            assert np.abs(state - A["level"][:, c.step] / 3).max() < 1e-6
            ref = evaluate_reference(A["albedo"], A["normal"], A["mask"], A["transfer"], c, soft=A["soft"])
            out = evaluate(A["albedo"], A["normal"], A["mask"], A["transfer"], c, soft=A["soft"])
            assert np.abs(out - ref).max() < 1e-4, k
            for dialect in HEADERS:  # the renderer's GLSL 3.30 and the web viewer's GLSL ES text
                assert np.abs(r.vertex_colours(c, dialect) - ref).max() < 2e-3, (k, dialect)
            plain = evaluate_reference(A["albedo"], A["normal"], A["mask"], A["transfer"], c)
            assert np.abs(plain - ref).max() > 0.05  # the share, not the bit, is drawn
    finally:
        r.release()
    # with continuous shadows: between steps t and t + 1 the share of t, then of t + 1 — at the
    # stored change where the hard bit changes, at the middle of the step where only the share does
    from meshprep.bake import shadowtimes as st

    hard = A["level"] >= 2
    v, t = np.nonzero(hard[:, 1:] != hard[:, :-1])
    part = rng.integers(0, st.subdivisions(24), len(v))
    times, _ = st.pack(n, v, t, part, st.subdivisions(24))
    pkg.buffers[0]["times"] = times
    assert pkg.continuous
    r = Renderer(pkg, (32, 24), shadows="baked")  # the vertex shader alone: no map to draw
    try:
        for p in (5.5, 17.2, 30.9):
            c = pkg.constants(p, stops=-3.0)
            state = shadow_state(A["mask"], times, c, A["soft"])
            a, b = A["level"][:, c.step] / 3, A["level"][:, c.step + 1] / 3
            codes = st.unpack(times)
            mine = codes // st.subdivisions(24) == c.step
            change = np.where(mine.any(axis=1), (codes.max(axis=1, where=mine, initial=0) % st.subdivisions(24) + 0.5)
                              / st.subdivisions(24), 0.5)
            assert np.abs(state - np.where(c.fraction >= change, b, a)).max() < 1e-6
            ref = evaluate_reference(A["albedo"], A["normal"], A["mask"], A["transfer"], c, times=times, soft=A["soft"])
            out = evaluate(A["albedo"], A["normal"], A["mask"], A["transfer"], c, times=times, soft=A["soft"])
            assert np.abs(out - ref).max() < 1e-4, p
            for dialect in HEADERS:
                assert np.abs(r.vertex_colours(c, dialect) - ref).max() < 2e-3, (p, dialect)
    finally:
        r.release()


def test_bake_sun_samples_writes_the_second_plane(small_scene, tmp_path):
    """`bake --sun-samples 8`: _SHADOWSOFT beside the mask; the levels decoded from the file
    match the report's counts; the hard bits agree with the centre ray's bits (the one-ray
    bake) except in the penumbra, a small share of the vertex-steps."""
    out, _ = small_scene
    chunk = max((out / "temple").glob("*.ply"), key=lambda p: p.stat().st_size)
    runs = {}
    for k in (1, 8):
        r = subprocess.run([sys.executable, "-m", "meshprep", "bake", str(chunk), "--scene", str(out / "scene.toml"),
                            "-o", str(tmp_path / f"b{k}"), "--rays", "8", "--bounces", "0", "--sun-samples", str(k),
                            "--report", str(tmp_path / f"r{k}.json")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        runs[k] = json.loads((tmp_path / f"r{k}.json").read_text())
    from meshprep.formats.gltf import read_glb

    def planes(folder, name):
        return np.concatenate([np.asarray(m["attributes"][name], np.float32) for m in read_glb(folder / "baked.glb")
                               if name in m["attributes"]] or [np.zeros((0, 4), np.float32)])

    assert len(planes(tmp_path / "b1", "_SHADOWSOFT")) == 0 and "soft_sun" not in runs[1]
    hard8, soft8, hard1 = planes(tmp_path / "b8", "_SHADOWMASK"), planes(tmp_path / "b8", "_SHADOWSOFT"), \
        planes(tmp_path / "b1", "_SHADOWMASK")
    steps = runs[8]["shadow_steps"]
    h = np.stack([decode_float23(hard8, t) for t in range(steps)], 1)
    e = np.stack([decode_float23(soft8, t) for t in range(steps)], 1)
    c = np.stack([decode_float23(hard1, t) for t in range(steps)], 1)
    level = np.where(h > 0, 3 - e, e).astype(int)
    # vertices duplicated across buffers count once a buffer here: compare shares, not counts
    counts = np.bincount(level.ravel(), minlength=4)
    rep = runs[8]["soft_sun"]["vertex_steps_per_level"]
    assert np.allclose(counts / counts.sum(), np.array(rep) / sum(rep), atol=0.01)
    assert 0 < (counts[1] + counts[2]) < 0.05 * counts.sum()
    lit = c > 0
    assert (lit != (h > 0)).mean() < 0.01
    assert runs[8]["shadow_rays"] > 7 * runs[1]["shadow_rays"]
