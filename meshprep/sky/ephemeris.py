"""The sun's position from site and time: NREL SPA through pvlib.

Reda & Andreas, "Solar position algorithm for solar radiation applications", Solar Energy
76 (2004) 577-589, doi:10.1016/j.solener.2003.12.003 (pvlib's ``nrel_numpy`` method).
"""

import numpy as np
import pandas as pd


def sun_direction(azimuth_deg, elevation_deg):
    """(n, 3) float64 [unit vector, ENU: x east, y north, z up] from compass azimuth
    (degrees clockwise from north) and elevation (degrees above the horizon)."""
    a = np.radians(np.asarray(azimuth_deg, dtype=np.float64))
    e = np.radians(np.asarray(elevation_deg, dtype=np.float64))
    return np.stack([np.sin(a) * np.cos(e), np.cos(a) * np.cos(e), np.sin(e)], axis=-1)


def direction_to_azel(direction):
    """Inverse of :func:`sun_direction`: (azimuth_deg in [0, 360), elevation_deg)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    az = np.degrees(np.arctan2(d[..., 0], d[..., 1])) % 360.0
    el = np.degrees(np.arcsin(np.clip(d[..., 2], -1, 1)))
    return az, el


def sun_positions(times, latitude_deg, longitude_deg, elevation_m=0.0):
    """Sun position for timezone-aware ``times`` at a site.

    Returns
    -------
    dict of (n_times,) float64 arrays: ``azimuth_deg`` (clockwise from north),
    ``elevation_deg`` (apparent, with refraction), ``true_elevation_deg``, ``zenith_deg``
    (apparent), and ``direction`` (n_times, 3) [unit vector, ENU] from the apparent position.
    """
    import pvlib

    index = pd.DatetimeIndex(list(times))
    if index.tz is None:
        raise ValueError("times must be timezone-aware (local civil time at the site)")
    pos = pvlib.solarposition.get_solarposition(index, latitude_deg, longitude_deg,
                                                altitude=elevation_m, method="nrel_numpy")
    az = pos["azimuth"].to_numpy(np.float64)
    el = pos["apparent_elevation"].to_numpy(np.float64)
    return {"azimuth_deg": az, "elevation_deg": el,
            "true_elevation_deg": pos["elevation"].to_numpy(np.float64),
            "zenith_deg": pos["apparent_zenith"].to_numpy(np.float64),
            "direction": sun_direction(az, el)}


def sunrise_sunset(date, tz, latitude_deg, longitude_deg, elevation_m=0.0, horizon_deg=-0.833):
    """Local times when the sun's upper limb crosses the horizon (minute resolution).

    Returns (sunrise, sunset) as timezone-aware datetimes, or None for polar day/night.
    """
    start = pd.Timestamp(date).tz_localize(tz)
    minutes = pd.date_range(start, periods=24 * 60, freq="min")
    import pvlib

    el = pvlib.solarposition.get_solarposition(minutes, latitude_deg, longitude_deg, altitude=elevation_m,
                                               method="nrel_numpy")["elevation"].to_numpy()
    up = el > horizon_deg
    rises = np.flatnonzero(~up[:-1] & up[1:])
    sets = np.flatnonzero(up[:-1] & ~up[1:])
    if not len(rises) or not len(sets):
        return None
    return minutes[rises[0] + 1].to_pydatetime(), minutes[sets[-1]].to_pydatetime()
