"""The README's walkthrough, run as written: from a Draco-compressed scan (the Bali mask,
compressed here with DracoPy) to a kiosk site, every line of the README's block but
``serve`` (which blocks; the web tests serve and load sites), each in a fresh process from
the folder the user would be in."""

import os
import re
import shlex
import subprocess
import sys

import trimesh
from conftest import ROOT, shared
from test_gltf_in import MASK, draco
from test_web import browser, served_picture  # noqa: F401  (browser: the fixture)


def walkthrough_lines():
    """The commands of the README's walkthrough block (the indented lines after its marker)."""
    text = (ROOT / "README.md").read_text()
    at = text.index("<!-- walkthrough:")
    block = text[text.index("\n", at) + 1:]
    lines = []
    for line in block.splitlines():
        if not line.startswith("    "):
            break
        lines.append(line.strip())
    return lines


def test_the_readme_walkthrough_runs_as_written(tmp_path, browser):
    lines = walkthrough_lines()
    assert lines[0].startswith("meshprep init mask.glb") and lines[-1] == "meshprep serve site"
    plain = tmp_path / "plain.glb"
    trimesh.load(str(shared(*MASK)), process=False).export(str(plain))
    (tmp_path / "mask.glb").write_bytes(draco(plain.read_bytes()))
    plain.unlink()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for line in lines[:-1]:
        words = shlex.split(line)
        assert words[0] == "meshprep" and not re.search(r"[|;&<>]", line), line
        r = subprocess.run([sys.executable, "-m", "meshprep", *words[1:]], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (line, r.stderr)
    # what the lines promise: the scene, the run's package and report, the frame, the site
    for path in ("kiosk/scene.toml", "kiosk/layout.png", "run1/report.md", "run1/bake/baked.glb",
                 "run1/bake/lapse.json", "mask_1030.png", "mask_1030.glb", "site/index.html"):
        assert (tmp_path / path).is_file(), path
    report = (tmp_path / "run1" / "report.md").read_text()
    assert "100,000" in report  # the whole scan went in (the Draco file read as 100,000 triangles)
    # the scan's material (roughnessFactor 0.5 in the source file) kept into the package
    from meshprep.formats.gltf import glb_json

    materials = glb_json(tmp_path / "run1" / "bake" / "baked.glb")["materials"]
    assert {(m["pbrMetallicRoughness"]["metallicFactor"], m["pbrMetallicRoughness"]["roughnessFactor"])
            for m in materials} == {(0.0, 0.5)}
    # the kiosk: the site in headless Chromium draws the scan with its atlas, as render does
    import numpy as np

    from meshprep.runtime.raster import render_package
    from meshprep.runtime.renderer import BakedPackage, Renderer

    web = served_picture(browser, tmp_path / "site", "?time=10:30&size=320x240")
    pkg = BakedPackage.load(tmp_path / "run1" / "bake")
    assert all(b["texture"] is not None for b in pkg.buffers)
    w, eye = pkg.scene.windows[0], pkg.scene.room.center
    c = pkg.constants(pkg.position_at("10:30"))
    r = Renderer(pkg, (320, 240))
    try:
        ours = r.frame(w, eye, c).astype(int)
    finally:
        r.release()
    cover = render_package(pkg, c, w, eye, (320, 240))[1]
    d = np.abs(web - ours)[cover]
    assert cover.mean() > 0.05 and d.mean(axis=0).max() <= 2, d.mean(axis=0)
    assert (web[cover].max(axis=1) - web[cover].min(axis=1)).mean() > 15  # the atlas's colours, not a grey
