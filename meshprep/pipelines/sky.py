"""``meshprep sky``: sun and sky SH for every probe of a scene, a fitted sun path, and the
lapse table (seed system: 92 shadow steps over the sunlit day, two sky images per step)."""

import csv
import datetime as dt
import math
import time
from pathlib import Path

import numpy as np

from meshprep.colour import REC709_Y
from meshprep.errors import InputError
from meshprep.progress import Silent
from meshprep.shading import sh
from meshprep.shading.ephemeris import sun_positions
from meshprep.shading.probes import read_probe
from meshprep.shading.sky import encode_probe
from meshprep.shading.sun import angle_deg, fit_sun_path

TEMPERATURE_C = 12.0  # for refraction (pvlib's default as well)


def _hours(t):
    return t.hour + t.minute / 60 + t.second / 3600 + t.microsecond / 3.6e9


def _pressure_hpa(elevation_m):
    import pvlib

    return float(pvlib.atmosphere.alt2pres(elevation_m)) / 100.0


def analyse_probes(scene, order=1, progress=None):
    """Per probe: time, sun found (direction, irradiance) or why not, sky SH."""
    if scene.sky is None:
        raise InputError(f"{scene.path}: [sky] missing: give probes, mapping and times")
    progress = progress or Silent()
    out = []
    shape = None
    with progress.task("sky probes", total=len(scene.sky.probes)) as advance:
        for path, t in zip(scene.sky.probes, scene.sky.times):
            image = read_probe(path)
            if shape is None:
                shape = image.shape
            elif image.shape != shape:
                raise InputError(f"{path}: probe is {image.shape[1]}x{image.shape[0]}, the first probe "
                                 f"{shape[1]}x{shape[0]}: all probes of a day must have one size")
            enc = encode_probe(image, scene.sky.mapping, order)
            sun = enc["sun"]
            out.append({"file": Path(path).name, "time": t, "hours": _hours(t), "sun_found": sun["found"],
                        "reason": sun.get("reason", ""),
                        "direction": sun["direction"] if sun["found"] else None,
                        "irradiance": sun["irradiance"] if sun["found"] else np.zeros(3),
                        "peak_ratio": sun.get("peak_ratio"), "sh": enc["sh"]})
            advance()
    return out


def _truth_table(scene):
    table = scene.sky.probes[0].parent / "sun_truth.csv"
    if not table.exists():
        return None
    with open(table) as fh:
        return {r["file"]: np.array([float(r[k]) for k in ("dir_x", "dir_y", "dir_z")]) for r in csv.DictReader(fh)}


