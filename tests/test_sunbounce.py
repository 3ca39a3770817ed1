"""Bounced sunlight (meshprep/bake/sunbounce.py, bake --bounced-sun): one bounce off a
sunlit wall against the analytic view factor; the rank-4 fit against numpy's SVD; the
runtimes (numpy, compiled, GLSL) adding it alike."""

import math

import numpy as np
from test_cull import grid

from meshprep.bake import sunbounce
from meshprep.bake.transfer import sh_transfer
from meshprep.core.mesh import Mesh, concatenate
from meshprep.core.normals import vertex_normals
from meshprep.core.rays import EmbreeRays
from meshprep.runtime.evaluate import evaluate, evaluate_reference, step_constants
from meshprep.runtime.shaders import HEADERS

WALL_H = 3.0
RHO = 0.6


def test_one_bounce_off_a_lit_wall_is_the_view_factor():
    """A floor beside a 3 m wall (100 m long), the wall lit (unit direct light), the floor
    not: after one bounce a floor point x from the wall receives rho F(x) with the view factor
    of a differential horizontal element to the wall, F = (1 - x / sqrt(x^2 + H^2)) / 2.
    Per vertex the ray noise is a few per cent; the brightness is held by the least-squares
    scale of the bounced light onto rho F over the 741 floor vertices, within 0.5 % (seen:
    spread 0.08 % over seeds 0-9, mean 0.00 %; the wall's ends, 30 m past them, below that)."""
    wall = grid([-50, 0, 0], [0, 0, WALL_H], [100, 0, 0], 3, 50)  # normal +y (checked below); lit uniformly
    floor = grid([-50, 0, 0], [100, 0, 0], [0, 12, 0], 50, 48)  # normal +z, y from 0 to 12
    mesh = concatenate([wall, floor])
    N = vertex_normals(mesh.vertices, mesh.faces)
    nw = wall.n_verts
    assert np.allclose(N[:nw], [0, 1, 0]) and np.allclose(N[nw:], [0, 0, 1])
    albedo = np.full((mesh.n_verts, 3), RHO)
    rays = EmbreeRays([mesh], 2)
    try:
        _, _, M = sh_transfer(mesh.vertices, N, mesh.faces, albedo, rays, 1, transfer_rays=1024, bounces=1,
                              keep_matrix=True, block=1024)
    finally:
        rays.close()
    D = np.zeros((mesh.n_verts, 1))
    D[:nw] = 1.0
    G = sunbounce.bounced(M, D, 1)[:, 0]
    V = mesh.vertices
    sel = np.flatnonzero((np.arange(mesh.n_verts) >= nw) & (np.abs(V[:, 0]) < 20) & (V[:, 1] > 0.2) & (V[:, 1] < 10))
    x = V[sel, 1]
    analytic = RHO * 0.5 * (1 - x / np.hypot(x, WALL_H))
    err = np.abs(G[sel] - analytic)
    assert err.max() < 0.02 * RHO and err.mean() < 0.005 * RHO, (err.max(), err.mean())
    scale = float(G[sel] @ analytic) / float(analytic @ analytic)  # a brightness error shows here
    assert abs(scale - 1) < 0.005, scale
    # the wall receives nothing back from the unlit floor (and the floor's rays never reach the floor)
    assert np.abs(G[:nw]).max() == 0.0


def test_the_fit_is_the_truncated_svd(rng):
    n, steps = 3000, 92
    t = np.linspace(0, 1, steps)
    basis = np.stack([np.sin(np.pi * t), np.sin(np.pi * t) ** 2 * t, np.cos(3 * t) * t, np.exp(-5 * t)])
    G = rng.uniform(0, 1, (n, 4)) @ basis
    U, W, fig = sunbounce.fit(G)
    assert U.shape == (n, 4) and W.shape == (4, steps) and U.dtype == np.float32
    assert fig["relative_error"] < 1e-6  # rank 4 exactly: recovered within float32 rounding
    noisy = G + 0.05 * rng.normal(size=G.shape)
    U, W, fig = sunbounce.fit(noisy)
    s = np.linalg.svd(noisy, compute_uv=False)
    tail = math.sqrt((s[4:] ** 2).sum()) / math.sqrt((s ** 2).sum())  # Eckart-Young, another method
    assert abs(fig["relative_error"] - tail) < 1e-4, (fig["relative_error"], tail)
    # the lapse's entries: the steps' weights at the steps, interpolated between them
    lapse = {"sky_per_step": 2, "entries": [{} for _ in range(2 * steps)]}
    w = np.array(sunbounce.entry_weights(W, lapse))
    assert np.allclose(w[::2], W.T, rtol=1e-6, atol=1e-9) and np.allclose(w[1:-1:2], 0.5 * (W.T[:-1] + W.T[1:]),
                                                                              rtol=1e-6, atol=1e-9)


