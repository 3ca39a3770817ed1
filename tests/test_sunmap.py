"""The sun's shadow per pixel (meshprep/runtime/sunmap.py and the fragment shaders' sun_share):
against the penumbra the sun's disc casts behind a straight edge (analytic: the share of a
disc 0.533 deg across above a chord), against the CPU reference (rays a pixel through
Embree) on the small scene, and the frame it shades against the same equation on the CPU.
Each comparison also runs once with the filter's width or the sun's direction wrong, and
must then fail its own bound."""

import dataclasses
import math

import numpy as np
import pytest

from meshprep.bake.shadows import pack_float23
from meshprep.core.room import Window
from meshprep.runtime.evaluate import StepConstants

#: the Sun's mean angular diameter [deg] (Allen's Astrophysical Quantities: 31.99 arcmin)
SUN_DIAMETER_DEG = 31.99 / 60.0
ROOF_H = 30.0  # the edge's height above the ground [m]
ELEVATION = 60.0  # the sun's [deg], toward +x


def grid(x0, x1, y0, y1, z, nx, ny, up=True):
    """A grid of (nx + 1) x (ny + 1) vertices at height z, faces counter-clockwise seen from
    above (``up``) or below."""
    xs, ys = np.meshgrid(np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1), indexing="xy")
    V = np.column_stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)])
    i = np.arange((ny + 1) * (nx + 1)).reshape(ny + 1, nx + 1)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return V, (F if up else F[:, ::-1])


def buffer(name, V, F, up=True):
    n = len(V)
    normal = np.tile([0.0, 0.0, 1.0 if up else -1.0], (n, 1)).astype(np.float32)
    return {"name": name, "indices": F, "position": V, "normal": normal,
            "albedo": np.full((n, 3), 0.5, np.float32), "mask": np.hstack([pack_float23(np.ones((n, 4), bool)),
                                                                           np.zeros((n, 3), np.float32)]),
            "transfer": np.zeros((n, 12), np.float32), "texture": None, "times": None, "soft": None, "bounce": None}


def edge_package():
    """A ground (z = 0) and, 30 m above it, a roof over x < 0 whose edge runs along y."""
    from meshprep.runtime.renderer import BakedPackage

    ground = buffer("ground", *grid(-40.0, 0.0, -20.0, 20.0, 0.0, 80, 80))
    roof = buffer("roof", *grid(-60.0, 0.0, -30.0, 30.0, ROOF_H, 12, 12, up=False), up=False)
    lapse = {"entries": [{"index": 0, "shadow_step": 0}], "sky_per_step": 1, "shadow_steps": 1, "sh_order": 1}
    return BakedPackage([ground, roof], lapse, ".")


def sun(elevation=ELEVATION, azimuth=0.0):
    e, a = math.radians(elevation), math.radians(azimuth)
    d = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    return StepConstants(index=0, step=0, word=0, divisor=1.0, sun_direction=d.astype(np.float32),
                         sun_rgb=np.array([50.0, 50.0, 50.0], np.float32), sky_sh=np.zeros((4, 3), np.float32),
                         stops=-3.0)


def analytic_share(x):
    """The share of the sun's disc a ground point at x sees past the roof's edge: the disc's
    area below the chord at the edge's elevation (a circle segment)."""
    rho = math.radians(SUN_DIAMETER_DEG / 2)
    alpha = np.arctan2(ROOF_H, -np.asarray(x, np.float64))  # the edge's elevation seen from (x, 0, 0)
    u = np.clip((alpha - math.radians(ELEVATION)) / rho, -1.0, 1.0)
    return (np.arccos(-u) + u * np.sqrt(1.0 - u * u)) / np.pi


#: the view: looking straight down at the ground across the penumbra (about 0.37 m wide at x = -17.3)
EDGE = -ROOF_H / math.tan(math.radians(ELEVATION))
WINDOW = Window(origin=np.array([EDGE - 0.15, -0.05, 4.0]), u=np.array([0.3, 0.0, 0.0]),
                v=np.array([0.0, 0.1125, 0.0]), pixels=(320, 120), name="down")  # 0.9 m of ground across
