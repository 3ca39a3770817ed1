"""Continuous shadows (meshprep/bake/shadowtimes.py): the change times found by bisection
against an analytic wall shadow and against dense rays; the codes' packing; the runtime's
state between steps (numpy, compiled, GLSL) against the analytic shadow."""

import numpy as np
import pytest
from test_cull import cube_walls, grid

from meshprep.bake import shadowtimes as st
from meshprep.bake.shadows import pack_float23, shadow_bits
from meshprep.core.rays import EmbreeRays
from meshprep.runtime.evaluate import (
    constants_at,
    evaluate,
    evaluate_reference,
    shadow_state,
)
from meshprep.runtime.shaders import HEADERS

WALL_H = 3.0
STEPS = 24


def day_lapse(n_steps=STEPS, per=2):
    """A lapse table on an analytic sun path: azimuth east to west through south, elevation a
    sine arc up to 55 deg, the entries evenly over 06:00-18:00."""
    hours = np.linspace(6.0, 18.0, n_steps * per)
    entries = []
    for k, h in enumerate(hours):
        u = (h - 6.0) / 12.0
        az, el = np.radians(90 + 180 * u), np.radians(0.5 + 55 * np.sin(np.pi * u))
        m = int(round(h * 60))
        entries.append({"index": k, "time_local": f"2026-06-21T{m // 60:02d}:{m % 60:02d}:00+02:00",
                        "shadow_step": k // per,
                        "sun_direction_enu": [np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)],
                        "sun_elevation_deg": float(np.degrees(el)), "sun_irradiance_rgb": [60.0, 55.0, 48.0],
                        "sky_sh_rgb": [[9.0, 10.0, 12.0], [0.5, 0.6, 0.9], [2.0, 2.2, 3.0], [0.4, 0.5, 0.8]],
                        "exposure_stops": -4.0 - 0.01 * k})
    return {"entries": entries, "sky_per_step": per, "shadow_steps": n_steps, "sh_order": 1}


def wall_scene():
    """A 3 m wall along x (2 km long, y in [-0.2, 0]) and a ground grid north of it."""
    wall, _ = cube_walls([-1000, -0.2, 0], [1000, 0, WALL_H], 2)
    ground = grid([-12, 0.5, 0], [24, 0, 0], [0, 11.5, 0], 40, 40)
    normals = np.tile([0.0, 0.0, 1.0], (ground.n_verts, 1))
    return wall, ground, normals


def analytic_lit(points, dirs, offset):
    """(m,) bool: a ground point (normal up, origin ``offset`` above it) lit from ``dirs``:
    the sun up and the ray over the wall's top where it reaches the wall's plane y = 0."""
    x0, y0 = points[:, 0], points[:, 1]
    lx, ly, lz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    toward = ly < 0
    tau = np.where(toward, y0 / np.where(toward, -ly, 1.0), 0.0)
    blocked = toward & (offset + tau * lz < WALL_H) & (np.abs(x0 + tau * lx) < 1000)
    return (lz > 0) & ~blocked


@pytest.fixture(scope="module")
def baked():
    wall, ground, normals = wall_scene()
    lapse = day_lapse()
    path = st.SunPath(lapse)
    rays = EmbreeRays([wall], 2)
    steps = path(np.arange(STEPS, dtype=float))
    bits, report = shadow_bits(ground.vertices, normals, steps, rays)
    v, t, part, figures = st.change_times(ground.vertices, normals, bits, path, rays, report["ray_offset_m"])
    yield {"wall": wall, "ground": ground, "normals": normals, "lapse": lapse, "path": path, "rays": rays,
           "bits": bits, "offset": report["ray_offset_m"], "v": v, "t": t, "part": part, "figures": figures}
    rays.close()


def true_changes(b, fine=4096):
    """The analytic change time of every change found, on a grid of ``fine`` points a step."""
    out = np.empty(len(b["v"]))
    u = (np.arange(fine) + 0.5) / fine
    for k, (v, t) in enumerate(zip(b["v"], b["t"])):
        s = t + u
        lit = analytic_lit(np.repeat(b["ground"].vertices[v:v + 1], fine, 0), b["path"](s), b["offset"])
        first = np.flatnonzero(lit != b["bits"][v, t])
        out[k] = s[first[0]] if len(first) else np.nan
    return out


