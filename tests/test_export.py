"""meshprep export: a baked package as a standard glTF with a time's light baked in, shown by
stock viewers as ``meshprep render`` draws it — three.js (GLTFLoader 0.170 in headless
Chromium) and Blender (bpy from PyPI, its own glTF importer, Cycles), each against the
GLSL renderer through the same window from the same eye; and the Khronos validator."""

import base64
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from test_gltf import validate
from test_web import browser  # noqa: F401  (the fixture)

THREE = ROOT / "tools" / "gltf" / "node_modules" / "three"
BLENDER_PYTHON = ROOT / "tools" / "blender" / ".venv" / "bin" / "python"

#: a page that draws one GLB with three.js's GLTFLoader through a given projection and view
#: (column-major, glTF's y-up world), no lights, no tone mapping, sRGB output, no antialiasing
PAGE = """<!doctype html><html><body style="margin:0"><canvas id="c"></canvas>
<script type="importmap">{"imports": {"three": "/three/build/three.module.js",
"three/addons/": "/three/examples/jsm/"}}</script>
<script type="module">
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
const q = JSON.parse(decodeURIComponent(location.hash.slice(1)));
const canvas = document.getElementById("c");
const renderer = new THREE.WebGLRenderer({canvas, antialias: false, preserveDrawingBuffer: true});
renderer.setPixelRatio(1);
renderer.setSize(q.w, q.h, false);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0, 0, 0);
const camera = new THREE.Camera();
camera.projectionMatrix.fromArray(q.projection);
camera.projectionMatrixInverse.copy(camera.projectionMatrix).invert();
camera.matrixWorldInverse.fromArray(q.view);
camera.matrixWorld.copy(camera.matrixWorldInverse).invert();
camera.matrixAutoUpdate = false;
camera.matrixWorldAutoUpdate = false;
new GLTFLoader().load("/model.glb", (gltf) => {
  scene.add(gltf.scene);
  renderer.render(scene, camera);
  document.body.dataset.state = "ready";
}, undefined, (e) => { window.failure = String(e); document.body.dataset.state = "error"; });
</script></body></html>"""


def cli(*args):
    return subprocess.run([sys.executable, "-m", "meshprep", *map(str, args)], capture_output=True, text=True,
                          timeout=600)


def camera(pkg):
    """The package's first window and room centre: (window, eye, projection, glTF view, the
    view's size: 320 wide at the window's aspect)."""
    from meshprep.formats.gltf import _R_ENU_TO_GLTF
    from meshprep.pipelines.render import view_of
    from meshprep.runtime.renderer import view_sizes

    scene = view_of(pkg, None)
    w, eye = scene.windows[0], scene.room.center
    P, V = w.off_axis_projection(eye, near=0.05, far=20000.0)
    R = np.eye(4)
    R[:3, :3] = _R_ENU_TO_GLTF  # the file's root node: ENU to y-up
    return w, eye, P, V @ R.T, view_sizes((320, 0), [w])[0]


def three_view(browser, glb, P, V, size):  # noqa: F811
    """uint8 (H, W, 3): ``glb`` drawn by three.js in the browser (files served from disk)."""
    import imagecodecs

    page = browser.new_page()

    def handle(route):
        path = route.request.url.split("http://meshprep.test", 1)[1].split("#")[0]
        if path == "/index.html":
            return route.fulfill(body=PAGE, content_type="text/html")
        f = THREE / path[len("/three/"):] if path.startswith("/three/") else Path(glb) if path == "/model.glb" else None
        if f is None or not f.is_file():
            return route.fulfill(status=404, body="")
        return route.fulfill(body=f.read_bytes(),
                             content_type="text/javascript" if f.suffix == ".js" else "application/octet-stream")

    page.route("http://meshprep.test/**", handle)
    q = {"w": size[0], "h": size[1], "projection": P.T.ravel().tolist(), "view": V.T.ravel().tolist()}
    page.goto("http://meshprep.test/index.html#" + json.dumps(q))
    page.wait_for_function("document.body.dataset.state", timeout=120_000)
    assert page.evaluate("document.body.dataset.state") == "ready", page.evaluate("window.failure")
    data = page.evaluate("document.getElementById('c').toDataURL('image/png')")
    page.close()
    return imagecodecs.png_decode(base64.b64decode(data.split(",", 1)[1]))[..., :3]


