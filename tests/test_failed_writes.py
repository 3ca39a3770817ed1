"""A write that fails half-way leaves the previous outputs intact and no partial file.

The failure is real, not simulated: the command runs in a child process whose file-size
limit (``RLIMIT_FSIZE``, what a quota or a nearly full disk does to a writer) is below the
size of the file it writes, so the kernel refuses the write part-way with ``EFBIG`` (Python
ignores the ``SIGXFSZ`` that would otherwise kill it). Then the previous file or stage folder
must be byte-identical, no temporary sibling may be left, and the command must exit 2 with
one line naming the file.
"""

import hashlib
import resource
import subprocess
import sys

import pytest


def digest(folder):
    return {str(p.relative_to(folder)): hashlib.blake2b(p.read_bytes(), digest_size=16).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def limited(args, limit_bytes, timeout=300):
    """``python -m meshprep ARGS`` with files capped at ``limit_bytes``."""

    def cap():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    return subprocess.run([sys.executable, "-m", "meshprep", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, preexec_fn=cap)


def test_a_file_cut_short_by_the_disk_leaves_the_previous_file(small_scene, tmp_path):
    filler = small_scene[0] / "filler.ply"
    out = tmp_path / "split.ply"
    previous = b"the previous output\n" * 10
    out.write_bytes(previous)
    r = limited(["split", filler, "--max-edge", "0.3", "-o", out], 32 * 1024)
    assert r.returncode == 2, r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "split.ply: could not be written (File too large)" in lines[0], lines[0]
    assert out.read_bytes() == previous
    assert sorted(p.name for p in tmp_path.iterdir()) == ["split.ply"]  # no temporary sibling
    # the same command with room to write succeeds (the limit, not the command, made it fail)
    r = limited(["split", filler, "--max-edge", "0.3", "-o", out], 1 << 30)
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 32 * 1024


def test_a_run_whose_stage_cannot_write_keeps_the_stage_folder_it_had(small_scene, tmp_path):
    from meshprep.pipelines.run import run_pipeline

    out = tmp_path / "run"
    run_pipeline(small_scene[0] / "scene.toml", out, only="split")
    before = digest(out / "split")
    # a changed parameter reruns split; its filler PLY is larger than the limit
    r = limited(["run", small_scene[0] / "scene.toml", "-o", out, "--tolerance", "0.004"], 32 * 1024)
    assert r.returncode == 2, r.stderr
    assert "could not be written (File too large)" in r.stderr and "Traceback" not in r.stderr
    assert digest(out / "split") == before
    assert not [p.name for p in out.iterdir() if p.name.endswith((".partial", ".old", ".tmp"))]


@pytest.mark.parametrize("limit", [0, 300])
def test_a_folder_output_cut_short_leaves_no_folder(small_scene, tmp_path, limit):
    out = tmp_path / "buffers"
    r = limited(["buffers", small_scene[0] / "ground.ply", "-o", out], limit)
    assert r.returncode == 2, r.stderr
    assert "could not be written" in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []
