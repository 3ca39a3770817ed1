"""The web viewer's JavaScript helpers value by value against the Python they stand for, run
in Node.js: the parts of a step a change is placed in, the great-circle blend of the sun, the
lapse at a position between entries (sun, irradiance, sky SH, exposure, shadow position), the
clock; and shaders.js, which meshprep web writes, is the renderer's one definition in GLSL ES."""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from meshprep.bake.shadowtimes import slerp, subdivisions
from meshprep.core.clock import minutes_of, parse_hhmm
from meshprep.runtime.evaluate import constants_at
from meshprep.runtime.shaders import NAMES, javascript_module, shader

VIEWER = Path(__file__).resolve().parents[1] / "meshprep" / "runtime" / "web" / "viewer.js"

SCRIPT = """
import { readFileSync } from "node:fs";
import { subdivisions, slerp, constantsAt, minutesOf, parseHHMM } from "./viewer.js";
import * as shaders from "./shaders.js";
const q = JSON.parse(readFileSync(0, "utf8"));
const out = {
  subdivisions: q.steps.map((n) => subdivisions(n)),
  slerp: q.slerp.map(([a, b, u]) => slerp(a, b, u)),
  constants: q.positions.map((p) => {
    const e = constantsAt(q.lapse, p);
    return [e.sun_direction_enu, e.sun_irradiance_rgb, e.sky_sh_rgb, e.exposure_stops, e.shadow_position];
  }),
  minutes: q.stamps.map((s) => minutesOf(s)),
  hhmm: q.hhmm.map((s) => parseHHMM(s)),
  shaders: Object.fromEntries(Object.entries(shaders)),
};
process.stdout.write(JSON.stringify(out));
"""


@pytest.fixture(scope="module")
def node_viewer(tmp_path_factory):
    """A folder where Node imports viewer.js and the shaders.js meshprep web writes."""
    if shutil.which("node") is None:
        pytest.skip("node is not installed (.ci/run installs Node.js)")
    folder = tmp_path_factory.mktemp("viewer")
    (folder / "package.json").write_text('{"type": "module"}\n')
    shutil.copy(VIEWER, folder / "viewer.js")
    (folder / "shaders.js").write_text(javascript_module())
    (folder / "check.js").write_text(SCRIPT)
    return folder