def rendered(pkg, c, w, eye, size):
    """``meshprep render``'s picture (no sky dome) and the model's pixels (the CPU raster's)."""
    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import Renderer

    r = Renderer(pkg, size, shadows="baked")  # an export holds the light per vertex, the bake's shadows
    try:
        image = r.frame(w, eye, c, None, size)
    finally:
        r.release()
    return image, render_package(pkg, c, w, eye, size)[1]


@pytest.fixture(scope="module")
def packages(small_run, mask_run):
    return {"small": small_run / "bake", "mask": mask_run[1] / "bake"}


@pytest.fixture(scope="module")
def exports(packages, tmp_path_factory):
    """Each package exported at 13:00 and at 07:30, and the small one's day mean."""
    work = tmp_path_factory.mktemp("export")
    out = {}
    for name, pkg in packages.items():
        for hhmm in ("13:00", "07:30"):
            path = work / f"{name}_{hhmm.replace(':', '')}.glb"
            r = cli("export", pkg, "--time", hhmm, "-o", path, "--report", path.with_suffix(".json"))
            assert r.returncode == 0, r.stderr
            out[name, hhmm] = path
    path = work / "small_mean.glb"
    r = cli("export", packages["small"], "--day-mean", "-o", path, "--report", path.with_suffix(".json"))
    assert r.returncode == 0, r.stderr
    out["small", "mean"] = path
    return out


def test_three_js_shows_the_export_as_render_draws_it(browser, packages, exports):  # noqa: F811
    """The export at 13:00 in three.js against render at 13:00: mean <= 3/255 per channel over
    the model's pixels, for the untextured small scene and the textured scan (its atlas
    brightened, mipmapped on both sides). The 07:30 export is not 13:00's picture: the check
    tells two times apart."""
    from meshprep.runtime.renderer import BakedPackage

    for name, folder in packages.items():
        pkg = BakedPackage.load(folder)
        w, eye, P, V, size = camera(pkg)
        ours, cover = rendered(pkg, pkg.constants(pkg.position_at("13:00")), w, eye, size)
        assert cover.mean() > 0.05, name
        d = np.abs(three_view(browser, exports[name, "13:00"], P, V, size).astype(int) - ours.astype(int))[cover]
        assert d.mean(axis=0).max() <= 3.0, (name, d.mean(axis=0), np.percentile(d, 99, axis=0))
        other = np.abs(three_view(browser, exports[name, "07:30"], P, V, size).astype(int) - ours.astype(int))[cover]
        assert other.mean(axis=0).max() > 6.0, (name, other.mean(axis=0))


def test_three_js_shows_the_day_mean_as_the_mean_of_the_day_s_frames(browser, packages, exports):  # noqa: F811
    """--day-mean against every lapse entry rendered and averaged in linear light (each at
    its automatic exposure, as the day plays): mean <= 3/255 over the model's pixels."""
    from meshprep.core.colour import srgb_to_linear
    from meshprep.runtime.evaluate import srgb
    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import BakedPackage, Renderer

    pkg = BakedPackage.load(packages["small"])
    w, eye, P, V, size = camera(pkg)
    r = Renderer(pkg, size, shadows="baked")
    total = np.zeros((size[1], size[0], 3))
    try:
        for k in range(len(pkg.lapse["entries"])):
            total += srgb_to_linear(r.frame(w, eye, pkg.constants(k), None, size) / 255.0)
    finally:
        r.release()
    mean = np.round(srgb(total / len(pkg.lapse["entries"])) * 255)
    cover = render_package(pkg, pkg.constants(0), w, eye, size)[1]
    d = np.abs(three_view(browser, exports["small", "mean"], P, V, size).astype(int) - mean)[cover]
    assert d.mean(axis=0).max() <= 3.0, d.mean(axis=0)
    noon = np.abs(three_view(browser, exports["small", "13:00"], P, V, size).astype(int) - mean)[cover]
    assert noon.mean(axis=0).max() > d.mean(axis=0).max() + 2, (noon.mean(axis=0), d.mean(axis=0))


