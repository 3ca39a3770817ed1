import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from meshprep.core.room import RoomBox, Window, shaft

BOX = RoomBox(np.array([-57.0, 50.0, 0.0]), np.array([-53.0, 54.0, 2.5]))
EAST = Window(np.array([-53.0, 52.1, 0.5]), np.array([0.0, -2.0, 0.0]), np.array([0.0, 0.0, 1.5]), (1024, 768), "east")


def test_box_sampling_uniform_inside(rng):
    for method in ("random", "sobol"):
        p = BOX.sample(4096, rng, method)
        assert BOX.contains(p).all()
        # uniform: the mean is the centre and each axis' variance is size²/12
        assert np.allclose(p.mean(0), BOX.center, atol=0.05 * BOX.size.max())
        assert np.allclose(p.var(0), BOX.size**2 / 12, rtol=0.1)
    assert len(BOX.corners()) == 8 and BOX.contains(BOX.corners()).all()


def test_window_geometry(rng):
    assert EAST.area == pytest.approx(3.0)
    # u x v points back into the room
    assert (BOX.center - EAST.center) @ EAST.normal > 0
    p = EAST.points(1000, rng)
    assert np.allclose((p - EAST.origin) @ EAST.normal, 0)
    st_ = np.stack([(p - EAST.origin) @ EAST.u / EAST.width**2, (p - EAST.origin) @ EAST.v / EAST.height**2], 1)
    assert (st_ >= 0).all() and (st_ <= 1).all()
    px = EAST.pixel_centers(stride=64)
    assert px.shape == (12, 16, 3)
    assert px[0, 0, 2] > px[-1, 0, 2]  # row 0 is the top


def _project(P, V, p):
    h = P @ V @ np.append(p, 1.0)
    return h[:3] / h[3]


@pytest.mark.parametrize("eye", [BOX.center, BOX.min + 0.1, BOX.max - 0.1, np.array([-53.5, 50.2, 2.4])])
def test_off_axis_projection_maps_window_to_ndc_corners(eye):
    P, V = EAST.off_axis_projection(eye, near=0.05, far=1000)
    ndc = np.array([_project(P, V, c)[:2] for c in EAST.corners()])
    assert np.allclose(ndc, [[-1, -1], [1, -1], [1, 1], [-1, 1]], atol=1e-9)
    # a point beyond the window on the ray eye -> window point keeps its window position
    s, t = 0.3, 0.8
    w = EAST.origin + s * EAST.u + t * EAST.v
    far = eye + 37.0 * (w - eye)
    assert np.allclose(_project(P, V, far)[:2], [2 * s - 1, 2 * t - 1], atol=1e-9)
    assert -1 < _project(P, V, far)[2] < 1


def test_off_axis_projection_refuses_eye_outside():
    with pytest.raises(ValueError, match="room side"):
        EAST.off_axis_projection(np.array([-40.0, 52.0, 1.0]))


@settings(max_examples=60, deadline=None)
@given(st.tuples(*[st.floats(0, 1)] * 3), st.tuples(*[st.floats(0, 1)] * 2), st.floats(1.001, 200.0))
def test_shaft_is_conservative(e_unit, w_unit, t):
    """Every point seen from a box point through the window is inside the shaft."""
    sh = shaft(BOX, EAST)
    e = BOX.min + np.array(e_unit) * BOX.size
    w = EAST.origin + w_unit[0] * EAST.u + w_unit[1] * EAST.v
    p = e + t * (w - e)
    assert sh.contains(p, tol=1e-7 * t)[0]


def test_shaft_excludes_what_no_eye_can_see():
    sh = shaft(BOX, EAST)
    assert not sh.contains(BOX.center)[0]  # inside the room, behind the window
    assert not sh.contains(np.array([-60.0, 52.0, 1.0]))[0]  # behind the window's wall
    assert sh.contains(np.array([0.0, 40.0, 1.5]))[0]  # straight ahead through the window
    # eyes touching the window's wall see along it at grazing angles; set back 1 m they
    # cannot: from (-54, 50) through the window's north edge (-53, 52.1) the view reaches
    # y = 52.1 + 2.1 * 13 at x = -40, and the shaft's bound is exact for this edge
    back = RoomBox(BOX.min, BOX.max - np.array([1.0, 0, 0]))
    sh = shaft(back, EAST)
    assert sh.contains(np.array([-40.0, 52.1 + 2.1 * 13 - 0.01, 1.0]))[0]
    assert not sh.contains(np.array([-40.0, 52.1 + 2.1 * 13 + 0.01, 1.0]))[0]
    assert not sh.contains(np.array([-40.0, 120.0, 1.0]))[0]
