"""The web viewer in a headset, without one: a test double of WebXR (``navigator.xr``, an
immersive session, ``XRWebGLLayer``, viewer poses with each eye's view and projection,
controllers' gamepads) injected into headless Chromium before the page runs. Each eye's
picture against ``meshprep render`` for that eye; a moved pose moves the picture; a pose
outside the room box is clamped; the controllers play, pause, step and change the exposure;
the desktop page's eye driven by an inline session's pose; without WebXR no button."""

import numpy as np
import pytest
from test_web import browser, canvas, open_page, site  # noqa: F401  (the fixtures)

#: the test double: a device whose views, poses, modes and gamepads the test sets in
#: window.__xr; the layer draws into the page's canvas (its framebuffer null), one viewport
#: per view side by side
FAKE_XR = """
(() => {
  const xr = window.__xr = { modes: ["immersive-vr", "inline"], views: [], viewer: null, size: [160, 120],
    inputSources: [], sessions: [] };
  class FakeLayer {
    constructor(session, gl, options) {
      this.options = options;
      this.framebuffer = null;
      gl.canvas.width = xr.size[0] * Math.max(1, xr.views.length);
      gl.canvas.height = xr.size[1];
      this.framebufferWidth = gl.canvas.width;
      this.framebufferHeight = gl.canvas.height;
    }
    getViewport(view) { return { x: view.index * xr.size[0], y: 0, width: xr.size[0], height: xr.size[1] }; }
  }
  class FakeSession extends EventTarget {
    constructor(mode) { super(); this.mode = mode; this.ended = false; this.inputSources = xr.inputSources; }
    updateRenderState(state) { this.renderState = state; }
    async requestReferenceSpace(type) { return { type }; }
    requestAnimationFrame(callback) {  // as the specification has it: no frames without a base layer
      if (!this.ended && this.renderState && this.renderState.baseLayer) {
        setTimeout(() => callback(performance.now(), this.frame()), 10);
      }
      return 1;
    }
    frame() {
      const rigid = (m) => ({ matrix: new Float32Array(m), position: { x: m[12], y: m[13], z: m[14], w: 1 } });
      return { getViewerPose: () => ({
        transform: rigid(xr.viewer || (xr.views[0] || {}).matrix),
        views: xr.views.map((v, index) => ({ index, eye: v.eye, projectionMatrix: new Float32Array(v.projection),
          transform: rigid(v.matrix) })) }) };
    }
    async end() { this.ended = true; this.dispatchEvent(new Event("end")); }
  }
  Object.defineProperty(navigator, "xr", { configurable: true, value: {
    isSessionSupported: async (mode) => xr.modes.includes(mode),
    requestSession: async (mode) => {
      if (!xr.modes.includes(mode)) throw new Error(`${mode} is not supported`);
      const s = new FakeSession(mode);
      xr.sessions.push(s);
      return s;
    } } });
  window.XRWebGLLayer = FakeLayer;
  // the context is compatible with the fake device (the browser's own would wait for a real one)
  WebGL2RenderingContext.prototype.makeXRCompatible = async function () {};
})();
"""

SIZE = (160, 120)


def anchor(scene):
    """The room's placement of the headset's local-floor space (docs/runtime.md): XR (x right, y
    up, -z forward) to ENU, its origin the centre of the room box's floor, forward toward the
    first window, level — typed here from the convention, not taken from the page."""
    n = np.asarray(scene.windows[0].normal, float)
    f = np.array([-n[0], -n[1], 0.0])
    f = f / np.linalg.norm(f) if np.linalg.norm(f) > 1e-6 else np.array([0.0, 1.0, 0.0])
    right = np.array([f[1], -f[0], 0.0])
    A = np.eye(4)
    A[:3, 0], A[:3, 1], A[:3, 2] = right, [0.0, 0.0, 1.0], -f
    lo, hi = np.asarray(scene.room.min, float), np.asarray(scene.room.max, float)
    A[:3, 3] = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]]
    return A


def eye_view(scene, window, eye):
    """A fake XR view through ``window`` from ``eye`` (ENU): the window's off-axis projection
    (as render draws it) and the eye's pose in XR space (column-major lists)."""
    P, V = window.off_axis_projection(np.asarray(eye, float), near=0.05, far=20000.0)
    pose = np.linalg.inv(anchor(scene)) @ np.linalg.inv(V)  # eye -> ENU -> XR
    return {"projection": P.T.ravel().tolist(), "matrix": pose.T.ravel().tolist()}


def xr_page(browser, url):  # noqa: F811
    page = browser.new_page()
    page.add_init_script(FAKE_XR)
    page.goto(url)
    page.wait_for_function("document.body.dataset.state !== 'loading'", timeout=120_000)
    assert page.evaluate("document.body.dataset.state") == "ready", page.evaluate("window.meshprepError")
    return page


