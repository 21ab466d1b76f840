"""Eq. (3) safety filter and sample check: the filter's output always satisfies eq. (3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.planner.limits import FlightLimits, check_sample, limit_velocity, wrap_angle

LIM = FlightLimits()
comp = st.floats(-200, 200, allow_nan=False)
vec = st.tuples(comp, comp, comp)
zero_or_vec = st.one_of(st.just((0.0, 0.0, 0.0)), vec)


def _heading(v):
    return math.atan2(v[1], v[0])


def _assert_eq3(v_prev, out, dt, z):
    assert np.isfinite(out).all()
    vh = math.hypot(out[0], out[1])
    assert LIM.v_min_mps - 1e-9 <= vh <= LIM.v_max_mps + 1e-9
    gamma = math.atan2(out[2], vh)
    assert LIM.gamma_min_rad - 1e-9 <= gamma <= LIM.gamma_max_rad + 1e-9
    if math.hypot(v_prev[0], v_prev[1]) > 1e-3:
        turn = float(wrap_angle(_heading(out) - _heading(v_prev)))
        assert abs(turn) <= LIM.omega_max_rad_s * dt + 1e-9
    if LIM.h_min_m <= z <= LIM.h_max_m:
        assert LIM.h_min_m - 1e-6 <= z + out[2] * dt <= LIM.h_max_m + 1e-6


@settings(max_examples=100, deadline=None)
@given(zero_or_vec, zero_or_vec, st.floats(0.01, 5.0), st.floats(-500, 3500))
def test_output_satisfies_eq3(v_prev, v_des, dt, z):
    out = limit_velocity(np.array(v_prev), np.array(v_des), dt, LIM, z)
    _assert_eq3(v_prev, out, dt, z)
    if not LIM.h_min_m <= z <= LIM.h_max_m:  # outside the band: head back
        assert (out[2] > 0) == (z < LIM.h_min_m)


@settings(max_examples=100, deadline=None)
@given(st.floats(30, 70), st.floats(-np.pi, np.pi), st.floats(0.05, 2.0))
def test_reversal_turns_by_exactly_the_limit(v, psi, dt):
    v_prev = np.array([v * math.cos(psi), v * math.sin(psi), 0.0])
    out = limit_velocity(v_prev, -v_prev, dt, LIM, 1000.0)
    turn = float(wrap_angle(_heading(out) - psi))
    assert abs(turn) == pytest.approx(min(LIM.omega_max_rad_s * dt, math.pi), abs=1e-9)
    # flown at the nearest flyable speed: ‖ū_xy‖ cos(the turn still left), clipped
    left = math.pi - abs(turn)
    want = min(max(v * math.cos(left), LIM.v_min_mps), LIM.v_max_mps)
    assert math.hypot(out[0], out[1]) == pytest.approx(want)


@pytest.mark.parametrize("ask_deg", [10.0, 45.0, 80.0, 120.0, 179.0])
def test_a_turn_the_rate_limit_cuts_short_is_flown_slower(ask_deg):
    """The filter's speed is the desired one projected on the heading it can reach:
    a reachable turn keeps 60 m/s, one cut short slows (a reversal flies at v_min), so
    the UAV travels less far the wrong way while it turns."""
    dt = 1.0
    a = math.radians(ask_deg)
    out = limit_velocity(np.array([60.0, 0.0, 0.0]), 60.0 * np.array([math.cos(a),
                                                                       math.sin(a), 0.0]),
                         dt, LIM, 1000.0)
    left = max(a - LIM.omega_max_rad_s * dt, 0.0)
    speed = math.hypot(out[0], out[1])
    assert speed == pytest.approx(max(60.0 * math.cos(left), LIM.v_min_mps))
    assert (speed == pytest.approx(60.0)) == (left == 0.0)


def test_feasible_command_passes_unchanged():
    v_prev = np.array([50.0, 0.0, 0.0])
    v_des = np.array([49.0, 5.0, 3.0])
    np.testing.assert_allclose(limit_velocity(v_prev, v_des, 1.0, LIM, 1000.0), v_des)


def test_batch_nonfinite_and_zero_inputs():
    v_prev = np.array([[50.0, 0, 0], [np.nan, 0, 0], [0, 0, 0], [0, 40, 0]])
    v_des = np.array([[np.inf, 0, 0], [0, 50, 0], [0, 0, 0], [0, 0, -80]])
    z = np.array([1000.0, 1000.0, 1000.0, 1000.0])
    out = limit_velocity(v_prev, v_des, 1.0, LIM, z)
    assert out.shape == (4, 3) and np.isfinite(out).all()
    np.testing.assert_allclose(out[0], [50.0, 0, 0])        # non-finite wish: hold
    np.testing.assert_allclose(out[1], [0, 50.0, 0], atol=1e-12)  # unknown v_prev: free
    assert math.hypot(*out[2][:2]) == pytest.approx(LIM.v_min_mps)
    np.testing.assert_allclose(out[3], [0, 30.0, -30.0 * math.tan(math.radians(30))],
                               atol=1e-9)                   # steep dive: γ_min at v_min
    for k in range(4):
        _assert_eq3(np.nan_to_num(v_prev[k]), out[k], 1.0, z[k])


def test_altitude_band_caps_the_climb():
    out = limit_velocity(np.array([50.0, 0, 0]), np.array([50.0, 0, 25.0]), 1.0, LIM, 2990.0)
    assert out[2] == pytest.approx(10.0)


def test_bad_dt_is_an_error():
    with pytest.raises(ValueError, match="dt_s"):
        limit_velocity(np.zeros(3), np.zeros(3), 0.0, LIM, 1000.0)


def test_filtered_path_passes_check_sample():
    """Integrating the filter's output gives a path that check_sample finds feasible."""
    rng = np.random.default_rng(3)
    dt = 1.0
    p = np.array([0.0, 0.0, 1000.0])
    v = np.array([50.0, 0.0, 0.0])
    path = [p]
    for _ in range(200):
        v = limit_velocity(v, rng.normal(0, 80, 3), dt, LIM, p[2])
        p = p + v * dt
        path.append(p)
    check = check_sample(np.array(path), dt, LIM)
    assert check.feasible(tol=1e-7), check.violations(tol=1e-7)


def test_check_sample_counts_each_violation():
    dt = 1.0
    path = np.array([[0.0, 0, 1000], [50, 0, 1000], [50, 50, 1000],   # 90° turn
                     [50, 60, 1000],                                    # 10 m/s: slow
                     [50, 110, 1100],                                   # γ ≈ 63°
                     [50, 160, 150]])                                   # below h_min
    check = check_sample(path, dt, LIM)
    counts = check.violations()
    assert counts["turn"] >= 1 and counts["speed"] >= 1
    assert counts["gamma"] == 2 and counts["altitude"] == 1
    assert not check.feasible()
    assert check.turn_rad.shape == (4,) and check.gamma_rad.shape == (5,)
    assert check.turn_excess_rad[0] == pytest.approx(math.pi / 2 - LIM.omega_max_rad_s)
    ok = check_sample(np.array([[0.0, 0, 1000], [50, 0, 1000], [100, 5, 1010]]), dt, LIM)
    assert ok.feasible()
    with pytest.raises(ValueError, match="positions_m"):
        check_sample(np.zeros((4, 2)), dt, LIM)
