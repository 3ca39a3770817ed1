"""``meshprep sky``: sun and sky SH for every probe of a scene, a fitted sun path, and the
lapse table (seed system: 92 shadow steps over the sunlit day, two sky images per step)."""

import csv
import datetime as dt
import math
import time
from pathlib import Path

import numpy as np

from meshprep.core.colour import REC709_Y
from meshprep.formats.probes import read_probe
from meshprep.infra.errors import InputError
from meshprep.infra.progress import Silent
from meshprep.sky import sh
from meshprep.sky.encode import encode_probe
from meshprep.sky.ephemeris import sun_positions
from meshprep.sky.sun import angle_deg, fit_sun_path
from meshprep.sky.tasks import probe_encodings

TEMPERATURE_C = 12.0  # for refraction (pvlib's default as well)


def _hours(t):
    return t.hour + t.minute / 60 + t.second / 3600 + t.microsecond / 3.6e9


def _pressure_hpa(elevation_m):
    import pvlib

    return float(pvlib.atmosphere.alt2pres(elevation_m)) / 100.0


def analyse_probes(scene, order=1, progress=None, cluster=None, figures=None):
    """Per probe: time, sun found (direction, irradiance) or why not, sky SH. ``cluster``
    (a :class:`meshprep.infra.cluster.Cluster`): a task a probe, the same results, its figures
    (workers, tasks, bytes, seconds) put in the dict ``figures`` where one is given."""
    if scene.sky is None:
        return []
    progress = progress or Silent()
    out = []
    shape = None
    with progress.task("sky probes" + (f" on {cluster.workers} workers" if cluster else ""),
                       total=len(scene.sky.probes)) as advance:
        if cluster is not None:
            encoded, tasks = probe_encodings(cluster, scene.sky.probes, scene.sky.mapping, order, advance)
            if figures is not None:
                figures.update(tasks)
        else:
            def encoded_here():
                for path in scene.sky.probes:
                    image = read_probe(path)
                    yield image.shape, encode_probe(image, scene.sky.mapping, order)
                    advance()

            encoded = encoded_here()
        for path, t, (image_shape, enc) in zip(scene.sky.probes, scene.sky.times, encoded):
            if shape is None:
                shape = image_shape
            elif image_shape != shape:
                raise InputError(f"{path}: probe is {image_shape[1]}x{image_shape[0]}, the first probe "
                                 f"{shape[1]}x{shape[0]}: all probes of a day must have one size")
            sun = enc["sun"]
            out.append({"file": Path(path).name, "time": t, "hours": _hours(t), "sun_found": sun["found"],
                        "reason": sun.get("reason", ""),
                        "direction": sun["direction"] if sun["found"] else None,
                        "irradiance": sun["irradiance"] if sun["found"] else np.zeros(3),
                        "peak_ratio": sun.get("peak_ratio"), "sh": enc["sh"]})
    return out


def _truth_table(scene):
    table = scene.sky.probes[0].parent / "sun_truth.csv"
    if not table.exists():
        return None
    with open(table) as fh:
        return {r["file"]: np.array([float(r[k]) for k in ("dir_x", "dir_y", "dir_z")]) for r in csv.DictReader(fh)}


#: a sun path is fitted to the probes' suns where at least this many are seen
MIN_FIT = 4
#: probes whose model sun is lower than this [deg] give no irradiance ratio (the model's
#: near-horizon sun is too faint to divide by)
MIN_RATIO_ELEVATION = 2.0
#: beyond the first and last probe, the probes' residual sky (what the scaled model does not
#: explain: clouds, surroundings) fades out over this much of the interpolation key (hours on
#: the probes' day; degrees of zenith angle on another day)
FADE_HOURS = 1.0
FADE_DEG = 10.0


def _day_times(day, tz, hours):
    base = dt.datetime.combine(day, dt.time(0, 0), tzinfo=tz)
    return [base + dt.timedelta(hours=float(h)) for h in np.atleast_1d(hours)]