def set_views(page, views, size=SIZE):
    page.evaluate("([v, s]) => { window.__xr.views = v; window.__xr.size = s; }", [views, list(size)])


def next_frames(page, n=3):
    """Wait for ``n`` more frames of the session."""
    k = page.evaluate("window.meshprep.xrFrames()")
    page.wait_for_function(f"window.meshprep.xrFrames() >= {k + n}", timeout=60_000)


@pytest.fixture(scope="module")
def package(site):  # noqa: F811
    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.render import SkyImages
    from meshprep.runtime.renderer import BakedPackage

    scene = load_scene(site["scene"])
    pkg = BakedPackage.load(site["package"])
    entry = pkg.lapse["entries"][pkg.entry_at("13:00")]
    return scene, pkg, entry, SkyImages(scene)(entry)


def renders(pkg, entry, sky, window, eyes, size=SIZE):
    from meshprep.runtime.evaluate import step_constants
    from meshprep.runtime.renderer import Renderer

    r = Renderer(pkg, size)
    try:
        return [r.frame(window, e, step_constants(entry), sky, size).astype(int) for e in eyes]
    finally:
        r.release()


def test_each_eye_in_immersive_mode_is_meshprep_render_for_that_eye(browser, site, package):  # noqa: F811
    """Enter immersive mode through the page's button; both eyes (64 mm apart through the first
    window, each with the window's projection from it) equal render from that eye: mean <=
    2/255 per channel over the whole view (model and sky), as the page's desktop picture does.
    A moved pose moves the picture (and equals render from there); a pose outside the room
    box is drawn from the clamped position."""
    from meshprep.pipelines.web import EYE_MARGIN_M
    from meshprep.runtime.renderer import stereo_eyes

    scene, pkg, entry, sky = package
    w = scene.windows[0]
    page = xr_page(browser, site["url"] + "?time=13:00&size=160x120")
    assert page.is_visible("#xr")
    eyes = stereo_eyes(w, scene.room.center)
    set_views(page, [dict(eye_view(scene, w, e), eye=side) for e, side in zip(eyes, ("left", "right"))])
    page.click("#xr")
    page.wait_for_function("window.meshprep.inXR()", timeout=60_000)
    next_frames(page)
    # the renderer's clip distances, not WebXR's default far plane of 1 km
    assert page.evaluate("[window.__xr.sessions[0].renderState.depthNear, window.__xr.sessions[0].renderState.depthFar]") \
        == [0.05, 20000.0]
    got = canvas(page).astype(int)
    ours = renders(pkg, entry, sky, w, eyes)
    for k in range(2):
        d = np.abs(got[:, k * SIZE[0]:(k + 1) * SIZE[0]] - ours[k])
        assert d.mean(axis=(0, 1)).max() <= 2.0, (k, d.mean(axis=(0, 1)))
    assert np.abs(ours[0] - ours[1]).mean() > 0.5  # the two eyes differ: the check tells them apart
    # the head moves 30 cm to the right and 20 cm down: the picture moves with it
    right = np.asarray(w.u) / np.linalg.norm(w.u)
    moved = [e + 0.3 * right - np.array([0, 0, 0.2]) for e in eyes]
    set_views(page, [dict(eye_view(scene, w, e), eye=side) for e, side in zip(moved, ("left", "right"))])
    next_frames(page)
    got2 = canvas(page).astype(int)
    after = renders(pkg, entry, sky, w, moved)
    assert np.abs(got2 - got).mean() > 2.0
    for k in range(2):
        d = np.abs(got2[:, k * SIZE[0]:(k + 1) * SIZE[0]] - after[k])
        assert d.mean(axis=(0, 1)).max() <= 2.0, (k, d.mean(axis=(0, 1)))
    # outside the room box: the page draws from the box (less its margin), with the device's projection
    lo, hi = np.asarray(scene.room.min) + EYE_MARGIN_M, np.asarray(scene.room.max) - EYE_MARGIN_M
    out = scene.room.center + np.asarray(w.normal) * (np.linalg.norm(hi - lo) + 1.0)  # behind the room's back wall
    assert ((out < lo) | (out > hi)).any()
    P = eye_view(scene, w, out)["projection"]
    clamped = np.clip(out, lo, hi)
    pose_at = lambda e: eye_view(scene, w, e)["matrix"]  # noqa: E731
    set_views(page, [{"projection": P, "matrix": pose_at(out), "eye": "left"}], size=SIZE)
    next_frames(page)
    outside = canvas(page).astype(int)
    set_views(page, [{"projection": P, "matrix": pose_at(clamped), "eye": "left"}], size=SIZE)
    next_frames(page)
    inside = canvas(page).astype(int)
    assert np.array_equal(outside, inside)
    assert (np.abs(inside[:, :SIZE[0]] - inside[0, -1]).max(axis=-1) > 8).mean() > 0.5  # the site, not the wall
    assert np.allclose(page.evaluate("window.meshprep.state().eye"), clamped, atol=1e-4)
    page.evaluate("window.meshprep.exitXR()")
    page.wait_for_function("!window.meshprep.inXR()", timeout=60_000)
    page.close()


