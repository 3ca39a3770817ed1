"""Runtime: the per-vertex evaluator, the GLSL shader against it, the navigator, the
virtual window (stereo, head positions) and the render / timelapse commands."""

import io
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from meshprep.bake.shadows import BITS_PER_FLOAT, decode_float23, pack_float23
from meshprep.core.room import Window
from meshprep.formats.gltf import write_glb
from meshprep.infra.errors import InputError
from meshprep.runtime.evaluate import evaluate, evaluate_reference, srgb, step_constants
from meshprep.runtime.navigator import NavigatorConfig, TimeLapseNavigator
from meshprep.runtime.renderer import (
    BakedPackage,
    Renderer,
    read_head_positions,
    stereo_eyes,
)
from meshprep.runtime.shaders import HEADERS


def entry(index, hhmm, step, elevation_deg=40.0, azimuth_deg=120.0, stops=-4.0, sky_index=0):
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    return {"index": index, "time_local": f"2026-06-21T{hhmm}:00+03:00", "shadow_step": step,
            "sun_direction_enu": [np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)],
            "sun_elevation_deg": elevation_deg, "sun_irradiance_rgb": [60.0, 55.0, 48.0],
            "sky_sh_rgb": [[9.0, 10.0, 12.0], [0.5, 0.6, 0.9], [2.0, 2.2, 3.0], [0.4, 0.5, 0.8]],
            "exposure_stops": stops, "sky_image": "x.hdr", "sky_image_index": sky_index}


def lapse(n_steps=4):
    """Two sky entries per shadow step, as the sky stage writes them."""
    hours = np.linspace(7, 17, 2 * n_steps)
    return {"entries": [entry(i, f"{int(h):02d}:{int(60 * (h % 1)):02d}", i // 2,
                              elevation_deg=10 + 60 * np.sin(np.pi * (h - 6) / 12)) for i, h in enumerate(hours)],
            "sky_per_step": 2, "sh_order": 1}


def random_vertices(rng, n, steps=92):
    bits = rng.random((n, steps)) < 0.5
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return {"albedo": rng.uniform(0.05, 0.9, (n, 3)).astype(np.float32), "normal": normals.astype(np.float32),
            "mask": pack_float23(bits), "transfer": rng.uniform(-0.3, 1.2, (n, 4)).astype(np.float32),
            "bits": bits}


def test_compiled_evaluator_matches_the_reference(rng):
    v = random_vertices(rng, 5000)
    for e in lapse()["entries"]:
        for stops in (None, -7.0, -2.0):
            c = step_constants(e, stops=stops)
            ref = evaluate_reference(v["albedo"], v["normal"], v["mask"], v["transfer"], c)
            out = evaluate(v["albedo"], v["normal"], v["mask"], v["transfer"], c)
            assert out.dtype == np.float32 and out.shape == (5000, 3)
            assert np.abs(out - ref).max() < 1e-4


