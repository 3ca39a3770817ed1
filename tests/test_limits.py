"""Limits that protect the machine (meshprep/infra/limits.py, meshprep/infra/claims.py): work that would
not fit in memory is refused before it starts, with the estimate, the limit and the way out."""

import numpy as np
import pytest

from meshprep.cli import main
from meshprep.infra.errors import InputError


def one_line(capfd, args):
    rc = main([str(a) for a in args])
    err = capfd.readouterr().err
    lines = [x for x in err.splitlines() if x.strip()]
    assert rc == 2 and len(lines) == 1, err
    return lines[0]


def test_a_mesh_too_large_for_the_memory_limit_is_refused_before_reading(small_scene, tmp_path, monkeypatch, capfd):
    ground = small_scene[0] / "ground.ply"  # 25,921 vertices, 51,200 triangles: about 4 MB as read
    monkeypatch.setenv("MESHPREP_MEMORY_GB", "0.001")
    line = one_line(capfd, ["buffers", ground, "-o", tmp_path / "out"])
    assert "25,921 vertices, 51,200 triangles" in line and "MESHPREP_MEMORY_GB" in line
    assert not (tmp_path / "out").exists()
    monkeypatch.setenv("MESHPREP_MEMORY_GB", "1")
    assert main(["buffers", str(ground), "-o", str(tmp_path / "out")]) == 0


def test_a_transfer_bake_beyond_memory_is_refused_before_the_shadow_rays(tmp_path, monkeypatch):
    from meshprep.bake.transfer import check_transfer_memory

    monkeypatch.setenv("MESHPREP_MEMORY_GB", "1")
    check_transfer_memory(100_000, 256)  # 100k vertices x 256 rays x 36 bytes: 0.92e9 bytes, under 2^30
    with pytest.raises(InputError, match=r"--transfer-rays 324 on 100,000 vertices needs about 1\.1 GB"):
        check_transfer_memory(100_000, 324)  # an 18 x 18 grid: 1.17e9 bytes
    monkeypatch.delenv("MESHPREP_MEMORY_GB")
    with pytest.raises(InputError, match="lower --transfer-rays"):
        check_transfer_memory(10_000_000, 1 << 30)  # far beyond any machine's free memory


def test_the_memory_limit_setting_is_checked(monkeypatch):
    from meshprep.infra.limits import memory_limit

    monkeypatch.setenv("MESHPREP_MEMORY_GB", "lots")
    with pytest.raises(InputError, match="MESHPREP_MEMORY_GB='lots' is not a number"):
        memory_limit()
    monkeypatch.setenv("MESHPREP_MEMORY_GB", "-1")
    with pytest.raises(InputError, match="must be above 0"):
        memory_limit()
    monkeypatch.setenv("MESHPREP_MEMORY_GB", "1.5")
    assert memory_limit() == 3 * 2**29  # exactly the setting, in bytes
    monkeypatch.delenv("MESHPREP_MEMORY_GB")
    # without it, the memory available now: as psutil (a dependency of dask.distributed) reads
    # it, within what other processes may take or free between the two readings
    import psutil

    free, available = memory_limit(), psutil.virtual_memory().available
    assert free is not None and abs(free - available) < 0.05 * available, (free, available)
    # and the line it reads is MemAvailable (in kB), not the total or the free memory
    import io

    import meshprep.infra.limits as limits

    meminfo = "MemTotal:       16000000 kB\nMemFree:         1000000 kB\nMemAvailable:    5000000 kB\n"
    monkeypatch.setattr(limits, "open", lambda *a, **k: io.StringIO(meminfo), raising=False)
    assert memory_limit() == 5_000_000 * 1024


def test_window_and_image_pixels_beyond_the_limit_are_refused(small_scene, tmp_path, monkeypatch):
    from meshprep.formats.manifest import load_scene
    from meshprep.formats.probes import read_probe, write_hdr

    text = (small_scene[0] / "scene.toml").read_text()
    folder = small_scene[0]
    for name in ("temple", "sky", "truth", "ground.ply", "filler.ply"):
        (tmp_path / name).symlink_to(folder / name)
    (tmp_path / "scene.toml").write_text(text)
    load_scene(tmp_path / "scene.toml")
    monkeypatch.setenv("MESHPREP_MAX_PIXELS", "1000")
    with pytest.raises(InputError, match=r"pixels\] .* more than the limit of 1,000 pixels"):
        load_scene(tmp_path / "scene.toml")
    write_hdr(tmp_path / "p.hdr", np.ones((40, 80, 3), np.float32))
    with pytest.raises(InputError, match="claims 80 x 40 pixels, more than the limit of 1,000"):
        read_probe(tmp_path / "p.hdr")
    monkeypatch.setenv("MESHPREP_MAX_PIXELS", "4000")
    assert read_probe(tmp_path / "p.hdr").shape == (40, 80, 3)
