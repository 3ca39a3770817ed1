import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import shared

from meshprep.formats.probes import (
    angular_directions,
    equirect_directions,
    equirect_solid_angles,
    probe_geometry,
    read_hdr,
)
from meshprep.sky import sh
from meshprep.sky.encode import encode_probe
from meshprep.sky.sun import REC709_Y, angle_deg, find_sun, fit_sun_path, refraction_deg

# Ramamoorthi & Hanrahan, "An Efficient Representation for Irradiance Environment Maps",
# SIGGRAPH 2001, figure 3: lighting coefficients L_lm of the Funston Beach sunset probe (RGB)
FUNSTON = np.array([[.68, .69, .70], [.32, .37, .44], [-.17, -.17, -.17], [-.45, -.42, -.34], [-.17, -.17, -.15],
                    [-.08, -.09, -.10], [-.03, -.02, -.01], [.16, .14, .10], [.37, .31, .20]])


@pytest.mark.parametrize("geometry", ["equirect", "angular"])
def test_constant_sky_projects_exactly(geometry):
    if geometry == "equirect":
        d, omega = equirect_directions(256, 128), equirect_solid_angles(256, 128)
    else:
        d, omega = angular_directions(512)
    image = np.ones(d.shape[:2] + (3,)) * [1.0, 2.0, 3.0]
    L = sh.project(image, d, omega, 2)
    tol = 1e-9 if geometry == "equirect" else 2e-3  # the angular map's disc edge is pixelated
    assert np.allclose(L[0], np.sqrt(4 * np.pi) * np.array([1.0, 2.0, 3.0]), rtol=tol)
    assert np.abs(L[1:]).max() < 5e-3 * L[0].max()
    # irradiance of a uniform sky of radiance c is pi c, whatever the normal
    n = np.array([[0, 0, 1.0], [1, 0, 0], [0.6, 0, -0.8]])
    assert np.allclose(sh.irradiance(L, n), np.pi * np.array([1.0, 2.0, 3.0]), rtol=3e-3)


def test_sh_basis_orthonormal():
    d, omega = equirect_directions(512, 256), equirect_solid_angles(512, 256)
    Y = sh.basis(d, 2).reshape(-1, 9)
    gram = (Y * omega.reshape(-1, 1)).T @ Y
    assert np.allclose(gram, np.eye(9), atol=2e-4)


def test_funston_beach_matches_published_coefficients():
    image = read_hdr(shared("sky", "beach_probe.hdr"))
    enc = encode_probe(image, "angular", order=2, keep_sun=True)
    L = enc["sh"]
    # one overall scale (probes differ in exposure): the one that makes the worst coefficient best
    from scipy.optimize import minimize_scalar

    worst = minimize_scalar(lambda k: np.abs(k * L - FUNSTON).max(), bounds=(0.01, 10), method="bounded")
    assert worst.fun <= 0.01 * FUNSTON[0].mean(), worst.fun / FUNSTON[0].mean()
    assert 2.4 < 1 / worst.x < 2.6  # the probe is about 2.5x the paper's exposure


@pytest.mark.parametrize("name", ["rooitou_park_1k.hdr", "immenstadter_horn_1k.hdr", "venice_sunset_1k.hdr"])
def test_real_skies_sun_is_the_disc(name):
    image = read_hdr(shared("sky", name))
    d, omega = probe_geometry(image, "equirect")
    sun = find_sun(image, d, omega, above_horizon=True)
    assert sun["found"]
    lum = image @ REC709_Y
    core = lum > 0.5 * lum.max()  # the disc's core, found independently
    c = (d[core] * (lum[core] * omega[core])[:, None]).sum(0)
    c /= np.linalg.norm(c)
    assert angle_deg(sun["direction"], c)[0] < 1.0
    assert np.all(sun["irradiance"] > 0)


def test_no_sun_is_invented():
    for name in ("kiara_1_dawn_1k.hdr", "uffizi.hdr"):
        image = read_hdr(shared("sky", name))
        d, omega = probe_geometry(image, "equirect")
        assert not find_sun(image, d, omega)["found"]


def test_sun_mask_removes_the_sun_from_the_sky_sh():
    from meshprep.sky.ephemeris import sun_direction
    from meshprep.synthetic.sky import render_probe, sun_irradiance

    class Clear:  # no clouds: nothing but the sun depends on the sun's strength
        def density(self, d, hour):
            return np.zeros(d.shape[:-1])

    sun_dir = sun_direction(140.0, 40.0)
    clear = Clear()
    e_sun = sun_irradiance(np.array([50.0]))[0]
    with_sun, _ = render_probe(256, 128, sun_dir, e_sun, clear, 12.0)
    without, _ = render_probe(256, 128, sun_dir, e_sun * 1e-9, clear, 12.0)
    # the synthetic ground is lit by the sun: compare the sky hemisphere only
    with_sun[64:] = 0.0
    without[64:] = 0.0
    d, omega = probe_geometry(with_sun, "equirect")
    masked = encode_probe(with_sun, "equirect", 2)
    kept = encode_probe(with_sun, "equirect", 2, keep_sun=True)
    ref = sh.project(without, d, omega, 2)
    assert masked["sun"]["found"]
    assert np.abs(masked["sh"] - ref).max() < 0.02 * ref[0].max()
    assert kept["sh"][0, 1] > 2 * ref[0, 1]  # unmasked, the sun dominates
    assert np.allclose(masked["sun"]["irradiance"], e_sun, rtol=0.03)


