import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"


def shared(*parts):
    """Path into ../shared/data, or skip the test saying the third-party data is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"third-party test data not found at {path} (it ships beside the project in CI)")
    return path


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """In CI (``CI`` set, as .ci/run's environment has it) a skipped test fails: a skip is a
    check turned off, and CI has every dependency and the third-party data."""
    outcome = yield
    report = outcome.get_result()
    if report.skipped and os.environ.get("CI") and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped in CI, where nothing may be: {reason}"


@pytest.fixture(scope="session")
def small_scene(tmp_path_factory):
    """The small synthetic scene (seed 0), written once per test session."""
    from meshprep.pipelines.command import synth

    out = tmp_path_factory.mktemp("synth") / "small"
    report = synth(out, "small", 0)
    return out, report


@pytest.fixture(scope="session")
def small_run(small_scene, tmp_path_factory):
    """`meshprep run` on the small scene (one frame, no video, cull's validation off), once per
    test session: its folder. Tests read it; what they write goes elsewhere."""
    import subprocess
    import sys

    folder, _ = small_scene
    run = tmp_path_factory.mktemp("run") / "run"
    r = subprocess.run([sys.executable, "-m", "meshprep", "run", str(folder / "scene.toml"), "-o", str(run),
                        "--frames", "13:00", "--no-timelapse", "--validate", "0"], capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr
    return run


#: the real textured scan's scene (the Bali mask from ../shared/data)
MASK_SCENE = ROOT / "tests" / "data" / "textured_scan.toml"


@pytest.fixture(scope="session")
def mask_run(tmp_path_factory):
    """``meshprep run`` on the real textured scan (clear-sky model, 24 shadow steps, a 13:00
    frame at 1024x768), once per test session: (scene path, run folder)."""
    import subprocess
    import sys

    shared("meshes", "textured", "bali_mask", "mask-gltf-2.0_separated-valid.gltf")
    folder = tmp_path_factory.mktemp("mask")
    r = subprocess.run([sys.executable, "-m", "meshprep", "run", str(MASK_SCENE), "-o", str(folder / "run"),
                        "--frames", "13:00", "--frame-size", "1024x768", "--no-timelapse"], capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    return MASK_SCENE, folder / "run"


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