def test_the_controllers_play_pause_step_and_change_the_exposure(browser, site, package):  # noqa: F811
    scene, _, _, _ = package
    w = scene.windows[0]
    page = xr_page(browser, site["url"] + "?time=13:00&size=160x120")
    set_views(page, [dict(eye_view(scene, w, scene.room.center), eye="left")])
    page.evaluate("""() => { window.__xr.inputSources.push({ handedness: 'right', gamepad: {
        buttons: [0, 1, 2, 3, 4].map(() => ({ pressed: false })), axes: [0, 0, 0, 0] } }); }""")
    page.click("#xr")
    page.wait_for_function("window.meshprep.inXR()", timeout=60_000)
    next_frames(page)

    def press(button=None, stick=None):
        if button is not None:
            page.evaluate(f"window.__xr.inputSources[0].gamepad.buttons[{button}].pressed = true")
        if stick is not None:
            page.evaluate(f"window.__xr.inputSources[0].gamepad.axes[3] = {stick}")
        next_frames(page)
        page.evaluate("() => { const g = window.__xr.inputSources[0].gamepad; g.buttons.forEach((b) => b.pressed = false);"
                      " g.axes[3] = 0; }")
        next_frames(page)
        return page.evaluate("window.meshprep.state()")

    s0 = page.evaluate("window.meshprep.state()")
    assert not s0["playing"]
    s = press(button=1)  # squeeze: a step on, once however long it is held
    assert s["index"] == s0["index"] + 1
    s = press(button=4)  # A: a step back
    assert s["index"] == s0["index"]
    s = press(stick=-0.9)  # the thumbstick up: half a stop brighter
    assert s["stops"] == pytest.approx(s0["stops"] + 0.5)
    s = press(button=3)  # its press: automatic exposure again
    assert not s["manual"] and s["stops"] == pytest.approx(s0["stops"])
    s = press(stick=0.9)  # down: half a stop darker
    assert s["stops"] == pytest.approx(s0["stops"] - 0.5)
    s = press(button=0)  # the trigger: plays
    assert s["playing"]
    s = press(button=0)  # and pauses
    assert not s["playing"]
    page.close()


def test_an_inline_session_s_pose_drives_the_desktop_page_s_eye(browser, site, package):  # noqa: F811
    """?track=xr: the page's off-axis window follows the viewer pose of an inline session (a
    phone, a tracked display) through the same room anchoring, clamped to the room box; the
    picture is render's from that eye."""
    from meshprep.pipelines.web import EYE_MARGIN_M

    scene, pkg, entry, sky = package
    lo, hi = np.asarray(scene.room.min) + EYE_MARGIN_M, np.asarray(scene.room.max) - EYE_MARGIN_M
    page = browser.new_page()
    page.add_init_script(FAKE_XR)
    A = anchor(scene)
    target = scene.room.center + np.array([0.2, -0.1, 0.15])
    pose = np.eye(4)
    pose[:3, 3] = (np.linalg.inv(A) @ np.append(target, 1.0))[:3]
    page.add_init_script(f"window.__xr.viewer = {pose.T.ravel().tolist()};")
    page.goto(site["url"] + "?time=13:00&size=160x120&window=" + scene.windows[0].name + "&track=xr")
    page.wait_for_function("document.body.dataset.state !== 'loading'", timeout=120_000)
    assert page.evaluate("document.body.dataset.state") == "ready", page.evaluate("window.meshprepError")
    next_frames(page)
    assert np.allclose(page.evaluate("window.meshprep.state().eye"), target, atol=1e-4)
    got = canvas(page).astype(int)
    d = np.abs(got - renders(pkg, entry, sky, scene.windows[0], [target])[0])
    assert d.mean(axis=(0, 1)).max() <= 2.0, d.mean(axis=(0, 1))
    far = np.eye(4)
    far[:3, 3] = (np.linalg.inv(A) @ np.append(scene.room.center + [50.0, 0, 0], 1.0))[:3]
    page.evaluate(f"window.__xr.viewer = {far.T.ravel().tolist()}")
    next_frames(page)
    assert np.allclose(page.evaluate("window.meshprep.state().eye"), np.clip(scene.room.center + [50.0, 0, 0], lo, hi),
                       atol=1e-4)
    page.close()


def test_without_webxr_the_page_offers_no_immersive_mode(browser, site):  # noqa: F811
    page = open_page(browser, site["url"] + "?time=13:00&size=160x120")
    assert not page.is_visible("#xr")
    assert page.evaluate("navigator.xr === undefined || !window.meshprep.inXR()")
    page.close()
