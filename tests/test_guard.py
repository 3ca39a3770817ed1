"""Outputs never touch inputs (meshprep/infra/guard.py): every input kind against the outputs that
could overwrite it, the scene's own folder as a run folder, folders meshprep did not write,
and the lock that keeps two runs out of one folder."""

import hashlib
import json
import os
import shutil
import subprocess
import sys

import pytest

from meshprep.cli import main
from meshprep.infra.errors import InputError
from meshprep.infra.guard import LOCK_NAME, MARKER, RunLock, check_overlap


def digest(folder):
    """Every file under ``folder`` (links followed) with its content digest."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(folder))] = hashlib.blake2b(p.read_bytes(), digest_size=16).hexdigest()
    return out


@pytest.fixture
def scene(small_scene, tmp_path):
    """A private copy of the small scene (its files may be written over by a broken guard)."""
    folder = tmp_path / "scene"
    shutil.copytree(small_scene[0], folder)
    return folder


def refused(capfd, args, *names):
    rc = main([str(a) for a in args])
    err = capfd.readouterr().err
    lines = [x for x in err.splitlines() if x.strip()]
    assert rc == 2, (args, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    for name in names:
        assert str(name) in lines[0], (name, lines[0])
    return lines[0]


def test_split_refuses_to_write_over_its_input_mesh(scene, tmp_path, capfd):
    filler = scene / "filler.ply"
    before = filler.read_bytes()
    line = refused(capfd, ["split", filler, "-o", filler], "filler.ply", "is an input")
    assert "never writes over its inputs" in line
    # through a symlink and through a hard link: the same file
    link = tmp_path / "link.ply"
    link.symlink_to(filler)
    refused(capfd, ["split", filler, "-o", link], "link.ply")
    hard = tmp_path / "hard.ply"
    os.link(filler, hard)
    refused(capfd, ["split", hard, "-o", filler], "filler.ply")
    assert filler.read_bytes() == before


def test_every_input_kind_is_checked_against_the_outputs(scene, tmp_path, capfd):
    before = digest(scene)
    toml = scene / "scene.toml"
    chunk = sorted((scene / "temple").glob("chunk_*.ply"))[0]
    probe = sorted((scene / "sky").iterdir())[0]
    heads = tmp_path / "heads.txt"
    heads.write_text("-55 52 1.6\n")
    heads_gif = tmp_path / "heads.gif"
    heads_gif.symlink_to(heads)
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "baked_view.png").write_bytes(b"not read before the check")
    buffers = tmp_path / "buf"
    buffers.mkdir()
    (buffers / "buffers.glb").write_bytes(b"x")
    cases = [
        (["lod", toml, "-o", chunk], "the scene's chunks"),  # a chunk the manifest names
        (["lod", toml, "-o", scene / "ground.ply"], "the scene's ground"),
        (["lod", toml, "-o", scene / "filler.ply"], "the scene's filler"),
        (["lod", toml, "-o", tmp_path / "x.ply", "--report", toml], "(SCENE)"),
        (["bake", chunk, "--scene", toml, "-o", scene / "sky"], "the scene's probes"),  # a folder holding probes
        (["sky", "--probe", probe, "-o", probe], "--probe"),
        (["split", scene / "filler.ply", "--scan", chunk, "-o", chunk], "--scan"),
        (["render", package, "--scene", toml, "--time", "12:00", "-o", package / "baked_view.png"], "PACKAGE"),
        (["timelapse", package, "--scene", toml, "--heads", heads, "-o", heads_gif], "--heads"),
        (["bake", chunk, "--scene", toml, "--buffers", buffers, "-o", buffers], "--buffers"),
    ]
    for args, label in cases:
        line = refused(capfd, args, label)
        assert "an input" in line, line
    assert digest(scene) == before
    assert (package / "baked_view.png").read_bytes() == b"not read before the check"


def test_a_new_file_in_an_input_folder_is_not_an_overlap(tmp_path):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "baked.glb").write_bytes(b"x")
    check_overlap([("-o", pkg / "frame.png", False)], [("PACKAGE", pkg, True)])
    with pytest.raises(InputError, match="holds an input"):
        check_overlap([("-o", tmp_path, True)], [("PACKAGE", pkg, True)])


def test_run_into_the_scene_folder_is_refused_and_deletes_nothing(scene, capfd):
    before = digest(scene)
    line = refused(capfd, ["run", scene / "scene.toml", "-o", scene], str(scene))
    assert "was written by meshprep synth" in line  # the scene's own marker says which command wrote it
    line = refused(capfd, ["run", scene / "scene.toml", "-o", scene, "--force"], str(scene))
    assert "was written by meshprep synth" in line  # another command's folder: not even with --force
    # --force takes a foreign folder, but the sky stage's folder would still replace the probes
    (scene / ".meshprep").unlink()
    before = digest(scene)
    line = refused(capfd, ["run", scene / "scene.toml", "-o", scene, "--force"], "sky")
    assert "the scene's probes" in line
    line = refused(capfd, ["run", scene / "scene.toml", "-o", scene.parent / "elsewhere", "--report",
                           scene / "scene.toml"], "--report")
    assert not (scene.parent / "elsewhere").exists()  # refused before the run's folder is made
    assert digest(scene) == before  # the probes, the manifest, every mesh: untouched, nothing added


def test_a_folder_meshprep_did_not_write_is_not_replaced(small_scene, tmp_path, capfd):
    mesh = small_scene[0] / "ground.ply"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    refused(capfd, ["buffers", mesh, "-o", mine], "not written by meshprep")
    assert (mine / "thesis.tex").read_text() == "years of work"
    # a folder meshprep wrote (its marker) is replaced by the next run of the stage
    out = tmp_path / "buf"
    assert main(["buffers", str(mesh), "-o", str(out)]) == 0
    assert (out / MARKER).is_file()
    (out / "stale.txt").write_text("from before")
    assert main(["buffers", str(mesh), "-o", str(out)]) == 0
    assert not (out / "stale.txt").exists() and (out / "buffers.glb").is_file()


def test_a_second_run_into_a_locked_folder_exits_2_naming_the_holder(small_scene, tmp_path):
    out = tmp_path / "run"
    with RunLock(out):
        r = subprocess.run([sys.executable, "-m", "meshprep", "run", str(small_scene[0] / "scene.toml"), "-o",
                            str(out)], capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert f"pid {os.getpid()}" in r.stderr and "another meshprep run" in r.stderr
        assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing else written
    # released: the lock file stays, empty, and the next holder takes it
    with RunLock(out) as lock:
        assert lock.stale is None
        assert json.loads((out / LOCK_NAME).read_text())["pid"] == os.getpid()


def test_a_killed_runs_lock_is_stale_and_taken_over(tmp_path):
    out = tmp_path / "run"
    # a process that takes the lock and is killed: the kernel drops its flock, its pid stays in the file
    code = ("import os, sys; from meshprep.infra.guard import RunLock; l = RunLock(sys.argv[1]).__enter__(); "
            "print(os.getpid(), flush=True); import time; time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code, str(out)], stdout=subprocess.PIPE, text=True)
    pid = int(p.stdout.readline())
    with pytest.raises(InputError, match=f"pid {pid}"):
        RunLock(out).__enter__()
    p.kill()
    p.wait()
    with RunLock(out) as lock:
        assert lock.stale is not None and lock.stale["pid"] == pid
