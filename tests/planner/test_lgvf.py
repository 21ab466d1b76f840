"""LGVF (eqs. 6–10): speed, Lyapunov decrease, moving-target correction, guards."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from companion.planner.lgvf import (
    goal_velocity,
    lgvf_velocity,
    lyapunov_distance,
    lyapunov_gradient,
    lyapunov_rate,
    moving_target_correction,
    moving_target_velocity,
)

R, H, LAM = 500.0, 500.0, 0.01
coord = st.floats(-5000, 5000, allow_nan=False)
height = st.floats(0.0, 3000.0, allow_nan=False)
speed = st.floats(30.0, 70.0)


@settings(max_examples=100, deadline=None)
@given(coord, coord, height, speed)
def test_horizontal_speed_is_v0_and_counter_clockwise(x, y, h, v0):
    u = lgvf_velocity(np.array([x, y, h]), v0, R, H, LAM)
    assert np.isfinite(u).all()
    assert np.hypot(u[0], u[1]) == pytest.approx(v0, rel=1e-9)
    if np.hypot(x, y) > 1.0:
        # angular momentum about the target is positive: counter-clockwise
        assert x * u[1] - y * u[0] > 0


@settings(max_examples=100, deadline=None)
@given(coord, coord, height, speed)
def test_lyapunov_rate_closed_form_matches_gradient_and_numeric(x, y, h, v0):
    assume(np.hypot(x, y) > 1e-3)  # the r → 0 guard is tested on its own below
    rel = np.array([x, y, h])
    u = lgvf_velocity(rel, v0, R, H, LAM)
    closed = lyapunov_rate(rel, v0, R, H, LAM)
    grad = lyapunov_gradient(rel, R, H) @ u
    # central difference of V_d along the flow
    eps = 1e-3
    numeric = (lyapunov_distance(rel + eps * u, R, H)
               - lyapunov_distance(rel - eps * u, R, H)) / (2 * eps)
    scale = 1.0 + abs(closed)
    roundoff = 1e-15 * lyapunov_distance(rel, R, H) / eps  # of the central difference
    # the central difference's truncation error scales with |∇V|·|u| (the size of the
    # terms that cancel into V̇), not with V̇ itself, which can be near 0 on the cycle
    fd_scale = 1.0 + float(np.linalg.norm(lyapunov_gradient(rel, R, H)) * np.linalg.norm(u))
    assert closed <= 0.0
    assert grad == pytest.approx(closed, abs=1e-9 * scale)
    assert numeric == pytest.approx(closed, abs=1e-6 * fd_scale + roundoff)


def test_lyapunov_rate_vanishes_only_on_the_limit_cycle():
    on = np.array([R, 0.0, H])
    assert lyapunov_rate(on, 50.0, R, H, LAM) == pytest.approx(0.0, abs=1e-9)
    assert lyapunov_rate(on + [10, 0, 0], 50.0, R, H, LAM) < 0
    assert lyapunov_rate(on + [0, 0, 10], 50.0, R, H, LAM) < 0


def test_on_the_cycle_the_field_is_tangent_and_level():
    u = lgvf_velocity(np.array([0.0, R, H]), 50.0, R, H, LAM)
    np.testing.assert_allclose(u, [-50.0, 0.0, 0.0], atol=1e-12)


def test_batch_axis_and_per_uav_speed():
    rel = np.array([[1000.0, 0, 900], [0, 300, 100], [-200, -900, 2000]])
    v = np.array([30.0, 50.0, 70.0])
    u = lgvf_velocity(rel, v, R, H, LAM)
    assert u.shape == (3, 3)
    for k in range(3):
        np.testing.assert_allclose(u[k], lgvf_velocity(rel[k], v[k], R, H, LAM))
    np.testing.assert_allclose(np.hypot(u[:, 0], u[:, 1]), v)


def test_directly_above_target_keeps_heading():
    u = lgvf_velocity(np.array([0.0, 0.0, 800.0]), 50.0, R, H, LAM, heading_rad=np.pi / 2)
    assert np.isfinite(u).all()
    np.testing.assert_allclose(u[:2], [0.0, 50.0], atol=1e-9)
    assert u[2] < 0  # still descends toward H
    u0 = lgvf_velocity(np.zeros(3), 50.0, R, H, LAM)
    assert np.isfinite(u0).all() and np.hypot(u0[0], u0[1]) == pytest.approx(50.0)


@settings(max_examples=100, deadline=None)
@given(coord, coord, height, speed, st.floats(0, 29.9), st.floats(-np.pi, np.pi))
def test_alpha_restores_the_commanded_speed(x, y, h, v, vt, ang):
    ut = np.array([vt * np.cos(ang), vt * np.sin(ang), 3.0])
    u = lgvf_velocity(np.array([x, y, h]), v, R, H, LAM)
    out, alpha, ok = moving_target_correction(u, ut, v)
    assert ok and alpha > 0
    assert np.hypot(out[0], out[1]) == pytest.approx(v, rel=1e-9)
    assert out[2] == u[2]  # vertical part untouched, target vz ignored
    # the velocity relative to the target is α u (eq. 9)
    np.testing.assert_allclose(out[:2] - ut[:2], alpha * u[:2], atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(coord, coord, height, st.floats(30, 70), st.floats(1e-3, 200), st.floats(-np.pi, np.pi))
def test_no_root_never_nan_and_chases_the_target(x, y, h, v, extra, ang):
    vt = v + extra
    ut = np.array([vt * np.cos(ang), vt * np.sin(ang), 0.0])
    u = lgvf_velocity(np.array([x, y, h]), v, R, H, LAM)
    out, _, ok = moving_target_correction(u, ut, v)
    assert not ok
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out[:2], v * ut[:2] / vt, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(moving_target_velocity(u, ut, v), out)


def test_static_target_leaves_the_field_unchanged():
    u = lgvf_velocity(np.array([700.0, -50, 900]), 45.0, R, H, LAM)
    np.testing.assert_allclose(moving_target_velocity(u, np.zeros(3), 45.0), u, atol=1e-12)


def test_goal_velocity_points_at_the_goal_and_is_zero_there():
    rel = np.array([[300.0, 400.0, 0.0], [0.0, 0.0, 0.0]])
    g = goal_velocity(rel, 50.0)
    np.testing.assert_allclose(g[0], [-30.0, -40.0, 0.0])
    np.testing.assert_array_equal(g[1], [0.0, 0.0, 0.0])
