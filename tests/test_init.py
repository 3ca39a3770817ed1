"""``meshprep init``: a manifest written around a scan that every command accepts, with the
model seen whole through the window, its units and time zone right, and bad input refused."""

import hashlib
import json

import numpy as np
import pytest
import trimesh
from conftest import shared
from test_gltf_in import MASK, draco
from test_guard import refused

from meshprep.cli import main
from meshprep.formats.manifest import load_scene
from meshprep.formats.meshio import load_mesh


@pytest.fixture(scope="module")
def mask_glb(tmp_path_factory):
    """The Bali mask as a museum ships a scan: one Draco-compressed GLB."""
    folder = tmp_path_factory.mktemp("scan")
    plain = folder / "plain.glb"
    trimesh.load(str(shared(*MASK)), process=False).export(str(plain))
    path = folder / "mask.glb"
    path.write_bytes(draco(plain.read_bytes()))
    plain.unlink()
    return path


def digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def seen_through(eye, window, point):
    """Whether the segment from ``eye`` to ``point`` crosses the window's rectangle."""
    n = np.cross(window.u, window.v)
    d = point - eye
    t = float((window.origin - eye) @ n) / float(d @ n)
    if not 0 < t < 1:
        return False
    q = eye + t * d - window.origin
    s = float(q @ window.u) / float(window.u @ window.u)
    r = float(q @ window.v) / float(window.v @ window.v)
    return 0 <= s <= 1 and 0 <= r <= 1


def test_init_writes_a_scene_in_which_the_model_is_seen_whole(mask_glb, tmp_path, capfd):
    before = digest(mask_glb)
    out = tmp_path / "kiosk"
    assert main(["init", str(mask_glb), "--site", "49.01,8.40,115", "--date", "2026-06-21", "-o", str(out),
                 "--report", str(tmp_path / "init.json")]) == 0, capfd.readouterr().err
    assert digest(mask_glb) == before  # the scan is read, never changed
    scene = load_scene(out / "scene.toml")  # as every command reads it
    assert scene.model.chunks == (mask_glb.resolve(),) or [p.resolve() for p in scene.model.chunks] == [mask_glb.resolve()]
    assert scene.model.units == "m" and scene.sky is None and scene.model.ground is None
    # Karlsruhe keeps Central European time (the IANA database, not meshprep's code)
    assert scene.site.timezone == "Europe/Berlin" and scene.site.elevation_m == 115
    assert str(scene.site.date) == "2026-06-21"
    mesh = load_mesh(mask_glb)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    scene.check_windows_face(np.array([lo, hi]))
    [window] = scene.windows
    eye = scene.room.center
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    # every corner of the model's box is seen through the window from the eye: the model is seen whole
    assert all(seen_through(eye, window, c) for c in corners)
    # and every eye of the room stays behind the window (the side its normal points to)
    n = np.cross(window.u, window.v)
    assert all(float((c - window.origin) @ n) > 0 for c in scene.room.corners())
    assert window.pixels == (1024, 768)
    assert abs(np.linalg.norm(window.v) / np.linalg.norm(window.u) - 768 / 1024) < 1e-4
    report = json.loads((tmp_path / "init.json").read_text())
    assert report["units"] == "m" and report["triangles"] == 100_000
    assert (out / "layout.png").stat().st_size > 10_000 and (out / "init_report.json").is_file()
    # the viewer looks north at the model (the default: from the south, level)
    assert eye[1] < lo[1] and abs(eye[2] - 0.5 * (lo[2] + hi[2])) < 1e-6
    # again into the same folder: init replaces its own folder
    assert main(["init", str(mask_glb), "--site", "49.01,8.40", "--date", "2026-06-21", "-o", str(out)]) == 0


def test_a_given_view_is_kept(mask_glb, tmp_path):
    out = tmp_path / "k"
    assert main(["init", str(mask_glb), "--site", "49.01,8.40", "--date", "2026-06-21", "-o", str(out),
                 "--view-from", "0.8,0,0", "--look-at", "0,-0.1,0", "--fov", "30", "--pixels", "800,800"]) == 0
    scene = load_scene(out / "scene.toml")
    assert np.allclose(scene.room.center, [0.8, 0, 0], atol=1e-5)
    [w] = scene.windows
    assert w.pixels == (800, 800)
    n = np.cross(w.u, w.v) / np.linalg.norm(np.cross(w.u, w.v))
    view = np.array([-0.8, -0.1, 0]) / np.linalg.norm([-0.8, -0.1, 0])
    assert np.allclose(-n, view, atol=1e-5)  # square to the view (its normal points back at the eye)
    # a 30° field of view: the window's width seen from the eye
    dist = float((w.center - scene.room.center) @ view)
    assert abs(2 * np.degrees(np.arctan(0.5 * np.linalg.norm(w.u) / dist)) - 30) < 1e-3


