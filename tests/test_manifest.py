import copy
import math

import numpy as np
import pytest

from meshprep.formats.manifest import load_scene, parse_scene
from meshprep.infra.errors import ManifestError


def _tetra_ply(path):
    from meshprep.core.mesh import Mesh
    from meshprep.formats.meshio import write_ply

    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float) + [20, 0, 0]
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    write_ply(path, Mesh(V, F))


@pytest.fixture
def base(tmp_path):
    (tmp_path / "chunks").mkdir()
    _tetra_ply(tmp_path / "chunks" / "a.ply")
    _tetra_ply(tmp_path / "ground.ply")
    (tmp_path / "sky").mkdir()
    (tmp_path / "sky" / "s1.hdr").write_bytes(b"#?RADIANCE\n")
    (tmp_path / "sky" / "s2.hdr").write_bytes(b"#?RADIANCE\n")
    raw = {
        "site": {"latitude_deg": 37.97, "longitude_deg": 23.72, "elevation_m": 150.0,
                 "date": "2026-06-21", "timezone": "Europe/Athens"},
        "model": {"chunks": "chunks/*.ply", "ground": "ground.ply"},
        "room": {"min": [0, 0, 0], "max": [4, 4, 2.5],
                 "window": [{"origin": [4, 4, 0.5], "u": [0, -2, 0], "v": [0, 0, 1.5], "pixels": [1024, 768]}]},
        "sky": {"probes": "sky/*.hdr", "mapping": "equirect", "times": ["06:00", "06:20"]},
        "lapse": {"shadow_steps": 92, "sky_per_step": 2},
    }
    return tmp_path, raw


def _error(tmp, raw):
    with pytest.raises(ManifestError) as info:
        parse_scene(raw, tmp / "scene.toml")
    return info.value


def test_valid_manifest(base):
    tmp, raw = base
    scene = parse_scene(raw, tmp / "scene.toml")
    assert len(scene.model.chunks) == 1 and scene.model.ground.name == "ground.ply"
    assert scene.windows[0].pixels == (1024, 768)
    assert [t.strftime("%H:%M") for t in scene.sky.times] == ["06:00", "06:20"]
    assert scene.sky.times[0].utcoffset().total_seconds() == 3 * 3600  # EEST in June
    assert scene.lapse.shadow_steps == 92


@pytest.mark.parametrize("mutate, key, words", [
    (lambda r: r["model"].update(ground="missing.ply"), "model.ground", "does not exist"),
    (lambda r: r["model"].update(chunks="nothing/*.ply"), "model.chunks", "matches no file"),
    (lambda r: r["room"].update(min=[5, 0, 0]), "room", "min > max on the x axis"),
    (lambda r: r["room"].update(max=[4, 4, 0]), "room", "zero volume"),
    (lambda r: r["room"]["window"][0].update(v=[0, -1, 0]), "room.window[0]", "zero area"),
    (lambda r: r["room"]["window"][0].update(u=[0, 0, 0]), "room.window[0]", "zero area"),
    (lambda r: r["room"]["window"][0].update(u=[0, 2, 0], origin=[4, 2, 0.5]), "room.window[0]", "faces away"),
    (lambda r: r["room"]["window"][0].update(u=[0, -2, 1]), "room.window[0]", "not a rectangle"),
    (lambda r: r["site"].update(latitude_deg=97.0), "site.latitude_deg", "within [-90, 90]"),
    (lambda r: r["site"].update(longitude_deg=-200), "site.longitude_deg", "within [-180, 180]"),
    (lambda r: r["site"].update(latitude_deg=math.nan), "site.latitude_deg", "within"),
    (lambda r: r["site"].update(date="2026-13-01"), "site.date", "bad date"),
    (lambda r: r["site"].update(timezone="Europe/Atlantis"), "site.timezone", "unknown time zone"),
    (lambda r: r["site"].update(lattitude_deg=1.0), "site.lattitude_deg", "did you mean 'latitude_deg'"),
    (lambda r: r["room"]["window"][0].update(pixel=[10, 10]), "room.window[0].pixel", "did you mean 'pixels'"),
    (lambda r: r.update(lapsee={}), "lapsee", "did you mean 'lapse'"),
    (lambda r: r["sky"].update(times=["06:00"]), "sky.times", "1 times for 2 probe images"),
    (lambda r: r["sky"].update(times=["06:00", "25:00"]), "sky.times[1]", "bad time"),
    (lambda r: r["sky"].update(times=["06:20", "06:00"]), "sky.times", "must increase"),
    (lambda r: r["sky"].update(times=["06:00", "2026-06-22T06:00"]), "sky.times[1]", "not on the site's date"),
    (lambda r: r["sky"].update(mapping="equirectangular"), "sky.mapping", "did you mean 'equirect'"),
    (lambda r: r["lapse"].update(shadow_steps=0), "lapse.shadow_steps", "within 1.."),
    (lambda r: r["model"].update(units="furlong"), "model.units", "unknown unit"),
    (lambda r: r["room"].pop("window"), "room.window", "missing"),
    (lambda r: r.pop("site"), "site", "missing section"),
])
def test_bad_manifest_names_key_and_reason(base, mutate, key, words):
    tmp, raw = base
    raw = copy.deepcopy(raw)
    mutate(raw)
    err = _error(tmp, raw)
    assert err.key == key
    assert words in str(err), str(err)
    assert "\n" not in str(err)


def test_unreadable_and_bad_toml(tmp_path):
    with pytest.raises(ManifestError, match="no such manifest"):
        load_scene(tmp_path / "nope.toml")
    bad = tmp_path / "scene.toml"
    bad.write_text("[site\nlatitude_deg = 1")
    with pytest.raises(ManifestError, match="not valid TOML"):
        load_scene(bad)


def test_native_toml_dates_and_times(base):
    import datetime as dt

    tmp, raw = base
    raw["site"]["date"] = dt.date(2026, 6, 21)
    raw["sky"]["times"] = [dt.time(6, 0), dt.time(6, 20)]
    scene = parse_scene(raw, tmp / "scene.toml")
    assert scene.sky.times[1].minute == 20


def test_two_windows_of_one_name_are_refused(base):
    tmp, raw = base
    w = raw["room"]["window"][0]
    raw["room"]["window"] = [dict(w, name="east"), dict(w, name="east", origin=[4, 2, 0.5])]
    err = _error(tmp, raw)
    assert err.key == "room.window[1].name" and "names window 0 too" in str(err)
    raw["room"]["window"][1]["name"] = "south"
    assert [x.name for x in parse_scene(raw, tmp / "scene.toml").windows] == ["east", "south"]


def test_windows_must_face_the_model(base):
    tmp, raw = base
    scene = parse_scene(raw, tmp / "scene.toml")
    # the model beyond the window (+x side of the room's x=4 wall) passes
    scene.check_windows_face(np.array([[10, -5, 0], [30, 5, 10]]))
    with pytest.raises(ManifestError, match="faces away from the scene"):
        scene.check_windows_face(np.array([[-30, -5, 0], [-10, 5, 10]]))


def test_wrong_units_are_caught(base):
    tmp, raw = base
    scene = parse_scene(raw, tmp / "scene.toml")
    with pytest.raises(ManifestError, match="wrong units"):
        scene.check_model_bounds(np.array([[0, 0, 0], [72000.0, 34000.0, 19000.0]]))  # a temple in mm
    with pytest.raises(ManifestError, match="wrong units"):
        scene.check_model_bounds(np.array([[10, 0, 0], [10.02, 0.01, 0.01]]))
    scene.check_model_bounds(np.array([[10, -5, 0], [80, 5, 20]]))
