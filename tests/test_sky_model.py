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