def test_a_display_s_angular_resolution_gives_the_window_s_pixels(mask_glb, tmp_path):
    """--pixels-per-degree 25 (a Meta Quest 3's) over a 50° view: the window 1250 pixels across
    (the field of view times the resolution), at --pixels' aspect; too many is one line."""
    out = tmp_path / "h"
    assert main(["init", str(mask_glb), "--site", "49.01,8.40", "--date", "2026-06-21", "-o", str(out),
                 "--fov", "50", "--pixels", "1600,900", "--pixels-per-degree", "25"]) == 0
    [w] = load_scene(out / "scene.toml").windows
    assert w.pixels == (1250, 703)
    assert main(["init", str(mask_glb), "--site", "49.01,8.40", "-o", str(tmp_path / "x"), "--fov", "150",
                 "--pixels-per-degree", "200"]) == 2


def test_units_are_detected_or_given(tmp_path):
    mesh = load_mesh(shared(*MASK))
    mm = tmp_path / "mask_mm.ply"
    trimesh.Trimesh(mesh.vertices * 1000, mesh.faces, process=False).export(str(mm))  # 220 units across
    for args, units in (([], "m"), (["--units", "cm"], "cm")):
        out = tmp_path / f"a{len(args)}"
        assert main(["init", str(mm), "--site", "0,0", "--date", "2026-03-20", "-o", str(out), *args]) == 0
        assert load_scene(out / "scene.toml").model.units == units
    big = tmp_path / "mask_um.ply"
    trimesh.Trimesh(mesh.vertices * 1e4, mesh.faces, process=False).export(str(big))  # 2200 units: mm
    assert main(["init", str(big), "--site", "0,0", "--date", "2026-03-20", "-o", str(tmp_path / "b")]) == 0
    scene = load_scene(tmp_path / "b" / "scene.toml")
    assert scene.model.units == "mm"
    # at sea, the nautical zone: 0° longitude is UTC
    assert scene.site.timezone in ("Etc/GMT", "Etc/UTC", "UTC")


@pytest.mark.parametrize("args, words", [
    ([], "Missing option '--site'"),
    (["--site", "95,0"], "latitude within -90..90"),
    (["--site", "north"], "give LAT,LON[,ELEV]"),
    (["--site", "0,0", "--view-from", "0,-0.1,0"], "inside or beside the model"),
    (["--site", "0,0", "--view-from", "0,-1,0", "--look-at", "0,-1,0"], "one point"),
    (["--site", "0,0", "--timezone", "Mars/Olympus"], "IANA"),
    (["--site", "0,0", "--date", "21/06/2026"], "YYYY-MM-DD"),
])
def test_bad_input_is_one_line(mask_glb, tmp_path, capfd, args, words):
    refused(capfd, ["init", mask_glb, "-o", tmp_path / "k", *args], words)
    assert not (tmp_path / "k").exists()


def test_bad_scans_are_one_line(mask_glb, tmp_path, capfd):
    refused(capfd, ["init", tmp_path / "none.ply", "--site", "0,0", "-o", tmp_path / "k"], "no such scan file")
    refused(capfd, ["init", mask_glb.parent, "--site", "0,0", "-o", tmp_path / "k"], "is a folder")
    refused(capfd, ["init", str(mask_glb.parent / "*.ply"), "--site", "0,0", "-o", tmp_path / "k"], "matches no file")
    # the output folder holding the scan would replace it
    refused(capfd, ["init", mask_glb, "--site", "0,0", "-o", mask_glb.parent], "an input")


def test_a_command_given_a_mesh_for_a_scene_says_init(mask_glb, tmp_path, capfd):
    line = refused(capfd, ["run", mask_glb, "-o", tmp_path / "r"], "meshprep init")
    assert "is a mesh (glTF), not a scene manifest" in line
