"""A day of light for every scene (meshprep/pipelines/sky.py, meshprep/sky/skymodel.py):
no probes, three probes, probes of another day — each checked against NOAA's solar formulas
(another algorithm than the SPA meshprep uses), the model's published formulas, and the
probes themselves; and a run that will fail at the sky stage
fails before any geometry work."""

import datetime as dt
import json
import math
import re

import numpy as np
import pytest

from meshprep.formats.manifest import load_scene
from meshprep.infra.errors import InputError
from meshprep.infra.progress import Silent
from meshprep.pipelines.sky import DayLight, analyse_probes, sky_stage

THREE = ("09:00", "12:00", "15:00")


def variant(small_scene, folder, kind):
    """A copy of the small scene's manifest beside links to its data: ``none`` (no [sky]),
    ``three`` (three of its probes), ``winter`` (its June probes, the lapse table for
    21 December)."""
    src = small_scene[0]
    folder.mkdir(exist_ok=True)
    for name in ("temple", "ground.ply", "filler.ply", "sky"):
        if not (folder / name).exists():
            (folder / name).symlink_to(src / name)
    text = (src / "scene.toml").read_text()
    if kind == "none":
        text = re.sub(r"\[sky\]\n(?:.*\n)*?\n", "", text)
    elif kind == "three":
        (folder / "sky3").mkdir(exist_ok=True)
        for t in THREE:
            name = f"sky_{t.replace(':', '')}.hdr"
            if not (folder / "sky3" / name).exists():
                (folder / "sky3" / name).symlink_to(src / "sky" / name)
        text = text.replace('probes = "sky/sky_*.hdr"', 'probes = "sky3/sky_*.hdr"')
        text = re.sub(r"times = \[.*\]", "times = [" + ", ".join(f'"{t}"' for t in THREE) + "]", text)
    elif kind == "winter":
        text = text.replace("[lapse]\n", "[lapse]\ndate = 2026-12-21\n")
    path = folder / "scene.toml"
    path.write_text(text)
    return path


def lapse_of(path):
    return sky_stage({"scene": load_scene(path)}, {"order": 1}, Silent())


def noaa_sun(times_utc, latitude_deg, longitude_deg):
    """The sun's position by NOAA's Solar Calculator formulas (typed here from NOAA's
    published spreadsheet; after Meeus, "Astronomical Algorithms", ch. 25, the low-accuracy
    solar coordinates, stated good to 0.01 deg): another algorithm than the SPA meshprep
    uses (Reda & Andreas 2004, 0.0003 deg). ``times_utc``: aware datetimes. Returns
    (n, 3) float64: azimuth [deg clockwise from north], apparent elevation (NOAA's
    refraction), true elevation."""
    out = []
    for t in times_utc:
        t = t.astimezone(dt.timezone.utc)
        jd = t.timestamp() / 86400.0 + 2440587.5  # Julian day (UT)
        jc = (jd - 2451545.0) / 36525.0  # Julian century
        L0 = (280.46646 + jc * (36000.76983 + jc * 0.0003032)) % 360  # geometric mean longitude
        M = math.radians(357.52911 + jc * (35999.05029 - 0.0001537 * jc))  # mean anomaly
        e = 0.016708634 - jc * (0.000042037 + 0.0000001267 * jc)  # eccentricity of Earth's orbit
        C = (math.sin(M) * (1.914602 - jc * (0.004817 + 0.000014 * jc)) + math.sin(2 * M) * (0.019993 - 0.000101 * jc)
             + math.sin(3 * M) * 0.000289)  # equation of the centre
        omega = math.radians(125.04 - 1934.136 * jc)
        app_long = math.radians(L0 + C - 0.00569 - 0.00478 * math.sin(omega))  # apparent longitude
        eps0 = 23 + (26 + (21.448 - jc * (46.815 + jc * (0.00059 - jc * 0.001813))) / 60) / 60
        eps = math.radians(eps0 + 0.00256 * math.cos(omega))  # corrected obliquity
        decl = math.asin(math.sin(eps) * math.sin(app_long))
        y = math.tan(eps / 2) ** 2
        L = math.radians(L0)
        eq_time = 4 * math.degrees(y * math.sin(2 * L) - 2 * e * math.sin(M) + 4 * e * y * math.sin(M) * math.cos(2 * L)
                                   - 0.5 * y * y * math.sin(4 * L) - 1.25 * e * e * math.sin(2 * M))  # minutes
        minutes = t.hour * 60 + t.minute + (t.second + t.microsecond / 1e6) / 60
        true_solar = (minutes + eq_time + 4 * longitude_deg) % 1440
        hour = math.radians(true_solar / 4 + 180 if true_solar < 0 else true_solar / 4 - 180)
        lat = math.radians(latitude_deg)
        zenith = math.acos(max(-1.0, min(1.0, math.sin(lat) * math.sin(decl)
                                         + math.cos(lat) * math.cos(decl) * math.cos(hour))))
        el = 90 - math.degrees(zenith)
        te = math.tan(math.radians(el))
        if el > 85:
            r = 0.0
        elif el > 5:
            r = 58.1 / te - 0.07 / te ** 3 + 0.000086 / te ** 5
        elif el > -0.575:
            r = 1735 + el * (-518.2 + el * (103.4 + el * (-12.79 + el * 0.711)))
        else:
            r = -20.772 / te
        c = (math.sin(lat) * math.cos(zenith) - math.sin(decl)) / (math.cos(lat) * math.sin(zenith))
        a = math.degrees(math.acos(max(-1.0, min(1.0, c))))
        az = (a + 180) % 360 if hour > 0 else (540 - a) % 360
        out.append((az, el + r / 3600, el))
    return np.array(out)