def test_the_runtimes_add_the_bounced_sunlight(rng):
    from test_shadowtimes import day_lapse

    from meshprep.runtime.renderer import BakedPackage, Renderer

    n = 2400
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    bits = rng.random((n, 24)) < 0.5
    from meshprep.bake.shadows import pack_float23

    mask = np.zeros((n, 4), np.float32)
    mask[:, :2] = pack_float23(bits)
    A = {"albedo": rng.uniform(0.1, 0.9, (n, 3)).astype(np.float32), "normal": normals.astype(np.float32),
         "mask": mask, "transfer": rng.uniform(0.0, 0.4, (n, 4)).astype(np.float32),
         "bounce": rng.uniform(0.0, 0.3, (n, 4)).astype(np.float32)}
    lapse = day_lapse(n_steps=24)
    for k, e in enumerate(lapse["entries"]):
        e["sun_bounce_weights"] = [0.5 + 0.01 * k, -0.2, 0.1, 0.05]
    t12 = np.zeros((n, 12), np.float32)
    t12[:, :4] = A["transfer"]
    pkg = BakedPackage([{"name": "b0", "indices": np.arange(n).reshape(-1, 3), "position": rng.uniform(-5, 5, (n, 3)),
                         "normal": A["normal"], "albedo": A["albedo"], "mask": A["mask"], "transfer": t12,
                         "texture": None, "times": None, "soft": None, "bounce": A["bounce"]}], lapse, ".")
    assert pkg.bounced_sun
    r = Renderer(pkg, (32, 24), shadows="baked")  # the vertex shader alone: no map to draw
    try:
        for p in (4.0, 17.5, 31.0):
            c = pkg.constants(p, stops=-4.0)
            ref = evaluate_reference(A["albedo"], A["normal"], A["mask"], A["transfer"], c, bounce=A["bounce"])
            out = evaluate(A["albedo"], A["normal"], A["mask"], A["transfer"], c, bounce=A["bounce"])
            assert np.abs(out - ref).max() < 1e-4, p
            for dialect in HEADERS:  # the renderer's GLSL 3.30 and the web viewer's GLSL ES text
                assert np.abs(r.vertex_colours(c, dialect) - ref).max() < 2e-3, (p, dialect)
            # the bounce term, recomputed: albedo / pi (U . w) E_sun, exposed, added before the display curve
            from meshprep.runtime.evaluate import display, radiance, shadow_state

            bit = shadow_state(A["mask"], None, c)
            g = A["bounce"].astype(np.float64) @ np.asarray(c.bounce_weights, np.float64)
            base = radiance(A["albedo"], A["normal"], bit, A["transfer"], c.sun_direction, c.sun_rgb, c.sky_sh)
            lin = base + A["albedo"] / np.pi * g[:, None] * np.asarray(c.sun_rgb, np.float64)
            assert np.abs(display(lin, c.stops) - ref).max() < 1e-5
            assert np.abs(display(base, c.stops) - ref).max() > 0.05
    finally:
        r.release()
    c = step_constants({k: v for k, v in lapse["entries"][3].items() if k != "sun_bounce_weights"})
    assert c.bounce_weights is None  # a package without the option: nothing added


def test_bounced_sunlight_is_the_default_and_can_be_left_out(small_run, tmp_path):
    """`meshprep run` with no lighting option writes the bounced sunlight (bake's default: it
    brings every scene measured closer to a full path tracer); `bake --no-bounced-sun` writes
    the seed's package, without it, and the same transfer."""
    import json
    import subprocess
    import sys

    from meshprep.runtime.renderer import BakedPackage

    pkg = BakedPackage.load(small_run / "bake")
    assert pkg.bounced_sun and all(len(e["sun_bounce_weights"]) == 4 for e in pkg.lapse["entries"])
    scene = json.loads((small_run / "run_report.json").read_text())["scene"]
    r = subprocess.run([sys.executable, "-m", "meshprep", "-q", "bake", str(small_run / "cull" / "cull.ply"),
                        "--scene", scene, "--lapse", str(small_run / "sky" / "lapse.json"), "--buffers",
                        str(small_run / "buffers"), "--no-bounced-sun", "-o", str(tmp_path / "seed")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    seed = BakedPackage.load(tmp_path / "seed")
    assert not seed.bounced_sun and "sun_bounce_weights" not in seed.lapse["entries"][0]
    from meshprep.formats.gltf import read_glb

    for a, b in zip(read_glb(small_run / "bake" / "baked.glb"), read_glb(tmp_path / "seed" / "baked.glb")):
        assert np.array_equal(a["attributes"]["_SHTRANSFER"], b["attributes"]["_SHTRANSFER"])
