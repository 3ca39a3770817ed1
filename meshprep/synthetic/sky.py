"""A day of HDR sky probes: Preetham clear sky, an attenuated sun disc, drifting clouds.

Clear sky: A. J. Preetham, P. Shirley, B. Smits, "A Practical Analytic Model for Daylight",
SIGGRAPH 1999, doi:10.1145/311535.311545 — the Perez et al. (1993) luminance distribution
with the paper's turbidity fits (its appendix A.2) for Y, x and y, and its zenith
luminance and chromaticity formulas. Luminance in cd/m² is converted to Radiance's RGB
radiance units with its luminous efficacy of 179 lm/W (pixel luminance = 179 (0.2126 R +
0.7152 G + 0.0722 B) cd/m²), so HDR values are physical up to that convention.

Sun: extraterrestrial illuminance 133.8 klx, attenuated per channel (at 650, 550 and 450 nm)
by Rayleigh (Leckner's fit) and aerosol (Angström, Preetham's beta(T)) optical depths over
the Kasten-Young relative air mass. The disc is drawn with the sun's true angular radius,
or widened to about one pixel where the image is coarser, with its radiance scaled so that
the disc integrates to exactly the tabled irradiance.

Below the horizon: uniform ground radiance, albedo 0.25 of the horizontal irradiance.
Twilight (sun below the horizon) evaluates the model at the horizon and dims it by
exp(-depression / 2°): a documented approximation, not a twilight model.
"""

import math

import numpy as np

from meshprep.colour import REC709_Y  # noqa: F401  (part of this module's API)
from meshprep.shading.ephemeris import sun_positions
from meshprep.shading.probes import equirect_directions, equirect_solid_angles

from .noise import fbm

SUN_RADIUS_DEG = 0.2666
EFFICACY = 179.0  # lm/W, Radiance's convention
SOLAR_ILLUMINANCE = 133_800.0  # lx, outside the atmosphere
WAVELENGTH_UM = np.array([0.65, 0.55, 0.45])
GROUND_ALBEDO = 0.25
CLOUD_HEIGHT = 1500.0  # m

# Preetham 1999, appendix A.2: Perez coefficients as (slope, intercept) in turbidity T
_PEREZ = {
    "Y": [(0.1787, -1.4630), (-0.3554, 0.4275), (-0.0227, 5.3251), (0.1206, -2.5771), (-0.0670, 0.3703)],
    "x": [(-0.0193, -0.2592), (-0.0665, 0.0008), (-0.0004, 0.2125), (-0.0641, -0.8989), (-0.0033, 0.0452)],
    "y": [(-0.0167, -0.2608), (-0.0950, 0.0092), (-0.0079, 0.2102), (-0.0441, -1.6537), (-0.0109, 0.0529)],
}
_ZENITH_X = np.array([[0.00166, -0.00375, 0.00209, 0.0], [-0.02903, 0.06377, -0.03202, 0.00394],
                      [0.11693, -0.21196, 0.06052, 0.25886]])
_ZENITH_Y = np.array([[0.00275, -0.00610, 0.00317, 0.0], [-0.04214, 0.08970, -0.04153, 0.00516],
                      [0.15346, -0.26756, 0.06670, 0.26688]])
_XYZ_TO_RGB = np.array([[3.2404542, -1.5371385, -0.4985314], [-0.9692660, 1.8760108, 0.0415560],
                        [0.0556434, -0.2040259, 1.0572252]])


def _perez(theta, gamma, coeffs):
    A, B, C, D, E = coeffs
    cos_t = np.maximum(np.cos(theta), 0.01)
    return (1 + A * np.exp(B / cos_t)) * (1 + C * np.exp(D * gamma) + E * np.cos(gamma) ** 2)


def preetham_sky(directions, sun_dir, turbidity=2.5):
    """Clear-sky radiance (..., 3) float64 [Radiance RGB, W/(sr m²)] for unit ``directions``
    (..., 3) above the horizon, sun at unit ``sun_dir`` (3,) with elevation >= 0."""
    T = turbidity
    theta_s = math.acos(min(max(float(sun_dir[2]), 0.0), 1.0))
    chi = (4.0 / 9.0 - T / 120.0) * (math.pi - 2 * theta_s)
    Yz = ((4.0453 * T - 4.9710) * math.tan(chi) - 0.2155 * T + 2.4192) * 1000.0  # cd/m²
    th = np.array([theta_s**3, theta_s**2, theta_s, 1.0])
    tt = np.array([T * T, T, 1.0])
    xz, yz = tt @ _ZENITH_X @ th, tt @ _ZENITH_Y @ th
    d = np.asarray(directions, dtype=np.float64)
    theta = np.arccos(np.clip(d[..., 2], -1, 1))
    gamma = np.arccos(np.clip(d @ np.asarray(sun_dir, float), -1, 1))
    out = {}
    for name, zenith in (("Y", Yz), ("x", xz), ("y", yz)):
        coeffs = [a * T + b for a, b in _PEREZ[name]]
        out[name] = zenith * _perez(theta, gamma, coeffs) / _perez(0.0, theta_s, coeffs)
    Y, x, y = out["Y"], out["x"], out["y"]
    X = x / y * Y
    Z = (1 - x - y) / y * Y
    rgb = np.stack([X, Y, Z], -1) @ _XYZ_TO_RGB.T
    return np.clip(rgb, 0, None) / EFFICACY