def sky_stage(inputs, params, progress):
    """inputs: ``scene`` (with its probes); outputs: ``lapse`` (the lapse table, the
    document lapse.json holds)."""
    t0 = time.perf_counter()
    scene = inputs["scene"]
    order = params["order"]
    probes = analyse_probes(scene, order, progress)
    site = scene.site
    seen = [p for p in probes if p["sun_found"]]
    fit_row = np.cumsum([p["sun_found"] for p in probes]) - 1  # probe -> its row in the fit
    if len(seen) < 4:
        raise InputError(f"{scene.path}: the sun is visible in {len(seen)} of {len(probes)} probes; "
                         "a sun path needs at least 4 (check [sky] mapping and the probe exposure)")
    hours = np.array([p["hours"] for p in seen])
    pressure = _pressure_hpa(site.elevation_m)
    path = fit_sun_path(hours, np.array([p["direction"] for p in seen]), site.latitude_deg,
                        pressure_hpa=pressure, temperature_c=TEMPERATURE_C)
    all_hours = np.array([p["hours"] for p in probes])
    fitted = path.direction(all_hours)
    spa = sun_positions([p["time"] for p in probes], site.latitude_deg, site.longitude_deg, site.elevation_m)
    vs_spa = angle_deg(fitted, spa["direction"])
    up = spa["elevation_deg"] > 0
    truth = _truth_table(scene)
    vs_truth = None
    if truth:
        have = [k for k, p in enumerate(probes) if p["file"] in truth and up[k]]
        vs_truth = angle_deg(fitted[have], np.array([truth[probes[k]["file"]] for k in have]))

    # the sunlit part of the day: where the fitted sun is above the horizon, within the probes
    fine = np.linspace(all_hours.min(), all_hours.max(), 2000)
    sunlit = fine[path.direction(fine)[:, 2] > 0]
    if not len(sunlit):
        raise InputError(f"{scene.path}: the fitted sun never rises between the first and last probe")
    n_steps, per_step = scene.lapse.shadow_steps, scene.lapse.sky_per_step
    # entries evenly over the sunlit day; each shadow step starts at its first entry
    entry_hours = np.linspace(sunlit[0], sunlit[-1], n_steps * per_step)
    entry_step = np.repeat(np.arange(n_steps), per_step)

    # the sun's irradiance over the day: measured where the sun is seen; where the fitted sun
    # is up but no sun is seen (clouds cover it), zero — no sun is invented
    lit = fitted[:, 2] > 0
    seen_h = all_hours[lit]
    seen_e = np.array([p["irradiance"] if p["sun_found"] else np.zeros(3) for p in probes])[lit]
    all_sh = np.array([p["sh"] for p in probes])  # (n_probes, n_coef, 3)
    base = dt.datetime.combine(site.date, dt.time(0, 0), tzinfo=site.tz)
    entries = []
    sun_dirs = path.direction(entry_hours)
    for k, (h, step) in enumerate(zip(entry_hours, entry_step)):
        e_sun = np.array([np.interp(h, seen_h, seen_e[:, c]) for c in range(3)])
        sky = np.stack([np.stack([np.interp(h, all_hours, all_sh[:, i, c]) for c in range(3)])
                        for i in range(all_sh.shape[1])])
        nearest = int(np.argmin(np.abs(all_hours - h)))
        # auto exposure: a grey (albedo 0.5) horizontal surface, lit by the sun and the sky,
        # shows at 0.5 before gamma (colour = 2**stops * albedo / pi * E)
        e_sky = sh.irradiance(sky, np.array([0.0, 0.0, 1.0]))
        e_h = float(REC709_Y @ (e_sun * max(sun_dirs[k, 2], 0.0))) + float(REC709_Y @ e_sky)
        stops = math.log2(math.pi / e_h) if e_h > 0 else 0.0
        stamp = base + dt.timedelta(hours=float(h))
        entries.append({
            "index": k, "time_local": stamp.isoformat(timespec="seconds"), "shadow_step": int(step),
            "sun_direction_enu": [round(float(x), 7) for x in sun_dirs[k]],
            "sun_elevation_deg": round(math.degrees(math.asin(max(-1.0, min(1.0, sun_dirs[k, 2])))), 4),
            "sun_irradiance_rgb": [round(float(x), 5) for x in e_sun],
            "sky_sh_rgb": np.round(sky, 6).tolist(), "exposure_stops": round(stops, 4),
            "sky_image": probes[nearest]["file"], "sky_image_index": nearest})
    doc = {
        "format": "meshprep lapse 1", "site": {"latitude_deg": site.latitude_deg, "longitude_deg": site.longitude_deg,
                                                "elevation_m": site.elevation_m, "timezone": site.timezone,
                                                "date": site.date.isoformat()},
        "units": {"sun_irradiance_rgb": "probe radiance x sr (W/m2 per channel for Radiance-calibrated probes)",
                  "sky_sh_rgb": "probe radiance x sr, real orthonormal SH", "sun_direction_enu": "unit vector, x east, y north, z up"},
        "sh_order": order, "sh_coefficients": list(sh.NAMES[: sh.n_coefficients(order)]),
        "shadow_steps": n_steps, "sky_per_step": per_step,
        "sunlit_from": (base + dt.timedelta(hours=float(sunlit[0]))).isoformat(timespec="seconds"),
        "sunlit_to": (base + dt.timedelta(hours=float(sunlit[-1]))).isoformat(timespec="seconds"),
        "entries": entries,
        "probes": [{"file": p["file"], "time_local": p["time"].isoformat(), "sun_found": p["sun_found"],
                    "reason": p["reason"], "fit_inlier": bool(path.inlier[fit_row[k]]) if p["sun_found"] else None,
                    "fit_residual_deg": round(float(path.residual_deg[fit_row[k]]), 5) if p["sun_found"] else None,
                    "sun_irradiance_rgb": np.round(p["irradiance"], 5).tolist(),
                    "sky_sh_rgb": np.round(p["sh"], 6).tolist()} for k, p in enumerate(probes)],
        "sun_path": {"pole_elevation_deg": path.pole_elevation_deg, "declination_deg": path.declination_deg,
                     "solar_noon_local_hours": path.solar_noon_hours, "refraction_pressure_hpa": pressure},
    }
    report = {"stage": "sky", "input_triangles": 0, "output_triangles": 0, "probes": len(probes),
              "probes_with_sun": len(seen), "fit_outliers": int((~path.inlier).sum()),
              "fit_residual_deg": {"max": float(path.residual_deg[path.inlier].max()),
                                   "mean": float(path.residual_deg[path.inlier].mean())},
              "fitted_vs_spa_deg": {"max": float(vs_spa[up].max()), "mean": float(vs_spa[up].mean())} if up.any() else None,
              "fitted_vs_truth_deg": ({"max": float(vs_truth.max()), "mean": float(vs_truth.mean())}
                                      if vs_truth is not None and len(vs_truth) else None),
              "entries": len(entries), "sh_order": order, "seconds": round(time.perf_counter() - t0, 3)}
    return {"lapse": doc}, report


