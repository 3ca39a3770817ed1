import json
import subprocess
import sys

import pytest

COMMANDS = ["synth", "split", "lod", "cull", "refine", "buffers", "sky", "bake", "render", "timelapse", "view", "web",
            "serve", "check", "run", "demo"]


def meshprep(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "meshprep", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=600)


def test_help_lists_every_command():
    r = meshprep("--help")
    assert r.returncode == 0
    listed = [line.split()[0] for line in r.stdout.split("Commands:")[1].splitlines() if line.startswith("  ")
              and not line.startswith("     ")]
    assert set(COMMANDS) <= set(listed)
    from meshprep.cli import main

    for name in COMMANDS:  # in this process: the entry point itself was run above
        assert main([name, "--help"]) == 0, name


@pytest.mark.parametrize("args, words", [
    (["synth", "{tmp}/full", "--scale", "huge"], "Invalid value for '--scale'"),
    (["synth"], "Missing argument 'OUTDIR'"),
    (["synth", "{tmp}/full"], "not empty"),
    (["check", "{tmp}/nope.toml"], "no such manifest"),
    (["check", "{tmp}/bad.toml"], "[site.latitude_deg]"),
    (["synth", "{tmp}/x", "--bogus"], "No such option"),
    (["split", "{tmp}/none.obj", "-o", "{tmp}/o.ply", "--max-edge", "1"], "no such file"),
    (["lod", "{tmp}/bad.toml", "-o", "{tmp}/o.ply"], "[site.latitude_deg]"),
    (["buffers", "{tmp}/full/keep.txt", "-o", "{tmp}/b"], "unknown mesh format"),
    (["sky", "{tmp}/bad.toml", "-o", "{tmp}/l.json"], "[site.latitude_deg]"),
])
def test_bad_input_one_line_exit_2(tmp_path, args, words):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    (tmp_path / "bad.toml").write_text('[site]\nlatitude_deg = 123\nlongitude_deg = 0\ndate = 2026-01-01\n'
                                       'timezone = "UTC"\n[model]\nchunks = "*.ply"\n[room]\nmin=[0,0,0]\nmax=[1,1,1]\n'
                                       'window = [{origin=[1,1,0], u=[0,-1,0], v=[0,0,1]}]\n')
    r = meshprep(*[a.format(tmp=tmp_path) for a in args])
    assert r.returncode == 2, r.stderr
    assert words in r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert (tmp_path / "full" / "keep.txt").read_text() == "mine"  # inputs untouched


def test_synth_cli_report_and_check(tmp_path):
    r = meshprep("synth", tmp_path / "s", "--report", tmp_path / "r.json", "--minutes", "60")
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "r.json").read_text())
    for key in ("stage", "input_triangles", "output_triangles", "seconds"):
        assert key in rep
    assert rep["stage"] == "synth" and rep["sky_images"] < 25
    c = meshprep("check", tmp_path / "s" / "scene.toml", "--report", tmp_path / "c.json")
    assert c.returncode == 0, c.stderr
    assert "valid" in c.stdout and json.loads((tmp_path / "c.json").read_text())["chunk_triangles"] > 100_000


def test_failed_synth_leaves_nothing(tmp_path, monkeypatch):
    import meshprep.pipelines.synth as synth_mod
    from meshprep.pipelines.command import synth

    def boom(*a, **k):
        raise RuntimeError("sky failed")

    monkeypatch.setattr(synth_mod, "sky_day", boom)
    with pytest.raises(RuntimeError):
        synth(tmp_path / "out", "small", 0)
    assert list(tmp_path.iterdir()) == []


def test_demo_ends_with_pictures(tmp_path):
    import imagecodecs

    r = meshprep("demo", "-o", tmp_path / "demo")
    assert r.returncode == 0, r.stderr
    assert "overview.png" in r.stdout and "frame_1315.png" in r.stdout
    overview = imagecodecs.imread(tmp_path / "demo" / "overview.png")
    assert overview.shape[0] >= 600 and overview[..., :3].std() > 20  # a real picture, not blank
    for name in ("window_east.png", "window_south.png", "sky_day.png", "cull/cull.png", "render/frame_0730.png",
                 "render/frame_1315.png", "render/frame_1900.png", "render/day.mp4", "report.md"):
        assert (tmp_path / "demo" / name).stat().st_size > 1000, name
    rep = json.loads((tmp_path / "demo" / "demo_report.json").read_text())
    assert rep["stage"] == "demo" and all(s["status"] == "done" for s in rep["stages"])
    assert [s["stage"] for s in rep["stages"]][:7] == ["synth", "check", "sky", "split", "lod", "cull", "buffers"]
    # a second run replaces its own outputs; the stages come from the cache (same content)
    assert meshprep("demo", "-o", tmp_path / "demo").returncode == 0
    rep = json.loads((tmp_path / "demo" / "demo_report.json").read_text())
    assert all(s["status"] == "done (cached)" for s in rep["stages"][2:-1])