def relative_airmass(zenith_deg):
    """Kasten & Young (1989) relative optical air mass; inf for the sun below the horizon."""
    z = np.asarray(zenith_deg, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        m = 1.0 / (np.cos(np.radians(z)) + 0.50572 * (96.07995 - z) ** -1.6364)
    return np.where(z <= 90.0, m, np.inf)


def sun_irradiance(zenith_deg, turbidity=2.5):
    """Direct normal irradiance (n, 3) [Radiance RGB units, W/m² per channel] of the clear-sky sun."""
    m = relative_airmass(zenith_deg)[..., None]
    tau_r = 0.008735 * WAVELENGTH_UM ** -4.08  # Leckner (1978)
    beta = 0.04608 * turbidity - 0.04586  # Preetham 1999, appendix A.3
    tau_a = beta * WAVELENGTH_UM ** -1.3
    outside = SOLAR_ILLUMINANCE / EFFICACY  # white outside the atmosphere: luminance of (1, 1, 1) is 1
    with np.errstate(invalid="ignore"):
        e = outside * np.exp(-(tau_r + tau_a) * m)
    return np.nan_to_num(e, nan=0.0, posinf=0.0)


class CloudField:
    """Drifting clouds on a layer at :data:`CLOUD_HEIGHT`: a fractal field plus puffs
    scheduled to pass over the sun at ``cover_times`` (hours)."""

    def __init__(self, seed, wind_mps, cover, sun_at):
        self.seed = seed
        self.wind = np.asarray(wind_mps, float)  # (2,) m/s on the layer
        self.cover = list(cover)  # [(hour, radius_m)]
        self.sun_at = sun_at  # hour -> (3,) sun direction

    def _layer_point(self, d):
        h = CLOUD_HEIGHT / np.maximum(d[..., 2], 0.02)
        return d[..., :2] * h[..., None]

    def density(self, d, hour):
        """(...,) float64 in [0, 1]: cloud density in unit directions ``d`` (..., 3)."""
        p = self._layer_point(d)  # (..., 2) m on the layer
        shift = self.wind * hour * 3600.0
        base = fbm((p - shift) / 900.0, seed=self.seed, octaves=5)
        dens = np.clip((base - 0.28) / 0.25, 0, 1)
        for t0, radius in self.cover:
            c = self._layer_point(self.sun_at(t0)) + self.wind * (hour - t0) * 3600.0
            r2 = np.sum((p - c) ** 2, axis=-1)
            wobble = 1 + 0.25 * fbm((p - c) / 150.0, seed=self.seed + 31, octaves=3)
            dens = np.maximum(dens, np.clip(1.4 * np.exp(-r2 / (2 * (radius * wobble) ** 2)) - 0.2, 0, 1))
        fade = np.clip((d[..., 2] - 0.03) / 0.15, 0, 1)  # thin out towards the horizon: no aliasing
        return dens * fade * fade * (3 - 2 * fade)


def render_probe(width, height, sun_dir, sun_rgb, clouds, hour, turbidity=2.5):
    """One equirect probe.

    Returns
    -------
    image : (H, W, 3) float32 [Radiance RGB radiance]
    transmittance : float in [0, 1] — the clouds' transmittance towards the sun
    """
    d = equirect_directions(width, height)  # (H, W, 3)
    omega = equirect_solid_angles(width, height)
    sun_dir = np.asarray(sun_dir, float)
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, sun_dir[2]))))
    model_sun = sun_dir if elevation >= 0 else _to_horizon(sun_dir)
    dim = 1.0 if elevation >= 0 else math.exp(elevation / 2.0)
    up = d[..., 2] > 0
    sky = np.zeros(d.shape)
    sky[up] = preetham_sky(d[up], model_sun, turbidity) * dim

    # clouds: lit from the sun and the sky, brighter towards the sun (forward scattering)
    dens = clouds.density(d, hour)
    alpha = dens ** 0.7
    sun_lum = float(REC709_Y @ sun_rgb)
    cos_g = np.clip(d @ sun_dir, -1, 1)
    forward = 1 + 2.5 * np.exp((cos_g - 1) / 0.08)
    ambient = float(np.mean(REC709_Y @ sky[up].T)) if up.any() else 0.0
    shade = 1 - 0.55 * dens  # thick cores are darker underneath
    tint = np.asarray(sun_rgb) / max(sun_lum, 1e-12) if sun_lum > 0 else np.ones(3)
    cloud = (0.75 * sun_lum * max(sun_dir[2], 0.0) / math.pi * forward[..., None] * tint
             + 1.6 * ambient) * shade[..., None]
    sky = (1 - alpha[..., None]) * sky + alpha[..., None] * cloud

    transmittance = float(math.exp(-4.0 * clouds.density(sun_dir[None], hour)[0]))
    if elevation > -SUN_RADIUS_DEG:
        _draw_sun(sky, d, omega, sun_dir, np.asarray(sun_rgb) * transmittance, width)

    # ground: uniform, lit by the sun and the sky's upper hemisphere
    e_sky = np.tensordot((sky * d[..., 2:3].clip(0, None))[up].T, omega[up], axes=1)
    e_sun = np.asarray(sun_rgb) * transmittance * max(sun_dir[2], 0.0)
    sky[~up] = GROUND_ALBEDO * (e_sky + e_sun) / math.pi
    return sky.astype(np.float32), transmittance