class DayLight:
    """The sun and the sky of one day at any local time: a physical clear-sky model
    (:mod:`meshprep.sky.skymodel`), scaled to match the probes where there are any.

    Between probes the model's sun irradiance is multiplied by the probes' measured-to-model
    ratio (per channel, interpolated), and the model's sky SH by the ratio of the probes' and
    the model's L00 (per channel), plus the probes' residual SH (what the scaled model does
    not explain) interpolated between them; at a probe both equal the probe's own values, so
    the day is continuous at each probe. Beyond the first and last probe the ratios hold and
    the residual fades out (:data:`FADE_HOURS`). On another day than the probes' (``key`` =
    "zenith"), probes are matched by the sun's zenith angle on the same side of noon, not by
    clock time, and their residual sky is turned about the vertical by the difference in
    the sun's azimuth.
    """

    def __init__(self, site, day, probes, order, turbidity, key="hours"):
        self.site, self.day, self.order, self.turbidity, self.key_kind = site, day, order, turbidity, key
        self._noons = {}
        self.probes = probes
        n = len(probes)
        self.n_coef = sh.n_coefficients(order)
        if n:
            spa = sun_positions([p["time"] for p in probes], site.latitude_deg, site.longitude_deg, site.elevation_m)
            self.probe_key = self._key(np.array([p["hours"] for p in probes]), spa, site.date)
            self.probe_az = np.radians(spa["azimuth_deg"])
            m_sun = self._model_sun(spa)
            m_sky = self._model_sky(spa, m_sun)
            E = np.array([p["irradiance"] for p in probes], np.float64)
            S = np.array([p["sh"] for p in probes], np.float64)
            up = spa["elevation_deg"] > MIN_RATIO_ELEVATION
            self.sun_nodes = np.flatnonzero(up & (m_sun.min(axis=1) > 0))
            self.sun_ratio = E[self.sun_nodes] / m_sun[self.sun_nodes]
            dc = m_sky[:, 0, :]
            self.sky_nodes = np.flatnonzero(dc.min(axis=1) > 1e-9)
            q = S[self.sky_nodes, 0, :] / dc[self.sky_nodes]
            self.sky_ratio = q
            self.residual = S[self.sky_nodes] - m_sky[self.sky_nodes] * q[:, None, :]

    # -- the interpolation key: hours on the probes' day, or the signed zenith angle ---------
    def _key(self, hours, spa, date):
        if self.key_kind == "hours":
            return np.asarray(hours, np.float64)
        return np.where(np.asarray(hours) < self._noon(date), -1.0, 1.0) * spa["zenith_deg"]

    def _noon(self, date):
        """Local hours of the sun's highest point on ``date`` (minute resolution), once a date."""
        if date not in self._noons:
            fine = np.linspace(0, 24, 24 * 60 + 1)[:-1]
            pos = sun_positions(_day_times(date, self.site.tz, fine), self.site.latitude_deg,
                                self.site.longitude_deg, self.site.elevation_m)
            self._noons[date] = fine[int(np.argmax(pos["elevation_deg"]))]
        return self._noons[date]

    def _model_sun(self, spa):
        from meshprep.sky.skymodel import sun_irradiance

        return sun_irradiance(spa["zenith_deg"], self.turbidity)  # (n, 3) direct normal

    def _model_sky(self, spa, m_sun):
        from meshprep.sky.skymodel import clear_sky_sh

        return np.array([clear_sky_sh(d, e, self.order, self.turbidity) for d, e in zip(spa["direction"], m_sun)])

    def at(self, hours):
        """The day's light at local ``hours`` on :attr:`day`: dict of ``sun_irradiance``
        (n, 3), ``sky_sh`` (n, n_coef, 3), ``spa`` (sun_positions' dict), ``key`` (n,) and
        per time the ``sources`` of its sun irradiance and sky."""
        hours = np.atleast_1d(np.asarray(hours, np.float64))
        spa = sun_positions(_day_times(self.day, self.site.tz, hours), self.site.latitude_deg,
                            self.site.longitude_deg, self.site.elevation_m)
        m_sun = self._model_sun(spa)
        m_sky = self._model_sky(spa, m_sun)
        key = self._key(hours, spa, self.day)
        n = len(hours)
        sources = [{"sun_irradiance": "model", "sky": "model"} for _ in range(n)]
        e_sun, sky = m_sun.copy(), m_sky.copy()
        if self.probes and len(self.sun_nodes):
            k = self.probe_key[self.sun_nodes]
            r = np.stack([np.interp(key, k, self.sun_ratio[:, c]) for c in range(3)], axis=1)
            e_sun = m_sun * r
            for s in sources:
                s["sun_irradiance"] = "model scaled to probes"
        if self.probes and len(self.sky_nodes):
            k = self.probe_key[self.sky_nodes]
            q = np.stack([np.interp(key, k, self.sky_ratio[:, c]) for c in range(3)], axis=1)
            res = self._residual(key, hours, spa)
            fade = FADE_HOURS if self.key_kind == "hours" else FADE_DEG
            outside = np.maximum(k[0] - key, 0) + np.maximum(key - k[-1], 0)
            w = np.clip(1 - outside / fade, 0, 1)
            sky = m_sky * q[:, None, :] + w[:, None, None] * res
            for s in sources:
                s["sky"] = "model scaled to probes"
        if self.probes:
            probe_key = self.probe_key
            tol = 1 / 60 if self.key_kind == "hours" else 0.05
            for i in range(n):
                j = int(np.argmin(np.abs(probe_key - key[i])))
                if abs(probe_key[j] - key[i]) <= tol:
                    sources[i] = {"sun_irradiance": "probe", "sky": "probe", "probe": self.probes[j]["file"]}
        return {"sun_irradiance": e_sun, "sky_sh": sky, "spa": spa, "key": key, "sources": sources}

    def _residual(self, key, hours, spa):
        """The probes' residual SH interpolated at ``key`` (n, n_coef, 3); on another day each
        probe's residual turned by the sun's azimuth difference first."""
        k = self.probe_key[self.sky_nodes]
        R = self.residual
        if self.key_kind == "hours":
            flat = R.reshape(len(k), -1)
            return np.stack([np.interp(key, k, flat[:, c]) for c in range(flat.shape[1])], axis=1).reshape(
                (len(key),) + R.shape[1:])
        az = np.radians(spa["azimuth_deg"])
        probe_az = self.probe_az[self.sky_nodes]
        out = np.empty((len(key),) + R.shape[1:])
        for i, x in enumerate(key):
            j = int(np.clip(np.searchsorted(k, x) - 1, 0, len(k) - 1))
            j1 = min(j + 1, len(k) - 1)
            t = 0.0 if j1 == j else float(np.clip((x - k[j]) / (k[j1] - k[j]), 0, 1))
            # compass azimuth grows clockwise (east of north); rotate_z turns counter-clockwise
            a = sh.rotate_z(R[j], -(az[i] - probe_az[j]))
            b = sh.rotate_z(R[j1], -(az[i] - probe_az[j1]))
            out[i] = (1 - t) * a + t * b
        return out