def test_outputs_have_ordinary_permissions(tmp_path):
    import os
    import stat

    from meshprep.infra.atomic import atomic_dir, write_text

    mask = os.umask(0o022)
    try:
        write_text(tmp_path / "a.txt", "x")
        with atomic_dir(tmp_path / "d") as d:
            (d / "f").write_text("y")
    finally:
        os.umask(mask)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o755


def test_command_line_habits(small_scene, tmp_path):
    """-V, --output, --report - (the JSON alone on standard output), -q, -v (log records on
    standard error), and a multi-value option before the positional argument."""
    from meshprep import __version__

    folder = small_scene[0]
    r = meshprep("-V")
    assert r.returncode == 0 and __version__ in r.stdout
    r = meshprep("buffers", folder / "ground.ply", "--output", tmp_path / "b", "--report", "-")
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)  # nothing else on stdout
    assert report["stage"] == "buffers" and (tmp_path / "b" / "buffers.glb").is_file()
    assert "wrote" in r.stderr
    r = meshprep("-q", "buffers", folder / "ground.ply", "-o", tmp_path / "b")
    assert r.returncode == 0 and r.stdout == "" and r.stderr == ""
    r = meshprep("-v", "buffers", folder / "ground.ply", "-o", tmp_path / "b")
    assert r.returncode == 0 and "meshprep: INFO: buffers: running with max_triangles=20000" in r.stderr
    chunks = sorted((folder / "temple").glob("chunk_*.ply"))[:2]
    r = meshprep("split", "--scan", *chunks, folder / "filler.ply", "-o", tmp_path / "f.ply")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "f.ply").is_file()
    # -q and -v after the command as before it; -o/--output on a command whose folder is positional
    r = meshprep("buffers", folder / "ground.ply", "-o", tmp_path / "b", "-q")
    assert r.returncode == 0 and r.stdout == "" and r.stderr == "", r.stderr
    r = meshprep("buffers", folder / "ground.ply", "-v", "-o", tmp_path / "b")
    assert r.returncode == 0 and "meshprep: INFO: buffers: running with max_triangles=20000" in r.stderr
    r = meshprep("synth", "--minutes", "180", "-q", "--output", tmp_path / "s2")
    assert r.returncode == 0 and r.stdout == "", r.stderr
    assert (tmp_path / "s2" / "scene.toml").is_file()


def test_the_readme_synopsis_is_the_generated_one():
    """The README's command-line section is generated from the registry; a parameter added,
    renamed or removed without regenerating it fails here."""
    from pathlib import Path

    from meshprep.cli import synopsis

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    start = text.index("(tests/test_cli.py checks it) -->\n\n") + len("(tests/test_cli.py checks it) -->\n\n")
    end = text.index("\n\n<!-- end of the generated synopsis -->")
    assert text[start:end] == synopsis(), "regenerate the README's synopsis (see the comment above it)"


def test_threads_give_libigl_as_many_threads_unless_the_environment_says(tmp_path, monkeypatch):
    """``--threads 1`` is one core: libigl's distance queries (lod, split) are given the
    stage's thread count before any work; a count the environment sets stays."""
    import os

    from meshprep.infra.errors import InputError
    from meshprep.pipelines.command import run_files

    monkeypatch.setenv("IGL_NUM_THREADS", "x")  # restored at teardown, whatever the code sets
    monkeypatch.delenv("IGL_NUM_THREADS")
    missing = {"mesh": tmp_path / "missing.ply", "scene": tmp_path / "missing.toml"}
    with pytest.raises(InputError):
        run_files("cull", missing, threads=1)
    assert os.environ.get("IGL_NUM_THREADS") == "1"
    monkeypatch.setenv("IGL_NUM_THREADS", "2")  # a worker process of lod's pool is one thread whatever it inherits
    from meshprep.lod.bands import Task, tile_processes

    pool = tile_processes(1)
    try:
        assert pool.tile_result(pool.submit_tile(Task(os.getenv, "IGL_NUM_THREADS"))) == "1"
    finally:
        pool.close()
    monkeypatch.setenv("IGL_NUM_THREADS", "3")
    with pytest.raises(InputError):
        run_files("cull", missing, threads=2)
    assert os.environ["IGL_NUM_THREADS"] == "3"
    monkeypatch.delenv("IGL_NUM_THREADS")
    with pytest.raises(InputError):
        run_files("cull", missing)  # every core: libigl's own default
    assert "IGL_NUM_THREADS" not in os.environ