def test_the_export_is_plain_gltf_that_the_validator_passes(exports):
    """0 errors and 0 warnings (and no infos or hints); only standard attributes; every
    material unlit; the light recorded in the file; the atlas brightened where the light
    exceeds 1 and the report's error at the vertices small."""
    for key, path in exports.items():
        issues = validate(path)
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, (key, issues["messages"][:5])
        from test_gltf import glb_json

        doc = glb_json(path)
        names = {a for m in doc["meshes"] for p in m["primitives"] for a in p["attributes"]}
        assert names <= {"POSITION", "NORMAL", "COLOR_0", "TEXCOORD_0"} and "COLOR_0" in names, (key, names)
        assert doc["extensionsUsed"] == ["KHR_materials_unlit"] and "extensionsRequired" not in doc
        assert all("KHR_materials_unlit" in m["extensions"] for m in doc["materials"])
        assert all("material" in p for m in doc["meshes"] for p in m["primitives"])
        light = doc["asset"]["extras"]["meshprep"]["light"]
        assert light["light"] == ("day mean" if key[1] == "mean" else "time")
    report = json.loads(exports["mask", "13:00"].with_suffix(".json").read_text())
    assert report["atlases"] and report["atlases"][0]["scale"] > 1 and not report["atlases"][0]["unchanged"]
    assert 0 < report["textured_vertex_error"]["mean_255"] <= 3.0
    assert report["untextured_face_centre_error"] is None
    small = json.loads(exports["small", "13:00"].with_suffix(".json").read_text())
    assert 0 < small["untextured_face_centre_error"]["mean_255"] <= 3.0 and not small["atlases"]


def test_export_refuses_what_it_cannot_do_with_exit_2(packages, tmp_path):
    out = tmp_path / "m.glb"
    for args, words in ((("--time", "13:00", "--day-mean"), "one of them"), ((), "one of them"),
                        (("--time", "25:00"), "HH:MM"), (("--time", "13:00", "-o", tmp_path / "m.ply"), ".glb")):
        r = cli("export", packages["small"], "-o", out, *args)
        assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
    r = cli("export", tmp_path, "--time", "13:00", "-o", out)
    assert r.returncode == 2 and "baked.glb" in r.stderr, r.stderr
    assert not out.exists() and not list(tmp_path.glob("*.tmp*"))


BLENDER_SCRIPT = r"""
import json, sys
import bpy
from mathutils import Matrix
glb, out, q = sys.argv[-3], sys.argv[-2], json.loads(sys.argv[-1])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=glb)
scene = bpy.context.scene
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = q["samples"]
scene.cycles.use_denoising = False
scene.cycles.max_bounces = 0
scene.cycles.pixel_filter_type = "BOX"
scene.cycles.filter_width = 1.0
scene.render.resolution_x, scene.render.resolution_y = q["w"], q["h"]
scene.render.resolution_percentage = 100
scene.render.film_transparent = False
scene.view_settings.view_transform = "Standard"
scene.view_settings.look = "None"
scene.view_settings.exposure = 0.0
scene.view_settings.gamma = 1.0
scene.display_settings.display_device = "sRGB"
scene.sequencer_colorspace_settings.name = "sRGB"
world = bpy.data.worlds.new("black")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs[1].default_value = 0.0
scene.world = world
cam = bpy.data.cameras.new("window")
cam.sensor_fit = "HORIZONTAL"
cam.sensor_width = 36.0
cam.lens = q["lens"]
cam.shift_x, cam.shift_y = q["shift"]
cam.clip_start, cam.clip_end = 0.05, 20000.0
obj = bpy.data.objects.new("window", cam)
scene.collection.objects.link(obj)
obj.matrix_world = Matrix(q["camera_to_world"])
scene.camera = obj
scene.render.image_settings.file_format = "PNG"
scene.render.image_settings.color_depth = "8"
scene.render.filepath = out
bpy.ops.render.render(write_still=True)
"""