def run_node(folder, query):
    r = subprocess.run(["node", "check.js"], cwd=folder, input=json.dumps(query), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_the_viewer_helpers_are_the_python_ones(node_viewer, small_run, rng):
    lapse = json.loads((small_run / "bake" / "lapse.json").read_text())
    n = len(lapse["entries"])
    a = rng.normal(size=(40, 3))
    b = rng.normal(size=(40, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    b[0] = a[0]  # the two coincide: the straight blend
    u = rng.random(40)
    positions = [0.0, 1.0, 2.5, 7.3, n / 2 + 0.01, n - 1.5, n - 1.0, n + 3.0, -1.0]
    stamps = [e["time_local"] for e in lapse["entries"][::7]]
    hhmm = ["00:00", "07:30", "13:05", "23:59", "9:15"]
    got = run_node(node_viewer, {"steps": list(range(1, 2048)), "slerp": [[x.tolist(), y.tolist(), float(w)]
                                                                          for x, y, w in zip(a, b, u)],
                                 "lapse": lapse, "positions": positions, "stamps": stamps, "hhmm": hhmm})
    assert got["subdivisions"] == [subdivisions(s) for s in range(1, 2048)]
    assert np.abs(np.array(got["slerp"]) - slerp(a, b, u)).max() < 1e-12
    for p, (d, rgb, sky, stops, step) in zip(positions, got["constants"]):
        c = constants_at(lapse, p)
        assert np.abs(np.array(d) - c.sun_direction).max() < 1e-6, p  # Python's are float32
        assert np.allclose(rgb, c.sun_rgb, rtol=1e-6, atol=1e-6), p
        assert np.allclose(np.array(sky), c.sky_sh, rtol=1e-6, atol=1e-7), p
        assert stops == pytest.approx(c.stops, abs=1e-9), p
        assert step == pytest.approx(min(max(p, 0.0), n - 1.0) / lapse["sky_per_step"], abs=1e-12), p
        assert c.step == min(int(np.floor(step)), lapse["shadow_steps"] - 1), p  # the shadows' step, and
        assert c.fraction == 0.0 or c.step + c.fraction == pytest.approx(step, abs=1e-12), p  # between steps
    assert got["minutes"] == pytest.approx([minutes_of(s) for s in stamps], abs=1e-12)
    assert got["hhmm"] == [parse_hhmm(s) for s in hhmm]


def test_shaders_js_holds_the_renderers_glsl_es(node_viewer):
    """What the viewer compiles is the one definition's GLSL ES text (which the renderer's
    tests run against the numpy evaluator), and the packed data's constants are Python's."""
    from meshprep.bake.shadows import BITS_PER_FLOAT
    from meshprep.bake.shadowtimes import CODE_RANGE

    got = run_node(node_viewer, {"steps": [], "slerp": [], "lapse": {"entries": [{}]}, "positions": [],
                                 "stamps": [], "hhmm": []})["shaders"]
    for name in NAMES:
        assert got[name.upper()] == shader(name, "300 es"), name
    assert got["BITS_PER_FLOAT"] == BITS_PER_FLOAT and got["CODE_RANGE"] == CODE_RANGE
    assert "#version" not in VIEWER.read_text()  # no second copy of a shader in the viewer


MESHOPT_SCRIPT = """
import { readFileSync } from "node:fs";
import { decodeVertexBuffer, decodeIndexBuffer } from "./viewer.js";
const q = JSON.parse(readFileSync(0, "utf8"));
const b64 = (s) => Uint8Array.from(Buffer.from(s, "base64"));
const out = [];
for (const c of q.cases) {
  try {
    const bytes = c.kind === "vertex" ? decodeVertexBuffer(c.count, c.stride, b64(c.data))
      : new Uint8Array(decodeIndexBuffer(c.count, b64(c.data)).buffer);
    out.push(Buffer.from(bytes).toString("base64"));
  } catch (e) { out.push("error: " + e.message); }
}
process.stdout.write(JSON.stringify(out));
"""


def test_the_pages_meshopt_decoder_reads_what_meshoptimizer_writes(node_viewer, rng):
    """The page's decoders of EXT_meshopt_compression's attribute and triangle codecs (written
    from the extension's bitstream specification) against meshoptimizer's own encoders and
    decoder (the Python package): byte for byte, over strides of 4 to 256 bytes and counts
    across the 16-element groups and 256-element blocks, data that takes every delta width
    (zeros, small steps, noise), triangles of a cache-optimised grid and of random order; a
    stream cut short or with a byte too many is an error, not garbage."""
    import base64

    import meshoptimizer

    meshoptimizer.encode_vertex_version(0)  # the version the extension specifies
    cases, want = [], []

    def add(kind, count, data, expect, stride=0):
        cases.append({"kind": kind, "count": int(count), "stride": int(stride),
                      "data": base64.b64encode(bytes(data)).decode()})
        want.append(None if expect is None else base64.b64encode(bytes(expect)).decode())

    for stride in (4, 8, 12, 16, 20, 36, 64, 256):
        for count in (1, 15, 16, 17, 100, 255, 256, 257, 1000):
            for kind in ("zeros", "steps", "noise", "mixed"):
                if kind == "zeros":
                    rows = np.zeros((count, stride), np.uint8)
                elif kind == "steps":  # small deltas: 2- and 4-bit codes
                    rows = np.cumsum(rng.integers(-2, 3, (count, stride)), axis=0).astype(np.uint8)
                elif kind == "noise":  # full bytes
                    rows = rng.integers(0, 256, (count, stride), dtype=np.uint8)
                else:  # float32 positions along a curve: every width, sentinels among small codes
                    t = np.linspace(0, 1, count)[:, None] * np.arange(1, stride // 4 + 1)[None]
                    rows = np.ascontiguousarray(np.sin(3 * t).astype(np.float32)).view(np.uint8).reshape(count, -1)
                rows = np.ascontiguousarray(rows)
                add("vertex", count, meshoptimizer.encode_vertex_buffer(rows, count, stride), rows.tobytes(), stride)
    # triangles: a grid in the vertex cache's order, and a random soup
    n = 40
    idx = np.arange(n * n).reshape(n, n)
    quads = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1)
    grid = np.zeros(quads.size, np.uint32)
    meshoptimizer.optimize_vertex_cache(grid, quads.reshape(-1).astype(np.uint32), quads.size, n * n)
    soup = rng.integers(0, 5000, 3 * 3000).astype(np.uint32)
    for tri in (grid, soup, np.arange(3 * 70000, dtype=np.uint32)):
        data = meshoptimizer.encode_index_buffer(tri, len(tri))
        back = np.asarray(meshoptimizer.decode_index_buffer(len(tri), 4, bytes(data))).view(np.uint32).reshape(-1)
        assert sorted(map(tuple, np.sort(back.reshape(-1, 3), 1))) == sorted(map(tuple, np.sort(tri.reshape(-1, 3), 1)))
        add("index", len(tri), data, back.astype("<u4").tobytes())
    rows = rng.integers(0, 256, (300, 12), dtype=np.uint8)
    data = bytes(meshoptimizer.encode_vertex_buffer(rows, 300, 12))
    add("vertex", 300, data[:len(data) // 2], None, 12)  # cut short
    add("vertex", 300, data[:40] + b"\x00" + data[40:], None, 12)  # a byte too many
    data = bytes(meshoptimizer.encode_index_buffer(grid, len(grid)))
    add("index", len(grid), data[:len(data) - 20], None)
    add("index", len(grid), b"\xe0" + data[1:], None)  # another codec version
    (node_viewer / "meshopt.js").write_text(MESHOPT_SCRIPT)
    r = subprocess.run(["node", "meshopt.js"], cwd=node_viewer, input=json.dumps({"cases": cases}),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout)
    for case, g, w in zip(cases, got, want):
        if w is None:
            assert g.startswith("error: "), (case["kind"], case["count"])
        else:
            assert g == w, (case["kind"], case["count"], case["stride"], g[:80])