def test_subdivisions_and_codes():
    assert st.subdivisions(92) == 32 and st.subdivisions(24) == 128 and st.subdivisions(1024) == 2
    for n in (1, 24, 92, 127, 128, 1024, 2047):
        S = st.subdivisions(n)
        assert n * S < st.CODE_RANGE <= 2 * n * S  # the largest such power of two
        assert st.UNUSED // S >= n  # the unused code names no step
    with pytest.raises(ValueError):
        st.subdivisions(2048)
    # packing: vertex-major, time order, eight kept, round trip through float32
    vertex = np.array([0, 0, 2] + [3] * 10)
    step = np.array([1, 5, 90] + list(range(10)))
    part = np.array([0, 31, 7] + [3] * 10)
    words, dropped = st.pack(4, vertex, step, part, 32)
    assert words.dtype == np.float32 and words.shape == (4, 4) and dropped == 2
    codes = st.unpack(words)
    assert codes[0, :3].tolist() == [32, 191, st.UNUSED] and (codes[1] == st.UNUSED).all()
    assert codes[2, 0] == 90 * 32 + 7 and codes[3].tolist() == [k * 32 + 3 for k in range(8)]


def test_the_sun_path_is_the_entries_at_their_positions_and_on_the_great_circle():
    lapse = day_lapse()
    path = st.SunPath(lapse)
    dirs = np.array([e["sun_direction_enu"] for e in lapse["entries"]])
    assert np.allclose(path(np.arange(len(dirs)) / 2.0), dirs / np.linalg.norm(dirs, axis=1, keepdims=True))
    mid = path(np.array([3.25]))[0]  # between entries 6 and 7: in their plane, equally far from both
    a, b = dirs[6] / np.linalg.norm(dirs[6]), dirs[7] / np.linalg.norm(dirs[7])
    assert abs(np.dot(mid, np.cross(a, b))) < 1e-12 and abs(np.dot(mid, a) - np.dot(mid, b)) < 1e-12
    assert 0 < path.interpolation_error_deg() < 1.0


def test_change_times_match_the_analytic_wall_shadow(baked):
    """Every change the bisection placed lies within half a part (1/(2S) of a step) of the
    analytic time at which the ground point passes into or out of the wall's shadow."""
    b = baked
    S = b["figures"]["subdivisions"]
    assert S == 128 and b["figures"]["changes"] == len(b["v"]) > 500
    # the mask's bits are the analytic ones at the steps (the ray caster is right to begin with)
    steps = b["path"](np.arange(STEPS, dtype=float))
    V = b["ground"].vertices
    ana = np.stack([analytic_lit(V, np.repeat(steps[j:j + 1], len(V), 0), b["offset"]) for j in range(STEPS)], 1)
    assert (ana != b["bits"]).mean() < 1e-3
    truth = true_changes(b)
    ok = np.isfinite(truth)
    assert ok.mean() > 0.99
    stored = b["t"] + (b["part"] + 0.5) / S
    err = np.abs(stored - truth)[ok]
    assert err.max() <= 0.5 / S + 1 / 4096, err.max()
    assert err.mean() < 0.3 / S  # spread over the part, not stuck at one end


def test_change_times_match_dense_rays_among_columns():
    """Columns before the wall: shadows that cross a vertex fast. Every change with one
    change in its step (by 256 rays across the step) is placed within half a part of where
    the dense rays see it."""
    wall, ground, normals = wall_scene()
    cols = [cube_walls([x, y, 0], [x + 0.4, y + 0.4, 4.0], 2)[0] for x, y in ((-6, -3), (-1, -2.5), (4, -4))]
    from meshprep.core.mesh import concatenate

    lapse = day_lapse(n_steps=92)
    path = st.SunPath(lapse)
    rays = EmbreeRays([concatenate([wall, *cols])], 2)
    try:
        bits, rep = shadow_bits(ground.vertices, normals, path(np.arange(92, dtype=float)), rays)
        v, t, part, fig = st.change_times(ground.vertices, normals, bits, path, rays, rep["ray_offset_m"])
        S = fig["subdivisions"]
        assert S == 32 and len(v) > 300
        fine = 256
        u = (np.arange(fine) + 0.5) / fine
        s = (t[:, None] + u[None]).ravel()
        vv = np.repeat(v, fine)
        base = ground.vertices[vv] + rep["ray_offset_m"] * normals[vv]
        lit, _ = st.lit_at(rays, base, normals[vv], path(s))
        lit = lit.reshape(len(v), fine)
        seq = np.concatenate([bits[v, t][:, None], lit, bits[v, t + 1][:, None]], axis=1)
        single = (np.diff(seq.astype(int), axis=1) != 0).sum(axis=1) == 1
        assert single.mean() > 0.95
        first = np.argmax(lit != bits[v, t][:, None], axis=1)
        dense = t + first / fine  # the change lies in [t + (first - 0.5) / fine, t + (first + 0.5) / fine]
        stored = t + (part + 0.5) / S
        err = np.abs(stored - dense)[single]
        assert err.max() <= 0.5 / S + 1 / fine, err.max()
    finally:
        rays.close()