def _to_horizon(sun_dir):
    h = np.array([sun_dir[0], sun_dir[1], 0.0])
    return h / np.linalg.norm(h)


def _draw_sun(image, d, omega, sun_dir, irradiance, width, sub=8):
    """Add a disc of total irradiance ``irradiance`` (3,) around ``sun_dir`` to ``image``."""
    pixel_deg = 360.0 / width
    radius = math.radians(max(SUN_RADIUS_DEG, 0.6 * pixel_deg))
    near = np.flatnonzero((d.reshape(-1, 3) @ sun_dir) > math.cos(radius + math.radians(3 * pixel_deg)))
    if not len(near):
        return
    H, W = image.shape[:2]
    rows, cols = np.divmod(near, W)
    # supersample each candidate pixel: fraction of its area inside the disc
    o = (np.arange(sub) + 0.5) / sub
    du, dv = np.meshgrid(o, o)
    az = ((cols[:, None] + du.reshape(1, -1)) / W - 0.5) * 2 * math.pi
    el = (0.5 - (rows[:, None] + dv.reshape(1, -1)) / H) * math.pi
    dirs = np.stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el), np.sin(el)], -1)
    inside = (dirs @ sun_dir > math.cos(radius)) & (el > 0)  # (n_near, sub*sub)
    # weight sub-samples by cos(el) so coverage is a share of the pixel's solid angle
    w = np.cos(el)
    cover = (inside * w).sum(1) / w.sum(1)
    solid = (cover * omega.reshape(-1)[near]).sum()
    if solid <= 0:
        return
    radiance = np.asarray(irradiance) / solid  # every covered pixel: same radiance
    flat = image.reshape(-1, 3)
    flat[near] += cover[:, None] * radiance[None, :]


def sky_day(times, site, width, height, seed, turbidity=2.5, n_cover=3, progress=None):
    """Probes for ``times`` (timezone-aware) at ``site`` (latitude_deg, longitude_deg, elevation_m).

    Returns (images list of (H, W, 3) float32, truth dict of per-image arrays).
    """
    lat, lon, elev = site
    pos = sun_positions(times, lat, lon, elev)
    hours = np.array([t.hour + t.minute / 60 + t.second / 3600 for t in times])
    rng = np.random.default_rng(seed)
    day = hours[pos["elevation_deg"] > 15.0]
    cover_hours = sorted(rng.uniform(day.min(), day.max(), n_cover)) if len(day) else []

    def sun_at(hour):
        return np.interp(hour, hours, pos["direction"][:, 0]), np.interp(hour, hours, pos["direction"][:, 1]), \
            np.interp(hour, hours, pos["direction"][:, 2])

    clouds = CloudField(seed, wind_mps=(rng.uniform(4, 8), rng.uniform(-3, 3)),
                        cover=[(h, rng.uniform(200.0, 320.0)) for h in cover_hours],
                        sun_at=lambda h: np.array(sun_at(h)))
    clear = sun_irradiance(pos["zenith_deg"], turbidity)
    images, trans = [], []
    for k, hour in enumerate(hours):
        image, t = render_probe(width, height, pos["direction"][k], clear[k], clouds, hour, turbidity)
        images.append(image)
        trans.append(t)
        if progress:
            progress(1)
    trans = np.array(trans)
    truth = dict(pos)
    truth.update({"clear_irradiance": clear, "cloud_transmittance": trans,
                  "irradiance": clear * trans[:, None], "airmass": relative_airmass(pos["zenith_deg"]),
                  "cover_hours": np.array(cover_hours)})
    return images, truth