def test_shadow_bit_decides_the_direct_term(rng):
    v = random_vertices(rng, 2000)
    e = entry(0, "12:00", 37, elevation_deg=60)
    c = step_constants(e, stops=-6.0)
    assert (c.word, c.divisor) == (37 // BITS_PER_FLOAT, 2.0 ** (37 % BITS_PER_FLOAT))
    lit = v["bits"][:, 37]
    facing = v["normal"] @ c.sun_direction > 0.05
    # the same vertex with its bit cleared or set: lit ones are brighter where they face the sun
    other = v["mask"].copy()
    bits = v["bits"].copy()
    bits[:, 37] = ~bits[:, 37]
    other = pack_float23(bits)
    a = evaluate_reference(v["albedo"], v["normal"], v["mask"], v["transfer"], c).sum(axis=1)
    b = evaluate_reference(v["albedo"], v["normal"], other, v["transfer"], c).sum(axis=1)
    unclipped = (a < 2.9) & (b < 2.9)
    sel = facing & unclipped
    assert (a[sel & lit] > b[sel & lit]).all() and (a[sel & ~lit] < b[sel & ~lit]).all()
    # facing away: the bit changes nothing
    away = v["normal"] @ c.sun_direction < 0
    assert np.array_equal(a[away], b[away])


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 91), st.integers(0, 2**23 - 1))
def test_bit_decoding_in_float32_is_exact(step, word_value):
    bit = step % BITS_PER_FLOAT
    words = np.zeros((1, 4), np.float32)
    words[0, step // BITS_PER_FLOAT] = np.float32(word_value)
    assert decode_float23(words, step)[0] == (word_value >> bit) & 1


def test_srgb_end_points_and_monotone():
    x = np.linspace(0, 1, 1001)
    y = srgb(x)
    assert y[0] == 0 and abs(y[-1] - 1) < 1e-12 and (np.diff(y) > 0).all()


def make_package(tmp_path, rng, n_side=24):
    """A hand-made baked package: a 20 x 20 m ground grid and a 2 m cube standing on it, in
    front of a window looking north, with every fourth shadow bit lit."""
    from test_cull import cube_walls, grid

    ground = grid([-10, 2, 0], [20, 0, 0], [0, 20, 0], n_side, n_side)  # normal +z
    box, _ = cube_walls([-1, 8, 0], [1, 10, 2], 4)
    parts = []
    for m in (ground, box):
        n = m.n_verts
        normals = np.zeros((n, 3), np.float32)
        if m is ground:
            normals[:, 2] = 1
        else:
            c = m.vertices - m.vertices.mean(axis=0)
            normals = (c / np.linalg.norm(c, axis=1, keepdims=True)).astype(np.float32)
        bits = np.zeros((n, 8), bool)
        bits[:, ::2] = True
        bits[rng.random(n) < 0.3, 2] = False
        parts.append({"name": f"buffer_{len(parts):04d}", "indices": m.faces,
                      "attributes": {"POSITION": m.vertices.astype(np.float32), "NORMAL": normals,
                                     "COLOR_0": np.full((n, 3), 0.6, np.float32),
                                     "_SHADOWMASK": pack_float23(bits),
                                     "_SHTRANSFER": np.tile(np.array([[0.8, 0.0, 0.5, 0.0]], np.float32), (n, 1))}})
    folder = tmp_path / "baked"
    folder.mkdir()
    write_glb(folder / "baked.glb", parts)
    (folder / "lapse.json").write_text(json.dumps(lapse()))
    return folder


@pytest.fixture
def package(tmp_path, rng):
    return make_package(tmp_path, rng)


def test_glsl_vertex_shader_equals_the_numpy_evaluator(package):
    pkg = BakedPackage.load(package)
    A = pkg.concatenated()
    r = Renderer(pkg, (64, 48), shadows="baked")  # the vertex shader alone: no map to draw
    try:
        for e in pkg.lapse["entries"]:
            for stops in (None, -3.0):
                c = step_constants(e, stops=stops)
                ref = evaluate_reference(A["albedo"], A["normal"], A["mask"], A["transfer"], c)
                for dialect in HEADERS:  # the renderer's GLSL 3.30 and the web viewer's GLSL ES text
                    gl = r.vertex_colours(c, dialect)
                    assert np.abs(gl - ref).max() <= 1e-5, (e["time_local"], stops, dialect)
    finally:
        r.release()


def window_north():
    # at y = 2 looking north (+y): right is +x, u x v = -y points back into the room
    return Window(np.array([-1.0, 2.0, 0.5]), np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.5]), (160, 120), "north")


def test_frame_shows_the_cube_lit_and_shadowed(package):
    pkg = BakedPackage.load(package)
    r = Renderer(pkg, (160, 120), shadows="baked")  # the bits set and cleared by hand
    try:
        w = window_north()
        eye = np.array([0.0, 0.0, 1.2])
        lit = r.frame(w, eye, step_constants(pkg.lapse["entries"][0], stops=-5))  # step 0: bit set
        dark = r.frame(w, eye, step_constants(pkg.lapse["entries"][2], stops=-5))  # step 1: bit clear
    finally:
        r.release()
    assert lit.shape == (120, 160, 3)
    # the model covers the frame's lower half (ground) and the middle (cube); no sky given
    assert (lit[-10:].sum(axis=2) > 0).all()
    assert lit[60:].astype(float).mean() > dark[60:].astype(float).mean() + 3