def enu(az_deg, el_deg):
    az, el = np.radians(az_deg), np.radians(el_deg)
    return np.stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)], axis=-1)


#: the two algorithms' stated accuracies: Meeus' low-accuracy sun, 0.01 deg in longitude, with
#: Smart's series for the equation of time as NOAA writes it, good to a few seconds of time (a
#: second is 0.0042 deg of hour angle): 0.02 deg in all; the SPA 0.0003 deg. A clock a minute off
#: moves the sun 0.25 deg
GEOMETRIC_DEG = 0.02
#: and two refraction formulas at standard conditions (NOAA's, and the SPA's with its pressure
#: and temperature): within 0.005 deg above 5 deg of elevation, 0.02 deg down to the horizon
REFRACTION_DEG = {5.0: 0.005, 0.0: 0.02}


def assert_where_noaa_puts_the_sun(entries, scene):
    """Each entry's apparent sun direction within the two algorithms' tolerance of NOAA's
    (below the horizon, where the refraction formulas part, not compared)."""
    times = [dt.datetime.fromisoformat(e["time_local"]) for e in entries]
    noaa = noaa_sun(times, scene.site.latitude_deg, scene.site.longitude_deg)
    ours = np.array([e["sun_direction_enu"] for e in entries])
    angle = angles_deg(ours, enu(noaa[:, 0], noaa[:, 1]))
    el = noaa[:, 1]
    high, low = el > 5.0, (el > 0.0) & (el <= 5.0)
    assert high.sum() >= 3
    assert angle[high].max() < GEOMETRIC_DEG + REFRACTION_DEG[5.0], angle[high].max()
    assert not low.any() or angle[low].max() < GEOMETRIC_DEG + REFRACTION_DEG[0.0], angle[low].max()


def angles_deg(a, b):
    """Angles [deg] between rows of ``a`` and ``b`` (normalised; atan2, not arccos: exact near 0)."""
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ij,ij->i", a, b)))


@pytest.mark.parametrize("latitude, longitude, day", [(37.9715, 23.7267, "2026-06-21"), (37.9715, 23.7267, "2026-12-21"),
                                                      (-33.86, 151.21, "2026-03-20"), (64.15, -21.94, "2026-06-21"),
                                                      (0.0, -78.5, "2030-09-23")])
