"""The sun in HDR sky probes, and a robust fit of its path over the day.

As in the seed system: the brightest pixels' centroid gives the sun's direction and their
radiance times their solid angle its irradiance; a smooth fit over the day rejects the
outliers that clouds cause. The path model is the sun's true one: a circle of constant
declination about the celestial pole swept at 15°/hour (Earth's rotation), so a day's
fit has four parameters: the pole's elevation and azimuth, the declination, solar noon.
"""

import math

import numpy as np

from meshprep.core.colour import REC709_Y

HOUR_ANGLE_RATE = 2 * math.pi / 24.0  # rad / hour


def angle_deg(a, b):
    """(n,) float64 [degrees] between unit vectors ``a`` and ``b`` (n, 3)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    return np.degrees(2 * np.arcsin(np.clip(np.linalg.norm(a - b, axis=-1) / 2, 0, 1)))


def find_sun(image, directions, omega, min_ratio=20.0, max_radius_deg=3.0, above_horizon=False):
    """Locate the sun in one probe.

    Parameters
    ----------
    image : (H, W, 3) float [linear radiance]
    directions : (H, W, 3) float64 [unit]; omega : (H, W) float64 [sr], 0 outside the map
    min_ratio : float — the peak must be this many times brighter than the brightest 1 % of
        the sky away from it, or no sun is reported (night, overcast, a bright horizon)
    max_radius_deg : float — the sun's pixels lie within this angle of the peak (or two
        pixels, where pixels are coarser)

    Returns
    -------
    dict: ``found`` bool, ``reason`` str, and when found ``direction`` (3,) [unit],
    ``irradiance`` (3,) [image units x sr], ``solid_angle_sr``, ``pixels`` (n,) flat indices,
    ``peak_ratio``.
    """
    img = np.asarray(image, np.float64)
    lum = img @ REC709_Y
    valid = np.asarray(omega) > 0
    if above_horizon:
        valid &= directions[..., 2] > -0.02
    if not valid.any() or lum[valid].max() <= 0:
        return {"found": False, "reason": "the probe is black"}
    flat_lum = np.where(valid, lum, -np.inf).reshape(-1)
    peak = int(np.argmax(flat_lum))
    d = directions.reshape(-1, 3)
    om = np.asarray(omega).reshape(-1)
    pitch = math.degrees(math.sqrt(float(om[peak]))) if om[peak] > 0 else 0.0
    radius = max(max_radius_deg, 2.0 * pitch)
    cos_to_peak = d @ d[peak]
    near = cos_to_peak > math.cos(math.radians(radius))
    ring = (cos_to_peak < math.cos(math.radians(radius))) & (cos_to_peak > math.cos(math.radians(2.5 * radius)))
    ring &= valid.reshape(-1)
    away = valid.reshape(-1) & (cos_to_peak < math.cos(math.radians(4 * radius)))
    if not away.any() or not ring.any():
        return {"found": False, "reason": "the probe is too small to tell a sun from the sky"}
    sky_top = float(np.percentile(lum.reshape(-1)[away], 99.0))
    ratio = float(flat_lum[peak]) / max(sky_top, 1e-30)
    if ratio < min_ratio:
        return {"found": False, "reason": f"no sun: the brightest pixel is only {ratio:.1f}x the bright sky",
                "peak_ratio": ratio}
    background = np.median(img.reshape(-1, 3)[ring], axis=0)  # (3,)
    excess = img.reshape(-1, 3) - background
    bright = near & valid.reshape(-1) & (lum.reshape(-1) > float(REC709_Y @ background) + 0.02 * float(flat_lum[peak]))
    pixels = np.flatnonzero(bright)
    w = (excess[pixels] @ REC709_Y).clip(0, None) * om[pixels]
    centroid = (d[pixels] * w[:, None]).sum(axis=0)
    centroid /= np.linalg.norm(centroid)
    irradiance = (excess[pixels].clip(0, None) * om[pixels, None]).sum(axis=0)
    return {"found": True, "reason": "", "direction": centroid, "irradiance": irradiance,
            "solid_angle_sr": float(om[pixels].sum()), "pixels": pixels, "peak_ratio": ratio}


def _path(params, hours):
    elev, azim, decl, noon = params
    p = np.array([math.sin(azim) * math.cos(elev), math.cos(azim) * math.cos(elev), math.sin(elev)])
    z = np.array([0.0, 0.0, 1.0])
    e1 = z - (z @ p) * p
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(p, e1)
    H = HOUR_ANGLE_RATE * (np.asarray(hours, np.float64) - noon)
    return (math.sin(decl) * p[None] + math.cos(decl) * (np.cos(H)[:, None] * e1[None] - np.sin(H)[:, None] * e2[None]))


def refraction_deg(true_elevation_deg, pressure_hpa=1010.0, temperature_c=10.0):
    """Atmospheric refraction [degrees] for a true elevation: Saemundsson (1986), scaled
    for pressure and temperature (Meeus, Astronomical Algorithms, ch. 16)."""
    h = np.asarray(true_elevation_deg, np.float64)
    r = 1.02 / np.tan(np.radians(h + 10.3 / (h + 5.11)))  # arcmin
    r *= (pressure_hpa / 1010.0) * (283.0 / (273.0 + temperature_c))
    return np.where(h > -2.0, r / 60.0, 0.0)


def _unrefract(D, pressure_hpa, temperature_c):
    """Apparent directions (n, 3) -> true ones, by fixed-point inversion of the refraction."""
    apparent = np.degrees(np.arcsin(np.clip(D[:, 2], -1, 1)))
    true = apparent.copy()
    for _ in range(8):
        true = apparent - refraction_deg(true, pressure_hpa, temperature_c)
    return _with_elevation(D, true)


def _with_elevation(D, elevation_deg):
    horiz = D[:, :2] / np.maximum(np.linalg.norm(D[:, :2], axis=1, keepdims=True), 1e-300)
    e = np.radians(elevation_deg)[:, None]
    return np.concatenate([horiz * np.cos(e), np.sin(e)], axis=1)


class SunPath:
    """A fitted daily sun path; ``direction(hours)`` gives (n, 3) apparent unit vectors [ENU]."""

    def __init__(self, params, residual_deg, inlier, pressure_hpa=None, temperature_c=10.0):
        self.params = np.asarray(params, np.float64)
        self.residual_deg = residual_deg
        self.inlier = inlier
        self.pressure_hpa = pressure_hpa
        self.temperature_c = temperature_c

    def direction(self, hours):
        D = _path(self.params, np.atleast_1d(hours))
        if self.pressure_hpa is None:
            return D
        true = np.degrees(np.arcsin(np.clip(D[:, 2], -1, 1)))
        return _with_elevation(D, true + refraction_deg(true, self.pressure_hpa, self.temperature_c))

    @property
    def pole_elevation_deg(self):
        return math.degrees(self.params[0])

    @property
    def declination_deg(self):
        return math.degrees(self.params[2])

    @property
    def solar_noon_hours(self):
        return float(self.params[3])


def fit_sun_path(hours, directions, latitude_deg=45.0, outlier_deg=0.75, pressure_hpa=1010.0, temperature_c=10.0):
    """Robust fit of observed (apparent) sun directions (n, 3) at local ``hours`` (n,) [h].

    The observations are freed of refraction first (``pressure_hpa`` None: not), the true
    path is fitted — soft-L1 least squares (scipy), then a refit on the inliers (residual
    <= ``outlier_deg``) — and refraction is put back when the path is evaluated.
    ``latitude_deg`` only seeds the pole's elevation.
    """
    from scipy.optimize import least_squares

    hours = np.asarray(hours, np.float64)
    observed = np.asarray(directions, np.float64)
    D = observed if pressure_hpa is None else _unrefract(observed, pressure_hpa, temperature_c)
    if len(hours) < 4:
        raise ValueError(f"a sun path needs at least 4 observations, got {len(hours)}")
    k = int(np.argmax(D[:, 2]))
    lat = math.radians(latitude_deg)
    decl0 = math.asin(np.clip(D[k, 2], -1, 1)) - (math.pi / 2 - lat)
    x0 = np.array([lat, 0.0, decl0, hours[k]])

    def residual(x, H, obs):
        return (_path(x, H) - obs).reshape(-1)

    scale = math.radians(0.3)
    fit = least_squares(residual, x0, loss="soft_l1", f_scale=scale, args=(hours, D))
    res = angle_deg(_path(fit.x, hours), D)
    inlier = res <= outlier_deg
    if inlier.sum() >= 4 and not inlier.all():
        fit = least_squares(residual, fit.x, loss="soft_l1", f_scale=scale, args=(hours[inlier], D[inlier]))
        res = angle_deg(_path(fit.x, hours), D)
        inlier = res <= outlier_deg
    path = SunPath(fit.x, None, inlier, pressure_hpa, temperature_c)
    path.residual_deg = angle_deg(path.direction(hours), observed)
    return path