def blender_camera(P, V, size):
    """Blender's camera for an off-axis projection ``P`` and view ``V`` (Blender's z-up world,
    which is ENU: its glTF importer stands glTF's y-up back up): the lens for the frustum's
    width, the shift for its centre, the camera's pose."""
    W, H = size
    # P maps x_ndc = (2n/(r-l)) x/(-z) + (r+l)/(r-l): a sensor of width 36 at focal length f
    sx, ox = P[0, 0], P[0, 2]
    sy, oy = P[1, 1], P[1, 2]
    assert abs(sy * H / W - sx) < 2.0 / H * sx, "a stretched frustum: the view's pixels must match its aspect"
    lens = 36.0 * sx / 2.0
    # shift in units of the larger sensor dimension (the width here): the centre at ndc -(r+l)/(r-l)
    return {"lens": lens, "shift": [ox / 2.0, oy / 2.0 * H / W], "camera_to_world": np.linalg.inv(V).tolist()}


@pytest.fixture(scope="module")
def blender():
    if not BLENDER_PYTHON.is_file():
        pytest.skip(f"no Blender (bpy) at {BLENDER_PYTHON}: python3 -m venv tools/blender/.venv && "
                    "tools/blender/.venv/bin/pip install bpy (.ci/run does)")
    return BLENDER_PYTHON


def blender_view(python, glb, P, V, size, out, samples=16):
    import imagecodecs

    q = {"w": size[0], "h": size[1], "samples": samples, **blender_camera(P, V, size)}
    r = subprocess.run([str(python), "-c", BLENDER_SCRIPT, str(glb), str(out), json.dumps(q)], capture_output=True,
                       text=True, timeout=600, env=dict(os.environ, PYTHONNOUSERSITE="1"))
    assert r.returncode == 0 and Path(out).is_file(), r.stdout[-2000:] + r.stderr[-2000:]
    return imagecodecs.imread(str(out))[..., :3]


def blocks(image, cover, k=4):
    """``image``'s k x k block means and the blocks wholly inside ``cover``."""
    H, W = (cover.shape[0] // k) * k, (cover.shape[1] // k) * k
    a = image[:H, :W].astype(np.float64).reshape(H // k, k, W // k, k, 3).mean(axis=(1, 3))
    return a, cover[:H, :W].reshape(H // k, k, W // k, k).all(axis=(1, 3))


def test_blender_shows_the_export_as_render_draws_it(blender, packages, exports, tmp_path):
    """Blender's glTF importer and Cycles (no bounces, Standard view transform, a black world)
    at 13:00 against render at 13:00, for the untextured and the textured package: mean <=
    3/255 per channel over the 4 x 4 pixel blocks inside the model — Cycles integrates each
    pixel's area (16 samples, antialiased; its textures unmipmapped), render samples each
    pixel's centre and its mip chain, so single pixels of a minified atlas differ by its
    detail; the blocks compare the colour. 07:30's export is told apart."""
    from meshprep.runtime.renderer import BakedPackage

    for name, folder in packages.items():
        pkg = BakedPackage.load(folder)
        w, eye, P, V, size = camera(pkg)
        ours, cover = rendered(pkg, pkg.constants(pkg.position_at("13:00")), w, eye, size)
        b, inside = blocks(ours, cover)
        assert inside.sum() > 100, name
        Venu = w.off_axis_projection(eye, near=0.05, far=20000.0)[1]  # Blender's world is ENU (z up)
        theirs = blender_view(blender, exports[name, "13:00"], P, Venu, size, tmp_path / f"{name}.png")
        d = np.abs(blocks(theirs, cover)[0] - b)[inside]
        assert d.mean(axis=0).max() <= 3.0, (name, d.mean(axis=0), np.percentile(d, 99, axis=0))
        other = blender_view(blender, exports[name, "07:30"], P, Venu, size, tmp_path / f"{name}_0730.png")
        assert np.abs(blocks(other, cover)[0] - b)[inside].mean(axis=0).max() > 6.0, name