def _sun_path(scene, probes, other_day):
    """The sun's direction over the day: a path fitted to the probes' suns, or the ephemeris
    (pvlib's SPA) with the reason. Returns (direction(hours) function, source, reason, path)."""
    site = scene.site
    seen = [p for p in probes if p["sun_found"]]
    reason = None
    if not probes:
        reason = "no probes"
    elif other_day:
        reason = f"the probes are of {site.date.isoformat()}, the lapse table of {scene.day.isoformat()}"
    elif len(seen) < MIN_FIT:
        reason = f"the sun is visible in {len(seen)} of {len(probes)} probes; a path fit needs {MIN_FIT}"
    if reason is None:
        hours = np.array([p["hours"] for p in seen])
        path = fit_sun_path(hours, np.array([p["direction"] for p in seen]), site.latitude_deg,
                            pressure_hpa=_pressure_hpa(site.elevation_m), temperature_c=TEMPERATURE_C)
        if int(path.inlier.sum()) >= MIN_FIT:
            return path.direction, "fit", None, path
        reason = f"the path fit kept {int(path.inlier.sum())} of {len(seen)} suns; it needs {MIN_FIT}"

    def spa_direction(hours):
        return sun_positions(_day_times(scene.day, site.tz, hours), site.latitude_deg, site.longitude_deg,
                             site.elevation_m)["direction"]

    return spa_direction, "spa", reason, None