def test_stereo_eyes_and_head_positions():
    w = window_north()
    left, right = stereo_eyes(w, np.array([0.0, 0.0, 1.6]), 0.07)
    assert np.allclose(right - left, [0.07, 0, 0]) and np.allclose((left + right) / 2, [0, 0, 1.6])
    heads = list(read_head_positions(io.StringIO("# tracker\n0 0 1.6\n\n0.1, 0.2, 1.5\n")))
    assert len(heads) == 2 and np.allclose(heads[1], [0.1, 0.2, 1.5])
    with pytest.raises(InputError, match="line 2"):
        list(read_head_positions(io.StringIO("0 0 1\n1 2\n")))
    with pytest.raises(InputError, match="line 1"):
        list(read_head_positions(io.StringIO("nan 0 1\n")))


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_navigator_time_flow_with_a_fake_clock():
    lp = lapse(10)  # 20 entries
    clock = FakeClock()
    nav = TimeLapseNavigator(lp, NavigatorConfig(period_s=20.0), clock)  # one entry per second
    assert nav.index == 0 and not nav.playing
    clock.t += 5
    assert nav.index == 0  # paused: time does not flow
    nav.play()
    clock.t += 3.5
    assert nav.index == 3 and abs(nav.position - 3.5) < 1e-9
    nav.pause()
    clock.t += 100
    assert nav.index == 3
    nav.play()
    clock.t += 18  # past the end: wraps (loop)
    assert nav.index == (3 + 18) % 20
    nav.toggle()
    assert not nav.playing
    once = TimeLapseNavigator(lp, NavigatorConfig(period_s=20.0, loop=False), clock)
    once.play()
    clock.t += 50
    assert once.index == 19 and not once.playing


def test_navigator_steps_jumps_exposure_and_transitions():
    lp = lapse(10)
    nav = TimeLapseNavigator(lp, NavigatorConfig(), FakeClock())
    nav.step(-1)
    assert nav.index == 19  # wraps back
    nav.step(2)
    assert nav.index == 1
    nav.jump(lp["entries"][7]["time_local"][11:16])
    assert nav.index == 7
    assert nav.stops == lp["entries"][7]["exposure_stops"]
    nav.nudge_exposure(+1.5)
    assert nav.stops == lp["entries"][7]["exposure_stops"] + 1.5
    nav.set_exposure(stops=-3.0)
    nav.nudge_exposure(-1)
    assert nav.stops == -4.0 and nav.constants().stops == -4.0
    nav.set_exposure(stops=None, offset=0.0)
    assert nav.stops == lp["entries"][7]["exposure_stops"]
    # two sky images per shadow step: odd transitions change only the sky
    assert nav.transition(0, 1) == "sky" and nav.transition(1, 2) == "sky+shadows" and nav.transition(4, 4) == "none"
    with pytest.raises(InputError, match="HH:MM"):
        nav.jump("25:00")


def test_navigator_configuration_from_toml(tmp_path):
    p = tmp_path / "nav.toml"
    p.write_text('[navigator]\nperiod_s = 12\nstart = "12:00"\nexposure = -5.5\nloop = false\n')
    cfg = NavigatorConfig.from_toml(p)
    nav = TimeLapseNavigator(lapse(10), cfg, FakeClock())
    assert cfg.period_s == 12 and nav.stops == -5.5 and abs(nav.entries_per_second - 20 / 12) < 1e-12
    assert abs(int(nav.entry["time_local"][11:13]) - 12) <= 1
    p.write_text('[navigator]\nperiod = 12\n')
    with pytest.raises(InputError, match="unknown key"):
        NavigatorConfig.from_toml(p)
    p.write_text('[navigator]\nperiod_s = -1\n')
    with pytest.raises(InputError, match="period_s"):
        NavigatorConfig.from_toml(p)
    p.write_text('[navigator\n')
    with pytest.raises(InputError, match="TOML"):
        NavigatorConfig.from_toml(p)