def test_the_sun_is_where_noaa_s_formulas_put_it(latitude, longitude, day):
    """meshprep's sun (the SPA) against NOAA's formulas over a whole day every 7 minutes:
    the true (unrefracted) position within the two algorithms' stated accuracies, the
    apparent one within those and the refraction formulas' difference."""
    import pandas as pd

    from meshprep.sky.ephemeris import sun_positions

    times = pd.date_range(day, periods=24 * 60 // 7, freq="7min", tz="UTC")
    ours = sun_positions(times, latitude, longitude, 100.0)
    noaa = noaa_sun([t.to_pydatetime() for t in times], latitude, longitude)
    up = noaa[:, 2] > 0.0
    true = angles_deg(enu(ours["azimuth_deg"], ours["true_elevation_deg"]), enu(noaa[:, 0], noaa[:, 2]))
    assert up.sum() > 20 and true[up].max() < GEOMETRIC_DEG, true[up].max()
    high = noaa[:, 1] > 5.0
    apparent = angles_deg(ours["direction"], enu(noaa[:, 0], noaa[:, 1]))
    assert apparent[high].max() < GEOMETRIC_DEG + REFRACTION_DEG[5.0], apparent[high].max()


def test_the_clear_sky_at_the_zenith_is_preetham_s_formula():
    """Preetham, Shirley & Smits (1999), eq. in appendix A.2: Y_z = (4.0453 T - 4.9710) tan chi
    - 0.2155 T + 2.4192 [kcd/m²], chi = (4/9 - T/120)(pi - 2 theta_s)."""
    from meshprep.core.colour import REC709_Y
    from meshprep.sky.skymodel import EFFICACY, preetham_sky

    for T in (2.0, 3.0, 6.0):
        for theta_s in (10.0, 35.0, 60.0, 80.0):
            t = math.radians(theta_s)
            sun = np.array([0.0, math.sin(t), math.cos(t)])
            chi = (4 / 9 - T / 120) * (math.pi - 2 * t)
            expected = ((4.0453 * T - 4.9710) * math.tan(chi) - 0.2155 * T + 2.4192) * 1000.0
            rgb = preetham_sky(np.array([[0.0, 0.0, 1.0]]), sun, T)[0]
            assert EFFICACY * float(REC709_Y @ rgb) == pytest.approx(expected, rel=2e-3), (T, theta_s)


def test_a_scene_without_probes_gets_its_day_from_the_ephemeris_and_the_model(small_scene, tmp_path):
    from meshprep.sky.ephemeris import sunrise_sunset

    path = variant(small_scene, tmp_path / "none", "none")
    scene = load_scene(path)
    assert scene.sky is None
    out, report = lapse_of(path)
    lapse = out["lapse"]
    entries = lapse["entries"]
    assert report["sun_direction_source"] == "spa" and report["sun_direction_reason"] == "no probes"
    assert {e["sources"]["sky"] for e in entries} == {"model"} and {e["sources"]["sun_irradiance"] for e in entries} == {"model"}
    # the sun where NOAA's formulas put it, at every entry
    assert_where_noaa_puts_the_sun(entries, scene)
    # from sunrise to sunset: the apparent centre on the horizon, the true one about 0.57 deg
    # below it (refraction there); pvlib at minute resolution
    rise, sets = sunrise_sunset(scene.site.date, scene.site.tz, scene.site.latitude_deg, scene.site.longitude_deg,
                                scene.site.elevation_m, horizon_deg=-0.57)
    first, last = (dt.datetime.fromisoformat(entries[i]["time_local"]) for i in (0, -1))
    assert abs((first - rise).total_seconds()) < 150 and abs((last - sets).total_seconds()) < 150
    # the model's sun: brightest at noon, reddened low (its red exceeds its blue near the horizon)
    E = np.array([e["sun_irradiance_rgb"] for e in entries])
    assert np.argmax(E[:, 1]) in range(len(E) // 2 - 12, len(E) // 2 + 12)
    assert E[0, 0] > E[0, 2] and E[len(E) // 2, 1] > 500


def test_three_probes_give_the_ephemeris_sun_and_a_day_continuous_at_each_probe(small_scene, tmp_path):
    path = variant(small_scene, tmp_path / "three", "three")
    scene = load_scene(path)
    out, report = lapse_of(path)
    entries = out["lapse"]["entries"]
    assert report["sun_direction_source"] == "spa"
    assert "visible in 3 of 3 probes" in report["sun_direction_reason"]
    assert_where_noaa_puts_the_sun(entries, scene)
    # the day is the whole sunlit day, not the probes' 09:00-15:00
    assert entries[0]["time_local"][11:13] in ("05", "06") and entries[-1]["time_local"][11:13] in ("20", "21")
    # at each probe the day's light is the probe's own; just before and after, nearly so
    probes = analyse_probes(scene, 1)
    light = DayLight(scene.site, scene.day, probes, 1, scene.clear_sky.turbidity)
    for p in probes:
        h = p["hours"]
        at = light.at([h - 1e-4, h, h + 1e-4])
        np.testing.assert_allclose(at["sky_sh"][1], p["sh"], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(at["sun_irradiance"][1], p["irradiance"], rtol=1e-9, atol=1e-9)
        scale = np.abs(p["sh"]).max()
        assert np.abs(at["sky_sh"][0] - at["sky_sh"][2]).max() < 1e-3 * scale  # no step across the probe
        assert at["sources"][1]["sky"] == "probe"
    # between probes: the model scaled to them, between the probes' values
    mid = light.at([10.5])
    assert mid["sources"][0]["sky"] == "model scaled to probes"
    lo = min(probes[0]["sh"][0, 1], probes[1]["sh"][0, 1])
    hi = max(probes[0]["sh"][0, 1], probes[1]["sh"][0, 1])
    assert 0.8 * lo < mid["sky_sh"][0, 0, 1] < 1.2 * hi


def test_probes_of_another_day_are_matched_by_the_sun_s_zenith_angle(small_scene, tmp_path):
    from meshprep.sky import sh
    from meshprep.sky.ephemeris import sun_positions

    path = variant(small_scene, tmp_path / "winter", "winter")
    scene = load_scene(path)
    assert scene.day == dt.date(2026, 12, 21) and scene.site.date == dt.date(2026, 6, 21)
    out, report = lapse_of(path)
    entries = out["lapse"]["entries"]
    assert report["sun_direction_source"] == "spa" and "2026-06-21" in report["sun_direction_reason"]
    assert all(e["time_local"].startswith("2026-12-21") for e in entries)
    assert_where_noaa_puts_the_sun(entries, scene)
    # a winter day at 38 deg N: about 9.6 h of sun, the sun no higher than 28.6 deg
    hours = (dt.datetime.fromisoformat(entries[-1]["time_local"]) - dt.datetime.fromisoformat(entries[0]["time_local"]))
    assert 9.3 < hours.total_seconds() / 3600 < 9.9
    assert max(e["sun_elevation_deg"] for e in entries) < 29.0
    # a winter morning time whose sun has the zenith angle of a June morning probe: the sky is
    # that probe's, turned about the vertical by the difference in the sun's azimuth
    probes = analyse_probes(scene, 1)
    light = DayLight(scene.site, scene.day, probes, 1, scene.clear_sky.turbidity, key="zenith")
    p = next(q for q in probes if q["time"].strftime("%H:%M") == "08:00")
    z_probe = sun_positions([p["time"]], scene.site.latitude_deg, scene.site.longitude_deg,
                            scene.site.elevation_m)["zenith_deg"][0]
    lo, hi = 8.0, 12.0  # bisect the winter morning for that zenith angle
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        z = light.at([mid])["spa"]["zenith_deg"][0]
        lo, hi = (mid, hi) if z > z_probe else (lo, mid)
    at = light.at([0.5 * (lo + hi)])
    turn = math.radians(at["spa"]["azimuth_deg"][0] - sun_positions(
        [p["time"]], scene.site.latitude_deg, scene.site.longitude_deg, scene.site.elevation_m)["azimuth_deg"][0])
    expected = sh.rotate_z(p["sh"], -turn)
    assert np.abs(at["sky_sh"][0] - expected).max() < 0.02 * np.abs(p["sh"]).max()
    # the sun's irradiance: the probe's, as the model sun at equal zenith angle is the same
    np.testing.assert_allclose(at["sun_irradiance"][0], p["irradiance"], rtol=0.01)


def test_the_sky_turns_with_rotate_z():
    """sh.rotate_z against the projection of a turned environment."""
    from meshprep.formats.probes import equirect_directions, equirect_solid_angles
    from meshprep.sky import sh

    d, w = equirect_directions(256, 128), equirect_solid_angles(256, 128)

    def env(x):
        return np.stack([np.exp(3 * (x @ np.array([0.6, 0.3, 0.74]))), 1 + x[..., 0] * x[..., 1], (x[..., 2] + 1) ** 2], -1)

    phi = 0.7
    R = np.array([[math.cos(phi), -math.sin(phi), 0], [math.sin(phi), math.cos(phi), 0], [0, 0, 1]])
    for order in (1, 2):
        turned = sh.project(env(d @ R), d, w, order)  # env(R^-1 x): the environment turned by phi
        np.testing.assert_allclose(sh.rotate_z(sh.project(env(d), d, w, order), phi), turned, atol=1e-9)


def test_a_run_that_will_fail_at_the_sky_stage_fails_before_lod(small_scene, tmp_path, capfd):
    from meshprep.cli import main
    from meshprep.pipelines.run import run_pipeline

    folder = tmp_path / "broken"
    path = variant(small_scene, folder, "three")
    (folder / "sky3" / "sky_1200.hdr").unlink()
    (folder / "sky3" / "sky_1200.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 64 +X 128\n")
    with pytest.raises(InputError, match="sky_1200.hdr"):
        run_pipeline(path, tmp_path / "run")
    assert not (tmp_path / "run" / "split").exists() and not (tmp_path / "run" / "lod").exists()
    assert main(["check", str(path)]) == 2
    assert "sky_1200.hdr" in capfd.readouterr().err


def test_each_kind_of_day_runs_to_rendered_frames(small_scene, tmp_path):
    """No probes, three probes, probes of another day: each through ``meshprep run`` to its
    rendered frames, exposed (neither black nor white), the dome drawn."""
    import imagecodecs

    from meshprep.pipelines.run import run_pipeline

    cheap = dict(random_rays=200_000, validate=0, transfer_rays=16, bounces=2, times=("09:00", "16:30"),
                 size="128x96", timelapse=False)
    out = tmp_path / "run"  # one run folder: the geometry is the same for the three days (cached after the first)
    for kind in ("none", "three", "winter"):
        path = variant(small_scene, tmp_path / kind, kind)
        report = run_pipeline(path, out, **cheap)
        ran = {s["stage"] for s in report["stages"] if s["ran"]}
        # what the day changes runs again, and only that: the geometry stages read the model and
        # the room of the manifest, not its [sky] or [lapse] (their cache keys say so)
        assert ran == ({"sky", "split", "lod", "cull", "buffers", "bake", "render"} if kind == "none"
                       else {"sky", "bake", "render"}), (kind, ran)
        render = next(s for s in report["stages"] if s["stage"] == "render")["report"]
        assert [f["time"] for f in render["frames"]] == ["09:00", "16:30"] and all(f["sky_dome"] for f in render["frames"])
        for name in ("frame_0900.png", "frame_1630.png"):
            image = imagecodecs.png_decode((out / "render" / name).read_bytes())
            assert image.shape[0] == 96 and image.shape[1] >= 256  # two windows side by side
            assert 40 < image.mean() < 230, (kind, name, image.mean())
        doc = json.loads((out / "sky" / "lapse.json").read_text())
        assert doc["site"]["date"] == ("2026-12-21" if kind == "winter" else "2026-06-21")
        sky = next(s for s in report["stages"] if s["stage"] == "sky")["report"]
        assert sky["sun_direction_source"] == "spa"