def sky_summary(r):
    truth = r.get("fitted_vs_truth_deg")
    spa = r.get("fitted_vs_spa_deg")
    return (f"{r['entries']} lapse entries from {r['probes']} probes ({r['probes_with_sun']} with a visible sun, "
            f"{r['fit_outliers']} rejected by the path fit)"
            + (f"; fitted sun vs SPA max {spa['max']:.3f} deg" if spa else "")
            + (f", vs truth max {truth['max']:.3f} deg" if truth else ""))


def probe_stage(inputs, params, progress):
    """inputs: ``probe`` (the path of an HDR image); outputs: ``sh`` (its SH and sun, the
    document sh.json holds)."""
    t0 = time.perf_counter()
    probe = inputs["probe"]
    image = read_probe(probe)
    mapping, order, keep_sun = params["mapping"], params["order"], params["keep_sun"]
    enc = encode_probe(image, mapping, order, keep_sun)
    sun = enc["sun"]
    doc = {"probe": str(probe), "mapping": mapping, "order": order, "sun_masked": bool(sun["found"] and not keep_sun),
           "coefficient_names": list(sh.NAMES[: sh.n_coefficients(order)]),
           "sh_rgb": np.round(enc["sh"], 8).tolist(),
           "sun": ({"found": True, "direction": np.round(sun["direction"], 8).tolist(),
                    "irradiance_rgb": np.round(sun["irradiance"], 6).tolist(), "solid_angle_sr": sun["solid_angle_sr"],
                    "peak_ratio": sun["peak_ratio"]} if sun["found"] else {"found": False, "reason": sun["reason"]})}
    return {"sh": doc}, {"stage": "sky", "input_triangles": 0, "output_triangles": 0, "probe": str(probe),
                         "sh_order": order, "sun_found": sun["found"], "masked_sr": enc["masked_sr"],
                         "seconds": round(time.perf_counter() - t0, 3)}


def probe_summary(r):
    return (f"order-{r['sh_order']} SH of {r['probe']}; sun " + ("found" if r["sun_found"] else "not found")
            + (" and masked" if r["masked_sr"] else ""))