def sky_stage(inputs, params, progress):
    """inputs: ``scene`` (with its probes, if any); outputs: ``lapse`` (the lapse table, the
    document lapse.json holds).

    The sun's direction is fitted to the probes' suns (as the seed system did) where there
    are enough on the probes' own day, else taken from the ephemeris (pvlib's SPA); its
    irradiance and the sky's SH come from the probes where there are probes and from the
    clear-sky model scaled to match them between and beyond them (:class:`DayLight`). Each
    lapse entry says where its sun and sky came from.
    """
    t0 = time.perf_counter()
    scene = inputs["scene"]
    order = params["order"]
    site = scene.site
    import contextlib

    with contextlib.ExitStack() as stack:
        c = None
        if params.get("scheduler") and scene.sky is not None:
            from meshprep.infra import cluster

            c = stack.enter_context(cluster.connect(params["scheduler"]))
        probe_cluster = {}
        probes = analyse_probes(scene, order, progress, c, probe_cluster)
    other_day = scene.day != site.date
    direction, direction_source, direction_reason, path = _sun_path(scene, probes, other_day)
    light = DayLight(site, scene.day, probes, order, scene.clear_sky.turbidity,
                     key="zenith" if other_day else "hours")

    # the sunlit part of the day: where the sun is above the horizon — within the probes'
    # span where the path is fitted to them, else from sunrise to sunset
    if path is not None:
        all_hours = np.array([p["hours"] for p in probes])
        fine = np.linspace(all_hours.min(), all_hours.max(), 2000)
    else:
        fine = np.linspace(0, 24, 24 * 60 + 1)[:-1]
    sunlit = fine[direction(fine)[:, 2] > 0]
    if not len(sunlit):
        raise InputError(f"{scene.path}: the sun never rises on {scene.day.isoformat()} at latitude "
                         f"{site.latitude_deg} (polar night): there is no sunlit day to bake")
    n_steps, per_step = scene.lapse.shadow_steps, scene.lapse.sky_per_step
    # entries evenly over the sunlit day; each shadow step starts at its first entry
    entry_hours = np.linspace(sunlit[0], sunlit[-1], n_steps * per_step)
    entry_step = np.repeat(np.arange(n_steps), per_step)
    day = light.at(entry_hours)
    # the ephemeris' directions are the ones DayLight just computed; a fitted path its own
    sun_dirs = day["spa"]["direction"] if path is None else direction(entry_hours)
    base = dt.datetime.combine(scene.day, dt.time(0, 0), tzinfo=site.tz)
    entries = []
    for k, (h, step) in enumerate(zip(entry_hours, entry_step)):
        e_sun, sky = day["sun_irradiance"][k], day["sky_sh"][k]
        # auto exposure: a grey (albedo 0.5) horizontal surface, lit by the sun and the sky,
        # shows at 0.5 before gamma (colour = 2**stops * albedo / pi * E)
        e_sky = sh.irradiance(sky, np.array([0.0, 0.0, 1.0]))
        e_h = float(REC709_Y @ (e_sun * max(sun_dirs[k, 2], 0.0))) + float(REC709_Y @ e_sky)
        stops = math.log2(math.pi / e_h) if e_h > 0 else 0.0
        stamp = base + dt.timedelta(hours=float(h))
        entry = {
            "index": k, "time_local": stamp.isoformat(timespec="seconds"), "shadow_step": int(step),
            "sun_direction_enu": [round(float(x), 7) for x in sun_dirs[k]],
            "sun_elevation_deg": round(math.degrees(math.asin(max(-1.0, min(1.0, sun_dirs[k, 2])))), 4),
            "sun_irradiance_rgb": [round(float(x), 5) for x in e_sun],
            "sky_sh_rgb": np.round(sky, 6).tolist(), "exposure_stops": round(stops, 4),
            "sources": dict(day["sources"][k], sun_direction=direction_source)}
        if probes:
            nearest = int(np.argmin(np.abs(light.probe_key - day["key"][k])))
            entry.update({"sky_image": probes[nearest]["file"], "sky_image_index": nearest})
        entries.append(entry)
    fit_row = np.cumsum([p["sun_found"] for p in probes]) - 1  # probe -> its row in the fit
    doc = {
        "format": "meshprep lapse 1", "site": {"latitude_deg": site.latitude_deg, "longitude_deg": site.longitude_deg,
                                                "elevation_m": site.elevation_m, "timezone": site.timezone,
                                                "date": scene.day.isoformat(), "probes_date": site.date.isoformat()},
        "units": {"sun_irradiance_rgb": "probe radiance x sr (W/m2 per channel for Radiance-calibrated probes)",
                  "sky_sh_rgb": "probe radiance x sr, real orthonormal SH", "sun_direction_enu": "unit vector, x east, y north, z up"},
        "sh_order": order, "sh_coefficients": list(sh.NAMES[: sh.n_coefficients(order)]),
        "shadow_steps": n_steps, "sky_per_step": per_step,
        "sunlit_from": (base + dt.timedelta(hours=float(sunlit[0]))).isoformat(timespec="seconds"),
        "sunlit_to": (base + dt.timedelta(hours=float(sunlit[-1]))).isoformat(timespec="seconds"),
        "clear_sky": {"model": "Preetham 1999", "turbidity": scene.clear_sky.turbidity},
        "sun_direction": {"source": direction_source, "reason": direction_reason},
        "entries": entries,
        "probes": [{"file": p["file"], "time_local": p["time"].isoformat(), "sun_found": p["sun_found"],
                    "reason": p["reason"],
                    "fit_inlier": bool(path.inlier[fit_row[k]]) if path is not None and p["sun_found"] else None,
                    "fit_residual_deg": (round(float(path.residual_deg[fit_row[k]]), 5)
                                         if path is not None and p["sun_found"] else None),
                    "sun_irradiance_rgb": np.round(p["irradiance"], 5).tolist(),
                    "sky_sh_rgb": np.round(p["sh"], 6).tolist()} for k, p in enumerate(probes)],
    }
    report = {"stage": "sky", "input_triangles": 0, "output_triangles": 0, "probes": len(probes),
              "probes_with_sun": sum(p["sun_found"] for p in probes), "entries": len(entries), "sh_order": order,
              "day": scene.day.isoformat(), "sun_direction_source": direction_source,
              "sun_direction_reason": direction_reason,
              "entries_by_source": {kind: _count_sources(entries, kind) for kind in ("sun_irradiance", "sky")}}
    if probe_cluster:
        report["probe_cluster"] = probe_cluster
    if path is not None:
        doc["sun_path"] = {"pole_elevation_deg": path.pole_elevation_deg, "declination_deg": path.declination_deg,
                           "solar_noon_local_hours": path.solar_noon_hours,
                           "refraction_pressure_hpa": _pressure_hpa(site.elevation_m)}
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
        report.update({
            "fit_outliers": int((~path.inlier).sum()),
            "fit_residual_deg": {"max": float(path.residual_deg[path.inlier].max()),
                                 "mean": float(path.residual_deg[path.inlier].mean())},
            "fitted_vs_spa_deg": {"max": float(vs_spa[up].max()), "mean": float(vs_spa[up].mean())} if up.any() else None,
            "fitted_vs_truth_deg": ({"max": float(vs_truth.max()), "mean": float(vs_truth.mean())}
                                    if vs_truth is not None and len(vs_truth) else None)})
    report["seconds"] = round(time.perf_counter() - t0, 3)
    return {"lapse": doc}, report


def _count_sources(entries, kind):
    out = {}
    for e in entries:
        out[e["sources"][kind]] = out.get(e["sources"][kind], 0) + 1
    return out


def sky_summary(r):
    truth = r.get("fitted_vs_truth_deg")
    spa = r.get("fitted_vs_spa_deg")
    if r.get("sun_direction_source", "fit") == "fit":
        sun = f"{r['fit_outliers']} rejected by the path fit"
    else:
        sun = f"sun from the ephemeris: {r['sun_direction_reason']}"
    sky = r.get("entries_by_source", {}).get("sky", {})
    return (f"{r['entries']} lapse entries from {r['probes']} probes ({r['probes_with_sun']} with a visible sun, "
            f"{sun})" + (f"; sky: {', '.join(f'{v} {k}' for k, v in sky.items())}" if sky else "")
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
