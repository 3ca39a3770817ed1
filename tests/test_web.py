"""The web viewer (meshprep web / serve, meshprep/runtime/web/viewer.js) in a real browser: Debian's
Chromium, headless (WebGL 2 through SwiftShader), driven by Playwright pointed at the system
browser. The page against `meshprep render`'s renderer, the navigator against the Python
one on a fake clock, keys, the room box, stereo, head positions, bad packages."""

import base64
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-gpu-driver-bug-workarounds"]


def cli(*args):
    return subprocess.run([sys.executable, "-m", "meshprep", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.skip("no Chromium on this machine (.ci/run installs Debian's chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install -e .[test])")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def site(small_scene, small_run, tmp_path_factory):
    """The small scene baked by `meshprep run`, then `meshprep web`; served on localhost."""
    from meshprep.pipelines.web import make_server

    folder, _ = small_scene
    work = tmp_path_factory.mktemp("web")
    r = cli("web", small_run / "bake", "--scene", folder / "scene.toml", "-o", work / "site")
    assert r.returncode == 0, r.stderr
    heads = work / "heads.txt"
    heads.write_text("-55.0 52.0 1.6\n-54.5 51.5 1.7\n-100 0 50\n")  # the last one outside the room
    server = make_server(work / "site", 0, heads=str(heads), interval=0.05)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield {"url": f"http://127.0.0.1:{server.server_address[1]}/index.html", "package": small_run / "bake", "run": small_run,
           "scene": folder / "scene.toml", "site": work / "site", "work": work}
    server.shutdown()
    server.server_close()


def open_page(browser, url):
    page = browser.new_page()
    page.goto(url)
    page.wait_for_function("document.body.dataset.state !== 'loading'", timeout=120_000)
    return page


def served_picture(browser, folder, query):
    """A site folder served on localhost, opened with ``query``: its canvas (H, W, 3) int."""
    from meshprep.pipelines.web import make_server

    server = make_server(folder, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        page = open_page(browser, f"http://127.0.0.1:{server.server_address[1]}/index.html{query}")
        assert page.evaluate("document.body.dataset.state") == "ready", page.evaluate("window.meshprepError")
        picture = canvas(page).astype(int)
        page.close()
    finally:
        server.shutdown()
        server.server_close()
    return picture


def canvas(page):
    import imagecodecs

    data = page.evaluate("document.getElementById('view').toDataURL('image/png')")
    return imagecodecs.png_decode(base64.b64decode(data.split(",", 1)[1]))[..., :3]


def test_the_page_equals_meshprep_render(browser, site):
    """Two implementations of one equation (WebGL 2 in Chromium, GLSL through moderngl) at the
    same time, eye and exposure: over the model's pixels, mean <= 2/255, p99 <= 8/255 per
    channel; the sky dome's pixels too."""
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.render import SkyImages
    from meshprep.runtime.evaluate import step_constants
    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import BakedPackage, Renderer

    scene = load_scene(site["scene"])
    pkg = BakedPackage.load(site["package"])
    r = Renderer(pkg, (320, 240))
    try:
        for hhmm, stops, eye in (("13:00", None, None), ("07:40", -6.5, (-55.5, 51.0, 1.2))):
            query = f"?time={hhmm}&size=320x240" + (f"&exposure={stops}" if stops is not None else "")
            query += f"&eye={','.join(map(str, eye))}" if eye else ""
            page = open_page(browser, site["url"] + query)
            assert page.evaluate("document.body.dataset.state") == "ready", page.evaluate("window.meshprepError")
            web = canvas(page).astype(int)
            page.close()
            c = step_constants(pkg.lapse["entries"][pkg.entry_at(hhmm)], stops=stops)
            e = scene.room.center if eye is None else np.asarray(eye, float)
            gap = np.full((240, 4, 3), 255, np.uint8)
            views, covers = [], []
            sky = SkyImages(scene)(pkg.lapse["entries"][pkg.entry_at(hhmm)])
            for k, w in enumerate(scene.windows):
                views += ([gap] if k else []) + [r.frame(w, e, c, sky)]
                cover = render_package(pkg, c, w, e, (320, 240))[1]
                covers += ([np.zeros((240, 4), bool)] if k else []) + [cover]
            ours, cover = np.concatenate(views, axis=1).astype(int), np.concatenate(covers, axis=1)
            assert web.shape == ours.shape
            d = np.abs(web - ours)[cover]
            assert cover.sum() > 0.2 * cover.size
            assert d.mean(axis=0).max() <= 2 and np.percentile(d, 99, axis=0).max() <= 8, \
                (hhmm, d.mean(axis=0), np.percentile(d, 99, axis=0))
            d = np.abs(web - ours)[~cover]  # the sky dome: the entry's probe, RGBE in the site
            assert d.mean(axis=0).max() <= 2 and np.percentile(d, 99, axis=0).max() <= 8, \
                ("sky", hhmm, d.mean(axis=0), np.percentile(d, 99, axis=0))
            if os.environ.get("MESHPREP_WEB_SCREENSHOT") and eye is None:
                page = open_page(browser, site["url"] + "?time=13:00&size=512x384")
                page.screenshot(path=os.environ["MESHPREP_WEB_SCREENSHOT"], full_page=True)
                page.close()
    finally:
        r.release()


def test_the_pages_sun_share_is_the_renderers(browser, site):
    """The sun's share per pixel (?shadows=share) in Chromium against the renderer's
    (moderngl): two implementations of one map and filter, within 2/255 on average and 3 % of
    the pixels off by more than a tenth of the sun (texel and depth rounding at shadow edges);
    and the page with ?shadows=baked against the renderer's baked frame (the seed's shader)."""
    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import BakedPackage, Renderer

    scene = load_scene(site["scene"])
    pkg = BakedPackage.load(site["package"])
    eye = scene.room.center
    for hhmm in ("07:40", "16:00"):
        c = pkg.constants(pkg.entry_at(hhmm))
        cover = side_by_side(scene, lambda w: render_package(pkg, c, w, eye, (320, 240))[1], False)
        page = open_page(browser, site["url"] + f"?time={hhmm}&size=320x240&sky=0&shadows=share")
        assert page.evaluate("document.body.dataset.state") == "ready", page.evaluate("window.meshprepError")
        web = canvas(page).astype(int)[..., 0] / 255.0
        page.close()
        r = Renderer(pkg, (320, 240))
        try:
            ours = side_by_side(scene, lambda w: r.sun_share(w, eye, c, (320, 240)), np.nan)
        finally:
            r.release()
        assert np.isfinite(ours[cover]).all() and 0.05 < ours[cover].mean() < 0.95
        d = np.abs(web - ours)[cover]
        assert d.mean() <= 2 / 255 and (d > 0.1).mean() <= 0.03, (hhmm, d.mean(), (d > 0.1).mean())
    page = open_page(browser, site["url"] + "?time=16:00&size=320x240&sky=0&shadows=baked")
    web = canvas(page).astype(int)
    page.close()
    r = Renderer(pkg, (320, 240), shadows="baked")
    try:
        ours = side_by_side(scene, lambda w: r.frame(w, eye, c)).astype(int)
    finally:
        r.release()
    d = np.abs(web - ours)[cover]
    assert d.mean(axis=0).max() <= 2 and np.percentile(d, 99, axis=0).max() <= 8


def test_the_navigator_is_the_python_one_on_a_fake_clock(browser, site):
    """viewer.js's Navigator and meshprep.runtime.navigator's, driven by the same fake clock
    and moves, give the same entry and exposure at every step."""
    from meshprep.runtime.navigator import NavigatorConfig, TimeLapseNavigator

    lapse = json.loads((site["site"] / "lapse.json").read_text())
    moves = [("step", -1), ("step", 2), ("play", None), ("advance", 7.3), ("index", None), ("step", 1), ("advance", 2.0), ("pause", None),
             ("step", -3), ("jump", "12:10"), ("nudge", 0.5), ("advance", 100.0), ("play", None),
             ("advance", 29.0), ("step", 5), ("nudge", -1.0), ("advance", 45.5), ("pause", None), ("jump", "23:59"),
             ("step", 3)]
    t = [0.0]
    py = TimeLapseNavigator(lapse, NavigatorConfig(period_s=30.0), clock=lambda: t[0])
    want = []
    for op, arg in moves:
        if op == "advance":
            t[0] += arg
        elif op == "play":
            py.play()
        elif op == "pause":
            py.pause()
        elif op == "step":
            py.step(arg)
        elif op == "jump":
            py.jump(arg)
        elif op == "nudge":
            py.nudge_exposure(arg)
        want.append((py.index, round(py.stops, 9), py.playing))
    page = open_page(browser, site["url"] + "?time=06:00")
    got = page.evaluate("""async ([entries, moves]) => {
        const { Navigator } = await import('./viewer.js');
        let t = 0;
        const nav = new Navigator(entries, { period: 30, clock: () => t });
        const out = [];
        for (const [op, arg] of moves) {
            if (op === 'advance') t += arg; else if (op === 'play') nav.play(); else if (op === 'pause') nav.pause();
            else if (op === 'step') nav.step(arg); else if (op === 'jump') nav.jump(arg);
            else if (op === 'nudge') nav.nudgeExposure(arg);
            out.push([nav.index, Math.round(nav.stops * 1e9) / 1e9, nav.playing]);
        }
        return out;
    }""", [lapse["entries"], [list(m) for m in moves]])
    page.close()
    assert [tuple(g) for g in got] == want


def test_keys_pause_step_and_change_exposure(browser, site):
    page = open_page(browser, site["url"] + "?time=10:00&size=160x120")
    s0 = page.evaluate("window.meshprep.state()")
    assert not s0["playing"] and s0["time"][:2] == "10"
    before = canvas(page)
    page.keyboard.press("ArrowRight")
    page.keyboard.press("ArrowRight")
    s1 = page.evaluate("window.meshprep.state()")
    assert s1["index"] == s0["index"] + 2 and not s1["playing"]
    assert np.abs(canvas(page).astype(int) - before).mean() > 0.1  # another sky (and shadows): another picture
    assert page.inner_text("#clock").startswith(s1["time"])
    page.keyboard.press("ArrowLeft")
    assert page.evaluate("window.meshprep.state().index") == s0["index"] + 1
    page.keyboard.press("+")
    s2 = page.evaluate("window.meshprep.state()")
    assert s2["stops"] == pytest.approx(s1["stops"] + 0.5 + (page.evaluate(
        f"window.meshprep.nav.entries[{s2['index']}].exposure_stops") - s1["stops"]), abs=1e-9)
    bright = canvas(page).astype(int).mean()
    page.keyboard.press("-")
    page.keyboard.press("-")
    assert canvas(page).astype(int).mean() < bright
    page.keyboard.press("a")
    s3 = page.evaluate("window.meshprep.state()")
    assert not s3["manual"] and s3["stops"] == pytest.approx(
        page.evaluate(f"window.meshprep.nav.entries[{s3['index']}].exposure_stops"))
    page.keyboard.press(" ")
    assert page.evaluate("window.meshprep.state().playing")
    page.wait_for_timeout(1500)  # 30 s a day: 1.5 s moves about 5 % of the entries
    assert page.evaluate("window.meshprep.state().index") != s3["index"]
    page.keyboard.press(" ")
    assert not page.evaluate("window.meshprep.state().playing")
    page.close()


def test_the_eye_stays_in_the_room_and_stereo_is_the_separation_apart(browser, site):
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.web import EYE_MARGIN_M

    scene = load_scene(site["scene"])
    lo, hi = np.asarray(scene.room.min) + EYE_MARGIN_M, np.asarray(scene.room.max) - EYE_MARGIN_M
    page = open_page(browser, site["url"] + "?time=13:00&size=160x120&eye=100,-100,50")
    eye = np.array(page.evaluate("window.meshprep.state().eye"))
    assert np.allclose(eye, np.clip([100, -100, 50], lo, hi))
    for key in ["w"] * 80 + ["q"] * 80 + ["c"] * 40:
        page.keyboard.press(key)
        e = np.array(page.evaluate("window.meshprep.state().eye"))
        assert (e >= lo - 1e-9).all() and (e <= hi + 1e-9).all()
    page.close()
    # the mouse: a drag across the view moves the eye along the first window, the wheel toward
    # it or away; within the box
    page = open_page(browser, site["url"] + "?time=13:00&size=160x120")
    w = scene.windows[0]
    across, up = np.asarray(w.u) / np.linalg.norm(w.u), np.asarray(w.v) / np.linalg.norm(w.v)
    start = np.array(page.evaluate("window.meshprep.state().eye"))
    page.mouse.move(80, 60)
    page.mouse.down()
    page.mouse.move(40, 40, steps=4)  # 40 px left, 20 px up
    page.mouse.up()
    moved = np.array(page.evaluate("window.meshprep.state().eye")) - start
    assert moved @ across < -0.1 and moved @ up > 0.05, moved
    before = np.array(page.evaluate("window.meshprep.state().eye"))
    page.mouse.wheel(0, -200)
    page.wait_for_timeout(200)
    assert (np.array(page.evaluate("window.meshprep.state().eye")) - before) @ np.asarray(w.normal) > 0.1
    for _ in range(10):
        page.mouse.wheel(0, -5000)
    page.wait_for_timeout(200)
    e = np.array(page.evaluate("window.meshprep.state().eye"))
    assert (e >= lo - 1e-9).all() and (e <= hi + 1e-9).all()
    page.close()
    page = open_page(browser, site["url"] + "?time=13:00&size=160x120&stereo=1&separation=0.08")
    eyes = np.array(page.evaluate("window.meshprep.views()"))
    assert len(eyes) == 2 * len(scene.windows)
    for k, w in enumerate(scene.windows):
        left, right = eyes[2 * k], eyes[2 * k + 1]
        assert np.linalg.norm(right - left) == pytest.approx(0.08)
        assert np.allclose((right - left) / 0.08, np.asarray(w.u) / np.linalg.norm(w.u))  # along the window
    assert canvas(page).shape[1] == 2 * len(scene.windows) * 160 + (2 * len(scene.windows) - 1) * 4
    page.close()


def test_head_positions_move_the_eye_within_the_room(browser, site):
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.web import EYE_MARGIN_M

    scene = load_scene(site["scene"])
    page = open_page(browser, site["url"] + "?time=13:00&size=160x120&heads=1")
    page.wait_for_function("window.meshprep.state().eye[2] > 1.65", timeout=30_000)  # the stream's 2nd/3rd line
    page.wait_for_timeout(500)
    eye = np.array(page.evaluate("window.meshprep.state().eye"))
    lo, hi = np.asarray(scene.room.min) + EYE_MARGIN_M, np.asarray(scene.room.max) - EYE_MARGIN_M
    assert np.allclose(eye, np.clip([-100, 0, 50], lo, hi))  # the last line, clamped
    page.close()


def test_a_missing_or_corrupt_package_says_so(browser, site, tmp_path):
    from meshprep.pipelines.web import make_server

    broken = tmp_path / "site"
    shutil.copytree(site["site"], broken)
    (broken / "baked.glb").write_bytes(b"not a glb at all")
    server = make_server(broken, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        page = open_page(browser, f"http://127.0.0.1:{server.server_address[1]}/index.html")
        assert page.evaluate("document.body.dataset.state") == "error"
        assert "baked.glb" in page.inner_text("#error") and "not a glTF" in page.inner_text("#error")
        page.close()
        (broken / "baked.glb").unlink()
        page = open_page(browser, f"http://127.0.0.1:{server.server_address[1]}/index.html")
        assert "baked.glb" in page.inner_text("#error") and "404" in page.inner_text("#error")
        page.close()
    finally:
        server.shutdown()
        server.server_close()


def test_meshprep_web_refuses_bad_packages_with_exit_2(site, tmp_path):
    r = cli("web", tmp_path / "nothing", "--scene", site["scene"], "-o", tmp_path / "s1")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "nothing" in r.stderr, r.stderr
    bad = tmp_path / "bad"
    shutil.copytree(site["package"], bad)
    (bad / "baked.glb").write_bytes(b"glTF" + b"\x00" * 4)
    r = cli("web", bad, "--scene", site["scene"], "-o", tmp_path / "s2")
    assert r.returncode == 2 and "baked.glb" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "s1").exists() and not (tmp_path / "s2").exists()
    r = cli("serve", tmp_path / "nowhere")
    assert r.returncode == 2 and "nowhere" in r.stderr, r.stderr


def test_the_site_is_self_contained():
    """Nothing in the viewer's files names another host: it works offline."""
    import re

    from meshprep.runtime.shaders import javascript_module

    assets = Path(__file__).resolve().parents[1] / "meshprep" / "runtime" / "web"
    for name, text in [(n, (assets / n).read_text()) for n in ("index.html", "viewer.js")] + [
            ("shaders.js", javascript_module())]:
        assert not re.search(r"https?://", text), name


def test_a_compressed_package_is_decoded_in_the_page(browser, site, small_scene, tmp_path):
    """`bake --compress` (EXT_meshopt_compression, KHR_mesh_quantization): the site carries the
    package as it is (byte for byte, smaller than the plain one), the page decodes it and draws
    what the uncompressed package's page does (the normals quantised within 0.4 deg: within
    1/255 on average)."""
    from meshprep.pipelines.web import _glb_json

    folder, _ = small_scene
    run = site["run"]
    r = cli("bake", run / "cull" / "cull.ply", "--scene", folder / "scene.toml", "--lapse", run / "sky" / "lapse.json",
            "--buffers", run / "buffers", "--filler", run / "split" / "filler_split.ply", "--compress",
            "-o", tmp_path / "packed")
    assert r.returncode == 0, r.stderr
    assert "EXT_meshopt_compression" in _glb_json(tmp_path / "packed" / "baked.glb")["extensionsRequired"]
    r = cli("web", tmp_path / "packed", "--scene", folder / "scene.toml", "-o", tmp_path / "site")
    assert r.returncode == 0, r.stderr
    site_glb = (tmp_path / "site" / "baked.glb").read_bytes()
    assert site_glb == (tmp_path / "packed" / "baked.glb").read_bytes()
    assert len(site_glb) < 0.8 * (site["site"] / "baked.glb").stat().st_size
    packed = served_picture(browser, tmp_path / "site", "?time=13:00&size=160x120")
    page = open_page(browser, site["url"] + "?time=13:00&size=160x120")
    plain = canvas(page).astype(int)
    page.close()
    assert np.abs(packed - plain).mean() <= 1.0


def test_meshprep_serve_serves_the_site_and_the_head_stream(site, tmp_path):
    import socket
    import time
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    heads = tmp_path / "heads.txt"
    heads.write_text("-55 52 1.6\n# a comment\n-54 51 1.5\n")
    proc = subprocess.Popen([sys.executable, "-m", "meshprep", "serve", str(site["site"]), "--port", str(port),
                             "--heads", str(heads)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line, line
        for _ in range(50):
            try:
                page = urllib.request.urlopen(f"http://127.0.0.1:{port}/index.html", timeout=5).read().decode()
                break
            except OSError:
                time.sleep(0.1)
        assert "viewer.js" in page
        glb = urllib.request.urlopen(f"http://127.0.0.1:{port}/baked.glb", timeout=5).read()
        assert glb == (site["site"] / "baked.glb").read_bytes()
        events = urllib.request.urlopen(f"http://127.0.0.1:{port}/heads", timeout=10).read().decode()
        assert [e for e in events.split("\n\n") if e.strip()] == ["data: -55.000000 52.000000 1.600000",
                                                                 "data: -54.000000 51.000000 1.500000"]
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    bad = tmp_path / "bad_heads.txt"
    bad.write_text("1 2\n")
    r = cli("serve", site["site"], "--port", str(port), "--heads", bad)
    assert r.returncode == 2 and "bad_heads.txt" in r.stderr and "line 1" in r.stderr, r.stderr


def test_a_textured_package_in_the_browser(browser, mask_run, tmp_path):
    """The real textured scan baked, in the page: its atlas per fragment, mipmapped, as the
    GLSL runtime draws it (mean <= 2/255, p99 <= 8/255 over the model's pixels)."""
    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.evaluate import step_constants
    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import BakedPackage, Renderer

    scene_path, run = mask_run
    assert cli("web", run / "bake", "--scene", scene_path, "-o", tmp_path / "site").returncode == 0
    web = served_picture(browser, tmp_path / "site", "?time=13:00&size=320x240")
    scene = load_scene(scene_path)
    pkg = BakedPackage.load(run / "bake")
    assert all(b["texture"] is not None for b in pkg.buffers)
    c = step_constants(pkg.lapse["entries"][pkg.entry_at("13:00")])
    renderer = Renderer(pkg, (320, 240))
    try:
        ours = renderer.frame(scene.windows[0], scene.room.center, c).astype(int)
    finally:
        renderer.release()
    cover = render_package(pkg, c, scene.windows[0], scene.room.center, (320, 240))[1]
    d = np.abs(web - ours)[cover]
    assert d.mean(axis=0).max() <= 2 and np.percentile(d, 99, axis=0).max() <= 8, (d.mean(axis=0), d.max())
    assert (web[cover].max(axis=1) - web[cover].min(axis=1)).mean() > 15  # in colour


def baked_site(site, small_scene, work, *flags):
    """The small scene's run baked again with ``flags``, its site served: (dict, server)."""
    from meshprep.pipelines.web import make_server

    folder, _ = small_scene
    run = site["run"]
    r = cli("bake", run / "cull" / "cull.ply", "--scene", folder / "scene.toml", "--lapse", run / "sky" / "lapse.json",
            "--buffers", run / "buffers", "--filler", run / "split" / "filler_split.ply", *flags,
            "-o", work / "bake", "--report", work / "bake.json")
    assert r.returncode == 0, r.stderr
    r = cli("web", work / "bake", "--scene", folder / "scene.toml", "-o", work / "site")
    assert r.returncode == 0, r.stderr
    server = make_server(work / "site", 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return {"url": f"http://127.0.0.1:{server.server_address[1]}/index.html", "package": work / "bake",
            "report": json.loads((work / "bake.json").read_text()), "plain": site["package"]}, server


@pytest.fixture(scope="module")
def continuous(site, small_scene, tmp_path_factory):
    """The small scene's run baked again with --continuous-shadows; its site, served."""
    out, server = baked_site(site, small_scene, tmp_path_factory.mktemp("continuous"), "--continuous-shadows")
    yield out
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def soft(site, small_scene, tmp_path_factory):
    """Baked again with every lighting option: a soft sun (8 rays a vertex and step),
    continuous shadows and bounced sunlight."""
    out, server = baked_site(site, small_scene, tmp_path_factory.mktemp("soft"), "--sun-samples", "8",
                             "--continuous-shadows", "--bounced-sun")
    yield out
    server.shutdown()
    server.server_close()


def test_continuous_shadows_bake_and_render_between_steps(continuous, site):
    """`bake --continuous-shadows`: the same mask as the plain bake, the changes it reports
    recounted from the mask itself (shadow_uint32.npz), and `render` at a time between two
    steps differs from the plain package's (shadows moved) but not at a step's own entry."""
    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.renderer import BakedPackage, Renderer

    rep = continuous["report"]["continuous_shadows"]
    steps = continuous["report"]["shadow_steps"]
    plain_words = np.load(continuous["plain"] / "shadow_uint32.npz")
    words = np.load(continuous["package"] / "shadow_uint32.npz")
    pkg = BakedPackage.load(continuous["package"])
    assert pkg.continuous and rep["subdivisions"] == 32 and rep["changes"] > 1000
    total = 0
    for b in pkg.buffers:  # per buffer vertex, from the mask's uint32 words alone
        assert np.array_equal(words[b["name"]], plain_words[b["name"]])
        w = words[b["name"]].astype(np.uint64)
        bits = np.concatenate([(w[:, k:k + 1] >> np.arange(32, dtype=np.uint64)) & 1 for k in range(w.shape[1])],
                              axis=1)[:, :steps]
        differ = bits[:, 1:] != bits[:, :-1]
        hi = np.floor(b["times"] / 4096.0)
        codes = np.stack([hi, b["times"] - hi * 4096.0], axis=2).reshape(-1, 8).astype(int)
        used = codes != 4095
        assert np.array_equal(used.sum(axis=1), np.minimum(differ.sum(axis=1), 8))
        r, c = np.nonzero(used)
        assert differ[r, codes[r, c] // 32].all()  # every code names a step after which the bit changes
        total += int(differ.sum())
    assert total >= rep["changes"]  # a vertex in two buffers counts twice here
    assert rep["tolerance_minutes"] < 0.5 and rep["bytes_per_vertex"] == rep["mask_bytes_per_vertex"] == 16
    scene = load_scene(site["scene"])
    plain = BakedPackage.load(continuous["plain"])
    ra, rb = Renderer(pkg, (320, 240), shadows="baked"), Renderer(plain, (320, 240), shadows="baked")  # the bits
    try:
        w = scene.windows[0]
        e = pkg.lapse["entries"]
        k = 2 * 40  # a step's own entry: the same picture
        same = [r.frame(w, scene.room.center, p.constants(k)) for r, p in ((ra, pkg), (rb, plain))]
        assert np.abs(same[0].astype(int) - same[1].astype(int)).max() <= 1
        moved = [r.frame(w, scene.room.center, p.constants(k + 0.99)) for r, p in ((ra, pkg), (rb, plain))]
        assert (np.abs(moved[0].astype(int) - moved[1].astype(int)).max(axis=2) > 8).sum() > 20
        assert e[k]["shadow_step"] == e[k + 1]["shadow_step"] == 40
    finally:
        ra.release()
        rb.release()


def page_between(browser, url, pkg, k, shadows="baked"):
    """The page paused half-way between lapse entries k and k + 1, no sky, the sun's shadow
    from ``shadows``: (image, "HH:MM")."""
    minutes = [int(x["time_local"][11:13]) * 60 + int(x["time_local"][14:16]) for x in pkg.lapse["entries"]]
    m = (minutes[k] + minutes[k + 1]) // 2
    hhmm = f"{m // 60:02d}:{m % 60:02d}"
    page = open_page(browser, url + f"?time={hhmm}&size=320x240&sky=0&shadows={shadows}")
    assert page.evaluate("document.body.dataset.state") == "ready", page.evaluate("window.meshprepError")
    web = canvas(page).astype(int)
    page.close()
    return web, hhmm


def side_by_side(scene, draw, gap_value=255):
    """Every window's (240, 320) picture ``draw(window)`` side by side, 4 px gaps, as the page."""
    parts = []
    for j, w in enumerate(scene.windows):
        image = draw(w)
        if j:
            parts.append(np.full((240, 4) + image.shape[2:], gap_value, image.dtype))
        parts.append(image)
    return np.concatenate(parts, axis=1)


def test_continuous_shadows_in_the_browser(browser, continuous, site):
    """The page of a package with continuous shadows drawn from the baked bits (the map is
    continuous by construction), at a time between two steps, against the GLSL runtime at the
    same position (the same bounds as the plain page)."""
    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import BakedPackage, Renderer

    scene = load_scene(site["scene"])
    pkg = BakedPackage.load(continuous["package"])
    k = 81  # between steps 40 and 41, away from the entries' own times
    web, hhmm = page_between(browser, continuous["url"], pkg, k)
    p = pkg.position_at(hhmm)
    assert k < p < k + 1
    c = pkg.constants(p)
    eye = scene.room.center
    r = Renderer(pkg, (320, 240), shadows="baked")
    try:
        ours = side_by_side(scene, lambda w: r.frame(w, eye, c)).astype(int)
        # the step's own mask at the same sun: what the page would show without the change times
        steps = side_by_side(scene, lambda w: r.frame(w, eye, dataclasses.replace(c, subdivisions=0))).astype(int)
    finally:
        r.release()
    cover = side_by_side(scene, lambda w: render_package(pkg, c, w, eye, (320, 240))[1], False)
    d = np.abs(web - ours)[cover]
    assert cover.sum() > 0.2 * cover.size
    assert d.mean(axis=0).max() <= 2 and np.percentile(d, 99, axis=0).max() <= 8, (d.mean(axis=0),
                                                                                    np.percentile(d, 99, axis=0))
    # where the shadows have moved since the step, the page shows them moved
    moved = cover & (np.abs(ours - steps).max(axis=2) > 16)
    assert moved.sum() >= 20, moved.sum()
    assert (np.abs(web - ours).max(axis=2)[moved] <= 8).mean() >= 0.9


def test_a_soft_sun_and_bounced_sunlight_in_the_browser(browser, soft, site):
    """A package with a soft sun, continuous shadows and bounced sunlight, between two
    entries: the page against the GLSL runtime; where the penumbra's shares change the
    picture (against the same package drawn with the bits alone) and where the bounced
    sunlight does (drawn without it), the page shows them."""
    from meshprep.formats.manifest import load_scene
    from meshprep.runtime.renderer import BakedPackage, Renderer

    scene = load_scene(site["scene"])
    pkg = BakedPackage.load(soft["package"])
    assert pkg.soft and pkg.continuous and pkg.bounced_sun and soft["report"]["soft_sun"]["samples"] == 8
    assert all(len(e["sun_bounce_weights"]) == 4 for e in pkg.lapse["entries"])
    web, hhmm = page_between(browser, soft["url"], pkg, 40)
    c = pkg.constants(pkg.position_at(hhmm))
    eye = scene.room.center
    r = Renderer(pkg, (320, 240), shadows="baked")  # the bake's shares (the map makes its own)
    try:
        ours = side_by_side(scene, lambda w: r.frame(w, eye, c)).astype(int)
        unbounced = side_by_side(scene, lambda w: r.frame(w, eye, dataclasses.replace(c, bounce_weights=np.zeros(4))))
        r.soft = False
        hard = side_by_side(scene, lambda w: r.frame(w, eye, c)).astype(int)
    finally:
        r.release()
    unbounced = unbounced.astype(int)
    cover = ours.max(axis=2) > 0
    d = np.abs(web - ours)[cover]
    assert d.mean(axis=0).max() <= 2 and np.percentile(d, 99, axis=0).max() <= 8
    penumbra = cover & (np.abs(ours - hard).max(axis=2) > 16)
    assert penumbra.sum() >= 20, penumbra.sum()
    assert (np.abs(web - ours).max(axis=2)[penumbra] <= 8).mean() >= 0.9
    bounced = cover & (np.abs(ours - unbounced).max(axis=2) > 16)
    assert bounced.sum() >= 0.05 * cover.sum(), bounced.sum()
    assert (np.abs(web - ours).max(axis=2)[bounced] <= 8).mean() >= 0.9


def test_playing_the_day_on_a_slow_link_never_shows_a_black_sky(browser, site):
    """Sky images that arrive slower than the day plays (a slow device or link: 100 kB/s,
    0.3 s a request): 10 s of the day played, sampled every 0.25 s, never a black sky — an
    entry whose image has not arrived is drawn under the last one that has, and the day's
    images load ahead. (Before, only the entry shown and the next were fetched: most of the
    day drew a black dome.)"""
    page = browser.new_page()
    cdp = page.context.new_cdp_session(page)
    cdp.send("Network.enable")
    cdp.send("Network.emulateNetworkConditions", {"offline": False, "latency": 300, "downloadThroughput": 100_000,
                                                  "uploadThroughput": 100_000})
    page.goto(site["url"] + "?time=07:00&size=160x120&period=10&play=1")
    page.wait_for_function("document.body.dataset.state !== 'loading'", timeout=120_000)
    assert page.evaluate("document.body.dataset.state") == "ready"
    seen, worst = set(), 0.0
    for _ in range(40):
        page.wait_for_timeout(250)
        seen.add(page.evaluate("window.meshprep.state().index"))
        image = canvas(page)
        black = float((image.max(axis=2) == 0).mean())  # the dome drawn black: whole regions of 0
        worst = max(worst, black)
    page.close()
    assert len(seen) > 20  # the day played on
    assert worst < 0.01, f"{100 * worst:.1f} % of a frame was black"


def test_the_pages_penumbra_is_the_suns_disc(browser, tmp_path):
    """The analytic edge of tests/test_sunmap.py (a roof's straight edge 30 m above the
    ground, the sun at 60 deg) as a site, in Chromium: the page's share across the penumbra
    within the renderer's bounds of the circle segment the sun's disc makes (mean 4 % of the
    sun, largest 10 %)."""
    from test_sunmap import EYE, SIZE, WINDOW, edge_error, edge_package, sun

    from meshprep.formats.gltf import write_glb
    from meshprep.pipelines.web import ASSETS
    from meshprep.runtime.shaders import javascript_module

    pkg, c = edge_package(), sun()
    site = tmp_path / "site"
    site.mkdir()
    write_glb(site / "baked.glb", [{"name": b["name"], "indices": b["indices"],
                                    "attributes": {"POSITION": b["position"], "NORMAL": b["normal"],
                                                   "COLOR_0": b["albedo"], "_SHADOWMASK": b["mask"],
                                                   "_SHTRANSFER": b["transfer"][:, :4]}} for b in pkg.buffers])
    entry = {"index": 0, "time_local": "2026-06-21T12:00:00+02:00", "shadow_step": 0,
             "sun_direction_enu": [float(x) for x in c.sun_direction], "sun_elevation_deg": 60.0,
             "sun_irradiance_rgb": [50.0, 50.0, 50.0], "sky_sh_rgb": [[0.0, 0.0, 0.0]] * 4, "exposure_stops": -3.0}
    (site / "lapse.json").write_text(json.dumps({"entries": [entry], "sky_per_step": 1, "shadow_steps": 1,
                                                 "sh_order": 1}))
    w = {"name": WINDOW.name, "origin": WINDOW.origin.tolist(), "u": WINDOW.u.tolist(), "v": WINDOW.v.tolist(),
         "normal": WINDOW.normal.tolist(), "pixels": list(SIZE)}
    room = {"min": (EYE - 0.5).tolist(), "max": (EYE + 0.5).tolist(), "center": EYE.tolist(), "margin": 0.0}
    (site / "scene.json").write_text(json.dumps({"name": "edge", "date": "2026-06-21", "room": room, "windows": [w],
                                                 "navigator": {"period_s": 30.0, "loop": True}, "sky": [None]}))
    for name in ("index.html", "viewer.js"):
        (site / name).write_bytes((ASSETS / name).read_bytes())
    (site / "shaders.js").write_text(javascript_module())
    web = served_picture(browser, site, f"?time=12:00&size={SIZE[0]}x{SIZE[1]}&sky=0&shadows=share")
    share = web[..., 0] / 255.0
    assert web.shape[:2] == (SIZE[1], SIZE[0]) and np.ptp(share) > 0.9
    mean, worst = edge_error(share)
    assert mean < 0.04 and worst < 0.10, (mean, worst)
