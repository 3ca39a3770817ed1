import numpy as np
import pytest

from meshprep.sky.ephemeris import direction_to_azel, sun_direction
from meshprep.synthetic.sky import (
    EFFICACY,
    REC709_Y,
    SOLAR_ILLUMINANCE,
    preetham_sky,
    relative_airmass,
    sun_irradiance,
)


def _dir(az, el):
    return sun_direction(az, el)


def test_preetham_zenith_matches_its_formula():
    """At the zenith the model returns the paper's zenith luminance Yz (eq. in A.2)."""
    T, theta_s = 3.0, np.radians(40.0)
    chi = (4 / 9 - T / 120) * (np.pi - 2 * theta_s)
    Yz = ((4.0453 * T - 4.9710) * np.tan(chi) - 0.2155 * T + 2.4192) * 1000
    rgb = preetham_sky(np.array([[0.0, 0.0, 1.0]]), _dir(120.0, 50.0), T)[0]
    assert REC709_Y @ rgb * EFFICACY == pytest.approx(Yz, rel=1e-3)


def test_preetham_shape():
    sun = _dir(90.0, 30.0)
    # symmetric about the solar meridian, brightest next to the sun, bluer away from it
    a, b = preetham_sky(np.array([_dir(60.0, 20.0), _dir(120.0, 20.0)]), sun)
    assert np.allclose(a, b, rtol=1e-9)
    near, far = preetham_sky(np.array([_dir(90.0, 35.0), _dir(270.0, 35.0)]), sun)
    assert REC709_Y @ near > 3 * (REC709_Y @ far)
    assert far[2] / far[0] > near[2] / near[0]


def test_kasten_young_airmass():
    # Kasten & Young (1989), table: m(0) = 0.9997, m(60) = 1.9954, m(85) = 10.32 (approx)
    m = relative_airmass([0.0, 60.0, 85.0, 90.0, 95.0])
    assert m[0] == pytest.approx(1.0, abs=1e-3)
    assert m[1] == pytest.approx(1.995, abs=3e-3)
    assert m[2] == pytest.approx(10.3, rel=0.02)
    assert 30 < m[3] < 45 and np.isinf(m[4])


def test_sun_irradiance_realistic_and_reddening():
    e = sun_irradiance(np.array([0.0, 60.0, 88.0, 95.0]))
    lux = e @ REC709_Y * EFFICACY
    assert 95_000 < lux[0] < 115_000  # clear high sun: about 100 klx direct
    assert lux[0] < SOLAR_ILLUMINANCE
    assert e[2, 0] / e[2, 2] > e[0, 0] / e[0, 2] * 3  # low sun is red
    assert np.all(e[3] == 0)


@pytest.mark.parametrize("az, el", [(0.0, 0.0), (45.0, 10.0), (200.0, 80.0), (359.0, -5.0)])
def test_direction_round_trip(az, el):
    a, e = direction_to_azel(sun_direction(az, el))
    assert a == pytest.approx(az) and e == pytest.approx(el)


# Preetham, Shirley & Smits, "A Practical Analytic Model for Daylight" (SIGGRAPH 1999),
# appendix A.2, typed here from the paper: the Perez coefficients A..E of Y, x and y as
# (factor of T, constant), and the zenith chromaticity polynomials
PAPER_PEREZ = {
    "Y": ((0.1787, -1.4630), (-0.3554, 0.4275), (-0.0227, 5.3251), (0.1206, -2.5771), (-0.0670, 0.3703)),
    "x": ((-0.0193, -0.2592), (-0.0665, 0.0008), (-0.0004, 0.2125), (-0.0641, -0.8989), (-0.0033, 0.0452)),
    "y": ((-0.0167, -0.2608), (-0.0950, 0.0092), (-0.0079, 0.2102), (-0.0441, -1.6537), (-0.0109, 0.0529)),
}
PAPER_ZENITH_X = ((0.00166, -0.00375, 0.00209, 0.0), (-0.02903, 0.06377, -0.03202, 0.00394),
                  (0.11693, -0.21196, 0.06052, 0.25886))
PAPER_ZENITH_Y = ((0.00275, -0.00610, 0.00317, 0.0), (-0.04214, 0.08970, -0.04153, 0.00516),
                  (0.15346, -0.26756, 0.06670, 0.26688))
# linear sRGB (Rec. 709 primaries, D65) to CIE XYZ, IEC 61966-2-1
SRGB_TO_XYZ = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                        [0.0193339, 0.1191920, 0.9503041]])


def paper_sky(theta, gamma, theta_s, T):
    """Y [cd/m²], x, y of the sky at zenith angle ``theta`` and angle ``gamma`` from the sun
    (arrays), the sun at zenith angle ``theta_s``, turbidity ``T``: the paper's formulas."""
    def F(th, ga, c):
        A, B, C, D, E = (a * T + b for a, b in c)
        return (1 + A * np.exp(B / np.cos(th))) * (1 + C * np.exp(D * ga) + E * np.cos(ga) ** 2)

    chi = (4 / 9 - T / 120) * (np.pi - 2 * theta_s)
    zenith = {"Y": ((4.0453 * T - 4.9710) * np.tan(chi) - 0.2155 * T + 2.4192) * 1000.0}
    powers = np.array([theta_s ** 3, theta_s ** 2, theta_s, 1.0])
    for name, table in (("x", PAPER_ZENITH_X), ("y", PAPER_ZENITH_Y)):
        zenith[name] = np.array([T * T, T, 1.0]) @ np.array(table) @ powers
    return {k: zenith[k] * F(theta, gamma, PAPER_PEREZ[k]) / F(0.0, theta_s, PAPER_PEREZ[k]) for k in zenith}


@pytest.mark.parametrize("T", [2.0, 3.0, 5.0, 8.0])
def test_the_whole_dome_is_the_published_model(T):
    """meshprep's sky everywhere on the dome (every 4 deg of azimuth, 1 to 89 deg of
    elevation) at five sun elevations, against the paper's luminance distribution and
    chromaticity computed here: the luminance within 1e-5 of the formula, the chromaticity
    within 1e-5 (the radiance converted back to XYZ with the sRGB standard's matrix)."""
    az, el = np.meshgrid(np.arange(0.0, 360.0, 4.0), np.arange(1.0, 90.0, 4.0), indexing="ij")
    dirs = _dir(az.ravel(), el.ravel())
    for sun_az, sun_el in ((130.0, 5.0), (150.0, 20.0), (180.0, 45.0), (220.0, 70.0), (10.0, 88.0)):
        sun = _dir(sun_az, sun_el)
        rgb = preetham_sky(dirs, sun, T)
        XYZ = rgb @ SRGB_TO_XYZ.T * EFFICACY
        theta = np.arccos(dirs[:, 2])
        gamma = np.arccos(np.clip(dirs @ sun, -1, 1))
        want = paper_sky(theta, gamma, np.radians(90.0 - sun_el), T)
        inside = (rgb > 0).all(axis=1)  # colours outside the sRGB gamut are clipped: chromaticity not kept
        assert inside.mean() > 0.97, (T, sun_el, inside.mean())
        Y = XYZ[:, 1]
        s = XYZ.sum(axis=1)
        assert np.abs(Y[inside] / want["Y"][inside] - 1).max() < 1e-5, (T, sun_el)
        assert np.abs(XYZ[inside, 0] / s[inside] - want["x"][inside]).max() < 1e-5, (T, sun_el)
        assert np.abs(XYZ[inside, 1] / s[inside] - want["y"][inside]).max() < 1e-5, (T, sun_el)
