"""Frames: ENU <-> NED vectors, geodetic <-> mission ENU (pymap3d), team agreement."""

import math

import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from companion.mavlink.frames import (
    Geodetic,
    VecEnu,
    VecNed,
    enu_to_geodetic,
    enu_to_ned,
    geodetic_to_enu,
    global_position_int_to_enu,
    heading_deg_from_enu,
    ned_to_enu,
)

finite = st.floats(-1e4, 1e4, allow_nan=False)


def test_enu_to_ned_swaps_axes_and_flips_up():
    assert enu_to_ned(VecEnu(1.0, 2.0, 3.0)) == VecNed(north=2.0, east=1.0, down=-3.0)
    assert ned_to_enu(VecNed(2.0, 1.0, -3.0)) == VecEnu(east=1.0, north=2.0, up=3.0)


def test_vectors_of_the_wrong_frame_are_refused():
    with pytest.raises(TypeError, match="VecEnu"):
        enu_to_ned(VecNed(1.0, 2.0, 3.0))
    with pytest.raises(TypeError, match="VecNed"):
        ned_to_enu((1.0, 2.0, 3.0))


@settings(max_examples=100, deadline=None)
@given(finite, finite, finite)
def test_enu_ned_round_trip(e, n, u):
    v = VecEnu(e, n, u)
    assert ned_to_enu(enu_to_ned(v)) == v


def test_geodetic_to_enu_known_offsets():
    o = Geodetic(47.0, 8.0, 500.0)
    north = geodetic_to_enu(Geodetic(47.0 + 1.0 / 111_200, 8.0, 500.0), o)
    assert north.north == pytest.approx(1.0, abs=0.01)
    assert abs(north.east) < 1e-6
    up = geodetic_to_enu(Geodetic(47.0, 8.0, 600.0), o)
    assert up.up == pytest.approx(100.0, abs=1e-6)
    east = geodetic_to_enu(Geodetic(47.0, 8.001, 500.0), o)
    assert east.east == pytest.approx(111_320 * math.cos(math.radians(47.0)) * 0.001, rel=3e-3)


@settings(max_examples=100, deadline=None)
@given(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(-100, 2000),
       st.floats(-60, 60), st.floats(-179, 179))
def test_enu_geodetic_round_trip(e, n, u, lat0, lon0):
    o = Geodetic(lat0, lon0, 100.0)
    back = geodetic_to_enu(enu_to_geodetic(VecEnu(e, n, u), o), o)
    assert_allclose(back, (e, n, u), atol=1e-6)


def test_vehicles_with_homes_kilometres_apart_agree_on_positions():
    """Each vehicle flies in its own local frame; from GLOBAL_POSITION_INT both land in
    the one mission frame, and the same physical point agrees to well under a metre."""
    origin = Geodetic(47.397742, 8.545594, 488.0)
    home_a = enu_to_geodetic(VecEnu(-3000.0, 1500.0, 0.0), origin)
    home_b = enu_to_geodetic(VecEnu(4000.0, -2500.0, 20.0), origin)
    point = enu_to_geodetic(VecEnu(500.0, 800.0, 120.0), origin)
    seen = []
    for home in (home_a, home_b):
        # the vehicle's own local NED position of the point (its EKF origin = home)
        n, e, d = pymap3d.geodetic2ned(*point, *home)
        lat, lon, alt = pymap3d.ned2geodetic(n, e, d, *home)  # what its GPS reports
        seen.append(global_position_int_to_enu(round(lat * 1e7), round(lon * 1e7),
                                               round(alt * 1000), origin))
    assert math.dist(seen[0], seen[1]) < 1.0
    assert math.dist(seen[0], (500.0, 800.0, 120.0)) < 1.0


def test_heading_from_enu():
    assert heading_deg_from_enu(VecEnu(0.0, 1.0, 0.0)) == pytest.approx(0.0)
    assert heading_deg_from_enu(VecEnu(1.0, 0.0, 0.0)) == pytest.approx(90.0)
    assert heading_deg_from_enu(VecEnu(0.0, -1.0, 0.0)) == pytest.approx(180.0)
    assert heading_deg_from_enu(VecEnu(-1.0, 0.0, 0.0)) == pytest.approx(270.0)