def package_arrays(b, rng):
    n = b["ground"].n_verts
    words, dropped = st.pack(n, b["v"], b["t"], b["part"], b["figures"]["subdivisions"])
    assert dropped == 0
    mask = np.zeros((n, 4), np.float32)  # a VEC4, as the package stores it
    words23 = pack_float23(b["bits"])
    mask[:, :words23.shape[1]] = words23
    return {"albedo": np.full((n, 3), 0.6, np.float32), "normal": b["normals"].astype(np.float32),
            "mask": mask, "times": words,
            "transfer": rng.uniform(0.0, 0.6, (n, 4)).astype(np.float32)}


def test_the_runtime_state_between_steps_is_the_analytic_shadow(baked, rng):
    """At positions between steps the decoded state equals the analytic shadow, except within
    one part of a change; at the steps it is the mask's bit exactly."""
    b = baked
    A = package_arrays(b, rng)
    S = b["figures"]["subdivisions"]
    V = b["ground"].vertices
    per = b["lapse"]["sky_per_step"]
    differs = 0
    for s in np.r_[np.linspace(0.0, STEPS - 1.0, 97), np.arange(STEPS, dtype=float)]:
        c = constants_at(b["lapse"], s * per)
        state = shadow_state(A["mask"], A["times"], c)
        if s == int(s):
            assert np.array_equal(state, b["bits"][:, int(s)].astype(np.float32))
            continue
        truth = analytic_lit(V, np.repeat(b["path"](np.array([s])), len(V), 0), b["offset"])
        t = int(s)
        near = np.zeros(len(V), bool)
        sel = b["t"] == t
        centre = t + (b["part"][sel] + 0.5) / S
        near[b["v"][sel][np.abs(centre - s) <= 1.0 / S]] = True
        bad = (state != truth) & ~near
        assert bad.mean() < 1e-3, (s, bad.sum())
        differs += int((state != b["bits"][:, t]).sum())
    assert differs > 100  # the state between steps is not the step's mask


def test_numpy_compiled_and_glsl_agree_between_steps(baked, rng):
    from meshprep.runtime.renderer import BakedPackage, Renderer

    b = baked
    A = package_arrays(b, rng)
    g = b["ground"]
    t12 = np.zeros((g.n_verts, 12), np.float32)
    t12[:, :4] = A["transfer"]
    pkg = BakedPackage([{"name": "b0", "indices": g.faces, "position": g.vertices, "normal": A["normal"],
                         "albedo": A["albedo"], "mask": A["mask"], "transfer": t12, "texture": None,
                         "times": A["times"]}], b["lapse"], ".")
    assert pkg.continuous
    r = Renderer(pkg, (32, 24), shadows="baked")  # the vertex shader alone: no map to draw
    try:
        for p in (3.0, 7.3, 12.77, 20.5, 33.1, 40.9):
            c = pkg.constants(p, stops=-3.0)
            ref = evaluate_reference(A["albedo"], A["normal"], A["mask"], A["transfer"], c, times=A["times"])
            out = evaluate(A["albedo"], A["normal"], A["mask"], A["transfer"], c, times=A["times"])
            assert np.abs(out - ref).max() < 1e-4, p
            for dialect in HEADERS:  # the renderer's GLSL 3.30 and the web viewer's GLSL ES text
                assert np.abs(r.vertex_colours(c, dialect) - ref).max() < 2e-3, (p, dialect)
            lit = ref.sum(axis=1) > evaluate_reference(A["albedo"], A["normal"], np.zeros_like(A["mask"]),
                                                       A["transfer"], c, times=A["times"]).sum(axis=1) + 1e-6
            assert np.array_equal(lit, shadow_state(A["mask"], A["times"], c) > 0)
    finally:
        r.release()