def test_sun_path_fit_rejects_cloud_outliers(rng):

    import pandas as pd

    from meshprep.sky.ephemeris import sun_positions

    times = pd.date_range("2026-03-20 07:00", "2026-03-20 17:30", freq="15min", tz="Europe/Athens")
    pos = sun_positions(times, 37.97, 23.73, 150.0)
    D = pos["direction"].copy()
    up = pos["elevation_deg"] > 1
    hours = np.array([t.hour + t.minute / 60 for t in times])[up]
    D = D[up] + rng.normal(0, 0.0005, D[up].shape)
    bad = [3, 17, 30]
    D[bad] += [[0.05, 0, 0], [0, -0.04, 0.02], [0.03, 0.03, 0]]  # a cloud's edge, 2-3 degrees off
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    path = fit_sun_path(hours, D, 37.97, pressure_hpa=995.4, temperature_c=12.0)
    assert set(np.flatnonzero(~path.inlier)) == set(bad)
    assert angle_deg(path.direction(hours), pos["direction"][up]).max() < 0.1
    assert path.declination_deg == pytest.approx(0.0, abs=0.3)  # equinox
    assert refraction_deg(0.0) == pytest.approx(0.48, abs=0.02)  # ~29 arcmin at the horizon


def test_lapse_table_on_the_synthetic_day(small_scene, tmp_path):
    out, _ = small_scene
    r = subprocess.run([sys.executable, "-m", "meshprep", "sky", str(out / "scene.toml"), "-o", str(tmp_path / "lapse.json"),
                        "--report", str(tmp_path / "r.json")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lapse = json.loads((tmp_path / "lapse.json").read_text())
    entries = lapse["entries"]
    # the fitted sun against the truth table, recomputed from the files: each lapse entry's
    # direction against the true sun at its time (the truth's path interpolated, every 20 min)
    # and against pvlib's SPA, computed here; both within 0.25 degrees while the sun is up
    import csv
    import datetime as dt

    import pvlib

    with open(out / "sky" / "sun_truth.csv") as fh:
        rows = list(csv.DictReader(fh))
    t_truth = np.array([dt.datetime.fromisoformat(r["time"]).timestamp() for r in rows])
    d_truth = np.array([[float(r[k]) for k in ("dir_x", "dir_y", "dir_z")] for r in rows])
    t_entry = np.array([dt.datetime.fromisoformat(e["time_local"]).timestamp() for e in entries])
    inside = (t_entry >= t_truth[0]) & (t_entry <= t_truth[-1])
    truth_at = np.stack([np.interp(t_entry, t_truth, d_truth[:, c]) for c in range(3)], axis=1)
    truth_at /= np.linalg.norm(truth_at, axis=1, keepdims=True)
    fitted = np.array([e["sun_direction_enu"] for e in entries])
    up = inside & (truth_at[:, 2] > 0.02)
    assert up.sum() > 150
    assert angle_deg(fitted[up], truth_at[up]).max() <= 0.25
    site = lapse["site"]
    import pandas as pd

    spa = pvlib.solarposition.spa_python(pd.DatetimeIndex([e["time_local"] for e in entries]),
                                         site["latitude_deg"], site["longitude_deg"], site["elevation_m"])
    el, az = np.radians(spa["apparent_elevation"].to_numpy()), np.radians(spa["azimuth"].to_numpy())
    d_spa = np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], axis=1)
    high = d_spa[:, 2] > 0.02
    assert angle_deg(fitted[high], d_spa[high]).max() <= 0.25
    assert len(entries) == 92 * 2 and len({e["shadow_step"] for e in entries}) == 92
    assert all(e["sun_elevation_deg"] >= -1e-6 for e in entries)
    times = [e["time_local"] for e in entries]
    assert times == sorted(times)
    assert all(len(e["sky_sh_rgb"]) == 4 and np.isfinite(e["exposure_stops"]) for e in entries)
    noon = max(entries, key=lambda e: e["sun_elevation_deg"])
    assert noon["sun_elevation_deg"] == pytest.approx(75.5, abs=0.2)
    covered = [p for p in lapse["probes"] if not p["sun_found"]]
    assert all(p["reason"] for p in covered)


def test_sky_cli_probe_and_bad_input(tmp_path):
    probe = shared("sky", "rooitou_park_1k.hdr")
    r = subprocess.run([sys.executable, "-m", "meshprep", "sky", "--probe", str(probe), "--order", "2", "-o",
                        str(tmp_path / "sh.json")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    doc = json.loads((tmp_path / "sh.json").read_text())
    assert np.array(doc["sh_rgb"]).shape == (9, 3) and doc["sun"]["found"] and doc["sun_masked"]
    bad = subprocess.run([sys.executable, "-m", "meshprep", "sky", "-o", str(tmp_path / "x.json")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    (tmp_path / "junk.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 4 +X 8\n\x02\x02")
    bad = subprocess.run([sys.executable, "-m", "meshprep", "sky", "--probe", str(tmp_path / "junk.hdr"), "-o",
                          str(tmp_path / "y.json")], capture_output=True, text=True)
    assert bad.returncode == 2 and "junk.hdr" in bad.stderr and not (tmp_path / "y.json").exists()


def test_exr_probes_read_like_hdr(tmp_path):
    import OpenEXR

    from meshprep.formats.probes import read_probe

    image = read_hdr(shared("sky", "pisa.hdr"))
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                      {"RGB": image.astype(np.float32)}) as exr:
        exr.write(str(tmp_path / "pisa.exr"))
    back = read_probe(tmp_path / "pisa.exr")
    assert np.array_equal(back, image)
    (tmp_path / "bad.exr").write_bytes(b"not an exr")
    from meshprep.infra.errors import InputError

    with pytest.raises(InputError, match="bad.exr"):
        read_probe(tmp_path / "bad.exr")
