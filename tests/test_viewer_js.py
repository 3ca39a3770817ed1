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
