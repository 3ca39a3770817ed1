"""A physical clear sky and sun: the Preetham model, for scenes with few probes or none.

Clear sky: A. J. Preetham, P. Shirley, B. Smits, "A Practical Analytic Model for Daylight",
SIGGRAPH 1999, doi:10.1145/311535.311545 — the Perez et al. (1993) luminance distribution
with the paper's turbidity fits (its appendix A.2) for Y, x and y, and its zenith
luminance and chromaticity formulas. Luminance in cd/m² is converted to Radiance's RGB
radiance units with its luminous efficacy of 179 lm/W (pixel luminance = 179 (0.2126 R +
0.7152 G + 0.0722 B) cd/m²), so values are physical up to that convention.

Sun: extraterrestrial illuminance 133.8 klx, attenuated per channel (at 650, 550 and 450 nm)
by Rayleigh (Leckner's fit) and aerosol (Angström, Preetham's beta(T)) optical depths over
the Kasten-Young relative air mass.

Below the horizon: uniform ground radiance, albedo 0.25 of the horizontal irradiance.
Twilight (sun below the horizon) evaluates the model at the horizon and dims it by
exp(-depression / 2°): a documented approximation, not a twilight model.

Why Preetham: its formulas are published in full (zenith luminance and chromaticity, five
Perez coefficients linear in turbidity), need no data tables, and are what the synthetic
probes are drawn with, so the model can be checked against probes whose truth is known.
Hosek and Wilkie (2012) fit low suns and turbid skies better, but their model is a table of
fitted coefficients per turbidity, albedo and wavelength that meshprep does not ship; it is
not compared here.
"""

import math

import numpy as np

from meshprep.formats.probes import equirect_directions, equirect_solid_angles

SUN_RADIUS_DEG = 0.2666
EFFICACY = 179.0  # lm/W, Radiance's convention
SOLAR_ILLUMINANCE = 133_800.0  # lx, outside the atmosphere
WAVELENGTH_UM = np.array([0.65, 0.55, 0.45])
GROUND_ALBEDO = 0.25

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


def to_horizon(sun_dir):
    h = np.array([sun_dir[0], sun_dir[1], 0.0])
    n = np.linalg.norm(h)
    return h / n if n > 0 else np.array([0.0, 1.0, 0.0])


def clear_sky_image(sun_dir, sun_rgb, width=128, height=64, turbidity=2.5):
    """An equirect image (height, width, 3) float64 [Radiance RGB radiance] of the clear sky
    for the sun at unit ``sun_dir`` (3,) [ENU], without the sun's disc, over a uniform ground
    lit by the sky and by the sun's direct normal irradiance ``sun_rgb`` (3,)."""
    d = equirect_directions(width, height)
    omega = equirect_solid_angles(width, height)
    sun_dir = np.asarray(sun_dir, float)
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, float(sun_dir[2])))))
    model_sun = sun_dir if elevation >= 0 else to_horizon(sun_dir)
    dim = 1.0 if elevation >= 0 else math.exp(elevation / 2.0)
    up = d[..., 2] > 0
    sky = np.zeros(d.shape)
    sky[up] = preetham_sky(d[up], model_sun, turbidity) * dim
    e_sky = np.tensordot((sky * d[..., 2:3].clip(0, None))[up].T, omega[up], axes=1)
    e_sun = np.asarray(sun_rgb, float) * max(float(sun_dir[2]), 0.0)
    sky[~up] = GROUND_ALBEDO * (e_sky + e_sun) / math.pi
    return sky


def clear_sky_sh(sun_dir, sun_rgb, order=1, turbidity=2.5, width=128):
    """SH coefficients (n_coef, 3) of :func:`clear_sky_image` (the sky and the ground, no sun)."""
    from meshprep.sky import sh

    image = clear_sky_image(sun_dir, sun_rgb, width, width // 2, turbidity)
    return sh.project(image, equirect_directions(width, width // 2), equirect_solid_angles(width, width // 2), order)
