"""meshprep run: every stage, cached by content; resumes; byte-identical for a seed."""

import json

from meshprep.pipelines.run import run_pipeline

CHEAP = dict(random_rays=200_000, validate=4, pixel_stride=8, transfer_rays=16, bounces=2, times=("12:00",),
             size="128x96", timelapse=False)


def ran(report):
    return [s["stage"] for s in report["stages"] if s["ran"]]


def outputs(folder):
    """Every output file's bytes (reports, with their timings, left out)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.suffix != ".json" and p.name not in ("report.md", ".meshprep-hashes.json")
            or p.name == "lapse.json"}


def test_run_caches_resumes_and_reruns_only_what_changed(small_scene, tmp_path):
    folder, _ = small_scene
    scene = folder / "scene.toml"
    out = tmp_path / "run"
    first = run_pipeline(scene, out, **CHEAP)
    assert ran(first) == ["sky", "split", "lod", "cull", "buffers", "bake", "render"]
    for name in ("lod/lod.ply", "cull/cull.ply", "buffers/buffers.glb", "sky/lapse.json", "bake/baked.glb",
                 "render/frame_1200.png", "report.md", "run_report.json"):
        assert (out / name).is_file(), name
    md = (out / "report.md").read_text()
    assert "| cull | ran |" in md and "missing pixels per view" in md and "![cull: cull.png](cull/cull.png)" in md
    assert ran(run_pipeline(scene, out, **CHEAP)) == []  # nothing changed: all from the cache
    # a bake option: bake and what reads it rerun; the geometry and the sky do not
    changed = {**CHEAP, "transfer_rays": 8}
    assert ran(run_pipeline(scene, out, **changed)) == ["bake", "render"]
    # a cull option: cull and everything downstream of it, not lod or sky
    changed2 = {**changed, "ring": 0}
    assert ran(run_pipeline(scene, out, **changed2)) == ["cull", "buffers", "bake", "render"]
    # an interrupted run: a stage left half-written (no key) is redone, the rest kept
    (out / "bake" / ".key").unlink()
    (out / "render" / ".key").unlink()
    (out / ".render.partial").mkdir()
    (out / ".render.partial" / "junk").write_text("x")
    assert ran(run_pipeline(scene, out, **changed2)) == ["bake", "render"]
    assert not (out / ".render.partial").exists()
    rep = json.loads((out / "run_report.json").read_text())
    assert rep["stage"] == "run" and rep["options"]["cull"]["ring"] == 0


def test_two_runs_with_one_seed_write_the_same_bytes(small_scene, tmp_path):
    import subprocess
    import sys

    folder, _ = small_scene
    args = ["--cull-rays", "200000", "--validate", "4", "--pixel-stride", "8", "--bake-rays", "8", "--bounces", "2",
            "--frames", "12:00", "--frame-size", "128x96", "--seed", "3"]
    for name in ("a", "b"):  # two runs, as a user makes them: two processes
        r = subprocess.run([sys.executable, "-m", "meshprep", "run", str(folder / "scene.toml"), "-o",
                            str(tmp_path / name), *args], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
    a, b = outputs(tmp_path / "a"), outputs(tmp_path / "b")
    differ = [k for k in a if a[k] != b.get(k)]
    assert a.keys() == b.keys() and not differ, differ
    assert "render/day.mp4" in a and "bake/shadow_uint32.npz" in a and "cull/cull.png" in a


def test_the_report_shows_the_pictures_not_the_atlases(small_run, tmp_path):
    """report.md shows each stage's pictures; the texture atlases a stage's meshes carry
    (<stem>_atlas<k>.png beside lod.ply, cull.ply) are not pictures."""
    import json
    import shutil

    from meshprep.pipelines.run import markdown_report
    from meshprep.pipelines.stages import REGISTRY

    rep = json.loads((small_run / "run_report.json").read_text())
    out = tmp_path / "run"
    (out / "lod").mkdir(parents=True)
    shutil.copy(small_run / "lod" / "lod.png", out / "lod" / "lod.png")
    shutil.copy(small_run / "lod" / "lod.png", out / "lod" / "lod_atlas0.png")  # an atlas beside lod.ply
    text = markdown_report(rep, out, REGISTRY)
    assert "(lod/lod.png)" in text and "lod_atlas0" not in text


def test_the_geometry_stages_key_the_model_and_the_room_not_the_sky(small_scene, tmp_path):
    """lod and cull key the manifest's [model] and [room]: a change of the day or the site leaves
    their key (so a run reuses them), one of the room or a window changes it."""
    import re

    from meshprep.formats.manifest import load_scene
    from meshprep.pipelines.run import Store
    from meshprep.pipelines.stages import GEOMETRY, REGISTRY

    folder = small_scene[0]
    text = (folder / "scene.toml").read_text()
    text = re.sub(r'= "((?:temple|sky)/[^"]+|ground\.ply|filler\.ply)"', lambda m: f'= "{folder / m.group(1)}"', text)
    count = iter(range(100))

    def key(edit):
        path = tmp_path / f"s{next(count)}.toml"
        path.write_text(edit(text))
        return Store(load_scene(path), tmp_path, None, REGISTRY, None).digest("scene", GEOMETRY)

    assert [p.sections for p in REGISTRY["lod"].takes if p.upstream == "scene"] == [GEOMETRY]
    assert [p.sections for p in REGISTRY["cull"].takes if p.upstream == "scene"] == [GEOMETRY]
    same = key(lambda t: t)
    assert key(lambda t: t.replace("[lapse]\n", "[lapse]\ndate = 2026-12-21\n")) == same
    assert key(lambda t: t.replace("latitude_deg = 37.9715", "latitude_deg = 40.0")) == same
    assert key(lambda t: t.replace("pixels = [1024, 768]", "pixels = [800, 600]", 1)) != same
    assert key(lambda t: t.replace("max = [-53.0, 54.0, 2.5]", "max = [-53.0, 54.0, 2.6]")) != same