EYE = np.array([EDGE, 0.0, 6.0])
SIZE = (320, 120)


def ground_x():
    """(W,) float64: the ground's x under each pixel column (the window's plane projected from
    the eye onto z = 0)."""
    s = (np.arange(SIZE[0]) + 0.5) / SIZE[0]
    xw = WINDOW.origin[0] + s * WINDOW.u[0]
    t = EYE[2] / (EYE[2] - WINDOW.origin[2])
    return EYE[0] + (xw - EYE[0]) * t


def edge_error(share):
    """Mean and largest |share - analytic| over the penumbra's columns (each the mean of its
    rows)."""
    col = np.nanmean(share, axis=0)
    a = analytic_share(ground_x())
    d = np.abs(col - a)[(a > 0.0) & (a < 1.0)]
    return float(d.mean()), float(d.max())


@pytest.fixture(scope="module")
def edge():
    from meshprep.runtime.renderer import Renderer

    pkg = edge_package()
    r = Renderer(pkg, SIZE)
    yield pkg, r
    r.release()


def test_the_analytic_penumbra_is_what_the_reference_sees():
    """The CPU reference (64 rays a pixel toward the disc) against the circle segment across the
    penumbra: mean error below 2 % of the sun, largest below 6 % — the reference the runtimes
    are held to."""
    from meshprep.runtime.sunmap import reference_share

    pkg = edge_package()
    share, ndl = reference_share(pkg, sun().sun_direction, WINDOW, EYE, SIZE, samples=64, threads=1)
    assert np.isfinite(share).all() and np.allclose(ndl, math.sin(math.radians(ELEVATION)), atol=1e-6)
    x = ground_x()
    assert analytic_share(x[0]) == 0.0 and analytic_share(x[-1]) == 1.0  # the view holds the whole penumbra
    mean, worst = edge_error(share)
    assert mean < 0.02 and worst < 0.06, (mean, worst)


def test_the_runtimes_penumbra_is_the_suns_disc(edge):
    """The renderer's map (4096 texels over the 60 m roof: 1.8 cm) filtered to the sun's disc:
    its share across the penumbra (0.37 m, 132 pixels) within 4 % of the sun on average, 10 % at
    worst, and no pixel in the full shadow or the full sun off by more than 2 %; with a filter
    twice as wide, or none, or the sun 0.25 deg off, the same bounds fail."""
    from meshprep.runtime import sunmap

    pkg, r = edge
    c = sun()
    share = r.sun_share(WINDOW, EYE, c, SIZE)
    assert np.isfinite(share).all()
    mean, worst = edge_error(share)
    assert mean < 0.04 and worst < 0.10, (mean, worst)
    a = np.broadcast_to(analytic_share(ground_x()), share.shape)
    flat = (a == 0.0) | (a == 1.0)
    assert np.abs(share - a)[flat].max() <= 0.02
    for wrong in ({"tan": 2.0 * sunmap.SUN_TAN}, {"tan": 1e-9}, {"sun": sun(ELEVATION + 0.25)}):
        old = sunmap.SUN_TAN
        sunmap.SUN_TAN = wrong.get("tan", old)
        try:
            bad = r.sun_share(WINDOW, EYE, dataclasses.replace(c, sun_direction=wrong["sun"].sun_direction)
                              if "sun" in wrong else c, SIZE)
        finally:
            sunmap.SUN_TAN = old
        bad_mean, bad_worst = edge_error(bad)
        assert bad_mean >= 0.04 or bad_worst >= 0.10, (wrong, bad_mean, bad_worst)


def test_a_sun_grazing_the_ground_does_not_shadow_it(edge):
    """The sun 5 deg above the horizon on the far side of the roof (its shadow falls away from
    the view): the ground is lit at every pixel — each sample compared with the receiver's own
    plane, steep as the sun makes it (11:1, not clamped to 8:1, which left 9 % in shadow). Below
    4 deg the share falls (0.72 at 3 deg, where the sun gives the ground 5 % of its light)."""
    pkg, r = edge
    share = r.sun_share(WINDOW, EYE, sun(5.0, 180.0), SIZE)
    assert np.isfinite(share).all() and share.min() >= 0.98, (share.min(), share.mean())


