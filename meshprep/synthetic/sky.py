"""A day of HDR sky probes: Preetham clear sky (:mod:`meshprep.sky.skymodel`), an
attenuated sun disc, drifting clouds.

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

from meshprep.core.colour import REC709_Y
from meshprep.formats.probes import equirect_directions, equirect_solid_angles
from meshprep.sky.ephemeris import sun_positions
from meshprep.sky.skymodel import (
    EFFICACY,
    GROUND_ALBEDO,
    SOLAR_ILLUMINANCE,
    SUN_RADIUS_DEG,
    WAVELENGTH_UM,
    preetham_sky,
    relative_airmass,
    sun_irradiance,
    to_horizon,
)
from meshprep.synthetic.noise import fbm

CLOUD_HEIGHT = 1500.0  # m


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
    model_sun = sun_dir if elevation >= 0 else to_horizon(sun_dir)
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