def test_render_and_timelapse_commands(package, small_scene, tmp_path):
    from meshprep.cli import main
    from meshprep.formats.manifest import load_scene

    folder, _ = small_scene
    scene_path = folder / "scene.toml"
    # a scene manifest whose room looks at the hand-made package: the small scene's sky day
    text = scene_path.read_text()
    scene = load_scene(scene_path)
    room = ('[room]\nmin = [-1.0, -1.0, 1.0]\nmax = [1.0, 1.0, 1.6]\n\n[[room.window]]\nname = "north"\n'
            'origin = [-1.0, 2.0, 0.5]\nu = [2.0, 0.0, 0.0]\nv = [0.0, 0.0, 1.5]\npixels = [160, 120]\n')
    start = text.index("[room]")
    end = text.index("[sky]") if text.index("[sky]") > start else len(text)
    custom = tmp_path / "scene.toml"
    custom.write_text(text[:start] + room + "\n" + text[end:])
    (tmp_path / "temple").symlink_to(folder / "temple")
    (tmp_path / "sky").symlink_to(folder / "sky")
    for name in ("ground.ply", "filler.ply"):
        if (folder / name).exists():
            (tmp_path / name).symlink_to(folder / name)
    assert len(scene.sky.probes) > 0
    frame, report = tmp_path / "f.png", tmp_path / "r.json"
    assert main(["render", str(package), "--scene", str(custom), "--time", "12:00", "-o", str(frame),
                 "--report", str(report)]) == 0
    import imagecodecs

    img = imagecodecs.imread(frame)
    assert img.shape[:2] == (120, 160)
    rep = json.loads(report.read_text())
    assert rep["sky_dome"] and rep["stage"] == "render"
    stereo = tmp_path / "s.png"
    assert main(["render", str(package), "--scene", str(custom), "--time", "12:00", "-o", str(stereo), "--stereo"]) == 0
    assert imagecodecs.imread(stereo).shape[1] == 2 * 160 + 4
    # bad input: exit 2, one line, nothing written
    bad = tmp_path / "bad.png"
    assert main(["render", str(package), "--scene", str(custom), "--time", "25:61", "-o", str(bad)]) == 2
    assert main(["render", str(package), "--scene", str(custom), "--time", "12:00", "-o", str(bad),
                 "--eye", "0,5,1"]) == 2
    assert main(["render", str(tmp_path), "--scene", str(custom), "--time", "12:00", "-o", str(bad)]) == 2
    assert not bad.exists()
    gif, mp4, trep = tmp_path / "day.gif", tmp_path / "day.mp4", tmp_path / "t.json"
    heads = tmp_path / "heads.txt"
    heads.write_text("0 0 1.2\n0.3 0 1.3\n-0.3 0 1.1\n")
    assert main(["timelapse", str(package), "--scene", str(custom), "-o", str(gif), "--size", "64x48",
                 "--heads", str(heads), "--report", str(trep)]) == 0
    t = json.loads(trep.read_text())
    assert t["frames"] == 8 and t["frames_per_second"] > 0 and gif.stat().st_size > 1000
    assert main(["timelapse", str(package), "--scene", str(custom), "-o", str(mp4), "--size", "64x48"]) == 0
    assert mp4.read_bytes()[4:8] == b"ftyp"


def test_view_without_a_display_says_so(package, monkeypatch, capsys):
    from meshprep.cli import main

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(package), "--scene", "x.toml"]) == 2
    assert "needs a display" in capsys.readouterr().err


def test_frames_keep_the_window_s_aspect(small_scene, small_run, tmp_path):
    """A 1024 x 896 window drawn 512 wide is 448 high (a fixed 512 x 384 drew it 12 % too
    wide); windows side by side share a height, each as wide as its aspect; an explicit
    W x H is kept as asked."""
    import re

    import imagecodecs

    from meshprep.cli import main
    from meshprep.core.room import Window
    from meshprep.runtime.renderer import view_sizes

    a = Window(np.zeros(3), np.array([2.0, 0, 0]), np.array([0, 0, 1.75]), (1024, 896))
    b = Window(np.zeros(3), np.array([2.0, 0, 0]), np.array([0, 0, 1.0]), (800, 400))
    assert view_sizes((512, 0), [a, b]) == [(512, 448), (896, 448)]
    assert view_sizes(None, [a, b]) == [(1024, 896), (1792, 896)]
    assert view_sizes((300, 200), [a, b]) == [(300, 200), (300, 200)]
    from meshprep.infra.errors import InputError

    tall = Window(np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 0, 4.0]), (1000, 4000))
    with pytest.raises(InputError, match="give --size WxH"):
        view_sizes((8192, 0), [tall])  # 32768 high
    folder = small_scene[0]
    text = (folder / "scene.toml").read_text().replace("pixels = [1024, 768]", "pixels = [1024, 896]")
    text = re.sub(r'= "((?:temple|sky)/[^"]+|ground\.ply|filler\.ply)"', lambda m: f'= "{folder / m.group(1)}"', text)
    scene = tmp_path / "tall.toml"
    scene.write_text(text)
    for extra, size in (([], (1024, 896)), (["--size", "512"], (512, 448))):
        out = tmp_path / f"f{size[0]}.png"
        assert main(["render", str(small_run / "bake"), "--scene", str(scene), "--time", "13:00", "--window",
                     "east", "-o", str(out), *extra]) == 0
        assert imagecodecs.png_decode(out.read_bytes()).shape[:2] == (size[1], size[0])