def small_views(small_scene, small_run):
    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.renderer import BakedPackage

    folder, _ = small_scene
    return BakedPackage.load(small_run / "bake"), load_scene(folder / "scene.toml")


def share_error(gl, ref, ndl):
    """Over the pixels lit at more than a grazing angle (n·l > 0.1): the mean of |Δshare|·n·l
    (the error in the sun's light, in units of the sun's irradiance) and the share of pixels
    off by more than a quarter of the sun."""
    m = np.isfinite(gl) & np.isfinite(ref) & (ndl > 0.1)
    d = np.abs(gl - ref)[m]
    return float((d * ndl[m]).mean()), float((d > 0.25).mean()), int(m.sum())


def test_the_renderer_holds_the_cpu_reference_on_the_small_scene(small_scene, small_run):
    """The small temple at two times through both windows: the map's share against rays a
    pixel (64 toward the disc, through the package's own faces): the sun's light off by under
    0.4 % on average, under 1.2 % of the pixels off by more than a quarter (at shadow edges and
    grazing faces); the sun 2 deg off fails the same bounds."""
    from meshprep.runtime.renderer import Renderer
    from meshprep.runtime.sunmap import reference_share

    pkg, scene = small_views(small_scene, small_run)
    size = (320, 240)
    r = Renderer(pkg, size, trust_baked=False)  # the map alone: the reference holds the package's faces only
    try:
        for hhmm in ("07:40", "16:00"):
            c = pkg.constants(pkg.entry_at(hhmm))
            for w in scene.windows:
                ref, ndl = reference_share(pkg, c.sun_direction, w, scene.room.center, size, samples=64)
                gl = r.sun_share(w, scene.room.center, c, size)
                assert (np.isnan(gl) == np.isnan(ref)).mean() > 0.999  # the same pixels drawn
                mean, off, n = share_error(gl, ref, ndl)
                assert n > 0.2 * gl.size and 0.05 < np.nanmean(ref) < 0.95, (hhmm, w.name, n)  # shadows in view
                assert mean < 0.004 and off < 0.012, (hhmm, w.name, mean, off)
                if hhmm == "07:40" and w.name == "south":
                    e = math.radians(2.0)
                    rot = np.array([[math.cos(e), -math.sin(e), 0], [math.sin(e), math.cos(e), 0], [0, 0, 1]])
                    wrong = dataclasses.replace(c, sun_direction=(rot @ c.sun_direction).astype(np.float32))
                    bad = share_error(r.sun_share(w, scene.room.center, wrong, size), ref, ndl)
                    assert bad[0] >= 0.004 or bad[1] >= 0.012, bad
    finally:
        r.release()


