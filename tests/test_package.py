"""A baked package is self-contained: copied away from its scene (no manifest, no probes), it
draws the frames it drew beside the scene, and those are the frames drawn from the scene's
own probes; its sky dome holds the probes' values exactly; a package without its scene says
what to give."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from meshprep.formats.probes import from_rgbe, read_hdr, to_rgbe


def cli(*args):
    """A command run in this process, as the entry point runs it: its exit status."""
    from meshprep.cli import main

    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def moved(small_scene, small_run, tmp_path_factory):
    """The small run's package copied into a new folder, with a copy of the scene that is then
    deleted: the frame drawn beside the scene, and the moved package."""
    folder, _ = small_scene
    work = tmp_path_factory.mktemp("package")
    scene = work / "scene"
    shutil.copytree(folder, scene)
    beside = work / "beside.png"
    assert cli("render", small_run / "bake", "--scene", scene / "scene.toml", "--time", "13:00", "-o", beside,
               "--size", "320x240", "--report", work / "beside.json") == 0
    package = work / "elsewhere" / "kiosk"
    shutil.copytree(small_run / "bake", package)
    shutil.rmtree(scene)  # no manifest, no probes: only the package is left
    return {"package": package, "beside": beside, "work": work, "scene": folder / "scene.toml",
            "report": json.loads((work / "beside.json").read_text())}


def test_a_moved_package_renders_the_frame_it_rendered_beside_its_scene(moved):
    out = moved["work"] / "moved.png"
    assert cli("render", moved["package"], "--time", "13:00", "-o", out, "--size", "320x240",
               "--report", moved["work"] / "moved.json") == 0
    assert out.read_bytes() == moved["beside"].read_bytes()
    rep = json.loads((moved["work"] / "moved.json").read_text())
    assert rep["scene_from"] == "package" and rep["sky_dome_from"] == "package" and rep["sky_dome"]
    assert moved["report"]["scene_from"] == "scene"


def test_the_package_dome_draws_the_frame_of_the_scene_probes(moved):
    """The frame from the package's dome equals the one drawn, as before packages kept a dome,
    straight from the scene's probe files (read_probe, full resolution)."""
    import imagecodecs

    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.render import SkyImages, compose
    from meshprep.runtime.renderer import BakedPackage, Renderer

    scene = load_scene(moved["scene"])
    package = BakedPackage.load(moved["package"])
    position = package.position_at("13:00")
    entry = package.lapse["entries"][int(position)]
    c = package.constants(position)
    probe = SkyImages(scene)(entry)
    dome = package.scene.dome()(entry)
    assert probe is not None and np.array_equal(dome, probe)  # the probe's values, bit for bit
    r = Renderer(package, (320, 240))
    try:
        frame = compose(r, scene.windows, scene.room.center, c, probe)
    finally:
        r.release()
    assert np.array_equal(frame, imagecodecs.imread(moved["beside"])[..., :3])
    # and the dome is seen: without it the frame differs
    r = Renderer(package, (320, 240))
    try:
        bare = compose(r, scene.windows, scene.room.center, c, None)
    finally:
        r.release()
    assert np.abs(bare.astype(int) - frame).mean() > 5


def test_a_moved_package_makes_the_same_site(moved, small_run):
    """web without the scene writes the site web writes with it, file for file."""
    with_scene, without = moved["work"] / "site_scene", moved["work"] / "site_package"
    assert cli("web", small_run / "bake", "--scene", moved["scene"], "-o", with_scene) == 0
    assert cli("web", moved["package"], "-o", without) == 0
    a = sorted(p.relative_to(with_scene) for p in with_scene.rglob("*") if p.is_file())
    b = sorted(p.relative_to(without) for p in without.rglob("*") if p.is_file())
    assert a == b and len([p for p in a if p.parts[0] == "sky"]) > 3
    for rel in a:
        assert (with_scene / rel).read_bytes() == (without / rel).read_bytes(), rel


def test_a_moved_package_plays_its_day(moved):
    out = moved["work"] / "day.gif"
    assert cli("timelapse", moved["package"], "-o", out, "--size", "64x48", "--every", "8") == 0
    assert out.read_bytes()[:3] == b"GIF"


def test_a_package_without_its_scene_says_what_to_give(moved, tmp_path):
    """A command's words and exit status as the entry point gives them (a process of its own)."""
    old = tmp_path / "old"
    shutil.copytree(moved["package"], old)
    (old / "scene.json").unlink()
    out = tmp_path / "f.png"
    r = subprocess.run([sys.executable, "-m", "meshprep", "render", str(old), "--time", "13:00", "-o", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and not out.exists()
    assert "keeps no scene" in r.stderr and "--scene" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    # a dome image gone: one line naming it
    broken = tmp_path / "broken"
    shutil.copytree(moved["package"], broken)
    gone = sorted((broken / "sky").glob("*.png"))
    for p in gone:
        p.unlink()
    r = subprocess.run([sys.executable, "-m", "meshprep", "render", str(broken), "--time", "13:00", "-o", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 2 and "missing from the package" in r.stderr and not out.exists()


def test_rgbe_keeps_a_radiance_files_values_exactly(shared_hdr):
    """to_rgbe then from_rgbe gives back every value a Radiance file held (a real probe)."""
    image = read_hdr(shared_hdr)
    assert image.size > 10_000 and image.max() > 1.0
    assert np.array_equal(from_rgbe(to_rgbe(image)), image)


@pytest.fixture(params=["pisa.hdr", "kiara_1_dawn_1k.hdr"])
def shared_hdr(request):
    from conftest import shared

    return shared("sky", request.param)


def test_the_model_sky_dome_is_the_clear_sky_image(small_scene):
    """A scene without probes: the package keeps the turbidity, and its dome is the clear-sky
    model's image at each entry's sun, as the scene's (SkyImages) is."""
    import dataclasses

    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.render import SkyImages
    from meshprep.runtime.dome import Dome, dome_files

    folder, _ = small_scene
    scene = dataclasses.replace(load_scene(folder / "scene.toml"), sky=None)
    entries = [{"index": k, "sun_direction_enu": [np.cos(a), 0.3, np.sin(a)], "sun_irradiance_rgb": [900.0, 850.0, 800.0]}
               for k, a in enumerate((0.3, 0.8))]
    doc, files = dome_files(scene, {"entries": entries})
    assert doc["source"] == "model" and files == {}
    dome, want = Dome(json.loads(json.dumps(doc)), folder), SkyImages(scene)
    for e in entries:
        assert np.array_equal(dome(e), want(e))
    assert not np.array_equal(dome(entries[0]), dome(entries[1]))