def test_the_frame_is_the_equation_per_pixel(small_scene, small_run):
    """The renderer's frame with the map: the sky's and bounced light per vertex plus the sun's
    times the pixel's share, × albedo, exposed, clamped, sRGB — the same equation composed on
    the CPU (the numpy evaluator's light per vertex, rasterised, the renderer's share) within
    1/255 on average and 3/255 at the 99th percentile; the share is what darkens the shaded
    pixels; and where the map and the bake agree on full sun, the baked frame's pixel."""
    from meshprep.runtime.evaluate import radiance, srgb
    from meshprep.runtime.raster import render_vertex_values
    from meshprep.runtime.renderer import Renderer

    pkg, scene = small_views(small_scene, small_run)
    size = (320, 240)
    w, eye = scene.windows[0], scene.room.center
    c = pkg.constants(pkg.entry_at("16:00"))
    r, plain = Renderer(pkg, size), Renderer(pkg, size, shadows="baked")
    try:
        frame = r.frame(w, eye, c).astype(int)
        share = r.sun_share(w, eye, c, size)
        baked = plain.frame(w, eye, c).astype(int)
    finally:
        r.release()
        plain.release()
    V = np.concatenate([b["position"] for b in pkg.buffers])
    off = np.cumsum([0] + [len(b["position"]) for b in pkg.buffers])
    F = np.concatenate([b["indices"] + o for b, o in zip(pkg.buffers, off)])
    A = pkg.concatenated()
    n = len(V)
    bounce = None
    if pkg.bounced_sun:
        from meshprep.runtime.evaluate import bounce_light

        bounce = bounce_light(pkg.bounce_basis(), c)
    rest = c.exposure * radiance(A["albedo"], A["normal"], np.zeros(n), A["transfer"], c.sun_direction, c.sun_rgb,
                                 c.sky_sh, bounce)
    sunlit = c.exposure * radiance(A["albedo"], A["normal"], np.ones(n), np.zeros_like(A["transfer"]),
                                   c.sun_direction, c.sun_rgb, np.zeros_like(c.sky_sh))
    kw = {"cull": True, "origin": 0.5 * (V.min(axis=0) + V.max(axis=0))}
    R, cover = render_vertex_values(V, F, rest, w, eye, size, **kw)
    S, _ = render_vertex_values(V, F, sunlit, w, eye, size, **kw)
    cover &= np.isfinite(share)
    ours = np.rint(255 * srgb(np.clip(R + np.nan_to_num(share)[..., None] * S, 0.0, 1.0))).astype(int)
    d = np.abs(frame - ours)[cover]
    assert cover.mean() > 0.3 and d.mean() <= 1.0 and np.percentile(d, 99) <= 3, (d.mean(), np.percentile(d, 99))
    # where the map shades sun-facing pixels the share is what darkens them: composed without it
    # (the sun everywhere) the frame would be far off there
    shaded = cover & (share < 0.5) & (S.max(axis=2) > 0.05)
    lit = np.rint(255 * srgb(np.clip(R + S, 0.0, 1.0))).astype(int)
    assert shaded.sum() > 100 and np.abs(frame - lit)[shaded].mean() > 10
    # and where the map and the bake agree on full sun, the baked frame's pixel (interpolated
    # display colours there, per-pixel sRGB here: a few levels apart at most)
    agree = cover & (share == 1.0) & (np.abs(baked - lit).max(axis=2) <= 2)
    assert agree.mean() > 0.2 and np.abs(frame - baked)[agree].mean() <= 1.0


def test_render_draws_the_map_by_default_and_the_bits_when_asked(small_scene, small_run, tmp_path):
    """`meshprep render --shadows map|baked`: the report says which; the two frames differ at
    shadow edges only (most pixels within 2/255); a mode it does not know exits 2 with one line."""
    import json
    import subprocess
    import sys

    import imagecodecs

    folder, _ = small_scene
    out = {}
    for mode in ("map", "baked", None):
        args = [sys.executable, "-m", "meshprep", "render", str(small_run / "bake"), "--scene",
                str(folder / "scene.toml"), "--time", "16:00", "--size", "320x240", "-o", str(tmp_path / f"{mode}.png"),
                "--report", str(tmp_path / f"{mode}.json")] + (["--shadows", mode] if mode else [])
        r = subprocess.run(args, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        assert json.loads((tmp_path / f"{mode}.json").read_text())["shadows"] == (mode or "map")
        out[mode] = imagecodecs.png_decode((tmp_path / f"{mode}.png").read_bytes()).astype(int)
    assert np.array_equal(out[None], out["map"])
    d = np.abs(out["map"] - out["baked"]).max(axis=2)
    assert (d <= 2).mean() > 0.8 and (d > 16).sum() > 50, ((d <= 2).mean(), (d > 16).sum())
    r = subprocess.run([sys.executable, "-m", "meshprep", "render", str(small_run / "bake"), "--time", "16:00",
                        "--shadows", "soft", "-o", str(tmp_path / "x.png")], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 2 and "--shadows" in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "x.png").exists()
