"""Phase coordination (eqs. 12–15): errors, speeds, closed-loop convergence to 2π/N."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.planner.phase import phase_angles, phase_errors, phase_speeds

R, V0 = 500.0, 50.0


def test_errors_are_wrapped_differences_minus_spacing():
    phi = np.array([0.0, 2 * np.pi / 3 + 0.1, 4 * np.pi / 3 - 0.2])
    np.testing.assert_allclose(phase_errors(phi), [0.1, -0.3], atol=1e-12)
    # raw phases from atan2 jump at ±π: the wrapped error does not
    phi = np.array([3.0, 3.0 + np.pi + 0.2 - 2 * np.pi])  # N = 2: φ_D = π
    np.testing.assert_allclose(phase_errors(phi), [0.2], atol=1e-12)


def test_phase_angles_from_relative_positions():
    rel = np.array([[1.0, 0, 5], [0, 2, 5], [-3, 0, 5]])
    np.testing.assert_allclose(phase_angles(rel), [0, np.pi / 2, np.pi])


def test_single_uav_flies_v0():
    np.testing.assert_allclose(phase_speeds([1.0], [], V0, R, 30, 70), [V0])


def test_leader_flies_v0_and_follower_behind_speeds_up():
    v = phase_speeds([0.0, 1.0], [0.005], V0, R, 30, 70)  # spacing 1 rad < π
    assert v[0] == V0 and v[1] > V0
    v = phase_speeds([0.0, 3.5], [0.005], V0, R, 30, 70)  # spacing 3.5 rad > π
    assert v[1] < V0


def test_paper_gains_span_matches_the_notes():
    # NOTES: with k = (0.005, 0.008) UAV3 spans 29.6–70.4 m/s (before clipping)
    e = np.linspace(-np.pi, np.pi - 1e-9, 401)
    lo, hi = np.inf, -np.inf
    for e1 in e[::20]:
        phi = np.stack([np.zeros_like(e), 2 * np.pi / 3 + e1 + 0 * e,
                        4 * np.pi / 3 + e1 + e], axis=-1)
        v3 = phase_speeds(phi, [0.005, 0.008], V0, R, 0.0, 1e3)[..., 2]
        lo, hi = min(lo, v3.min()), max(hi, v3.max())
    assert lo == pytest.approx(29.6, abs=0.1) and hi == pytest.approx(70.4, abs=0.1)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-np.pi, np.pi), min_size=1, max_size=6))
def test_speeds_always_within_limits_and_finite(phis):
    n = len(phis)
    v = phase_speeds(np.array(phis), [0.05] * (n - 1), V0, R, 30.0, 70.0)
    assert v.shape == (n,)
    assert np.isfinite(v).all() and (v >= 30.0).all() and (v <= 70.0).all()


def test_gain_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="gains"):
        phase_speeds([0.0, 1.0, 2.0], [0.005], V0, R, 30, 70)


@pytest.mark.parametrize(("n", "gain"), [(2, 0.008), (3, 0.006), (5, 0.004)])
def test_closed_loop_reaches_uniform_spacing(n, gain):
    """Ideal UAVs on the circle around a static target: φ̇_i = v_i / R."""
    rng = np.random.default_rng(n)
    phi = rng.uniform(-np.pi, np.pi, n)
    gains = np.full(n - 1, gain)
    dt = 0.5
    v_p = [0.5 * np.sum(phase_errors(phi) ** 2)]
    for _ in range(12000):  # 6000 s of flight
        phi = phi + phase_speeds(phi, gains, V0, R, 30.0, 70.0) / R * dt
        v_p.append(0.5 * np.sum(phase_errors(phi) ** 2))
    np.testing.assert_allclose(phase_errors(phi), 0.0, atol=np.radians(1.0))
    # spacing between consecutive UAVs is 2π/N
    gaps = np.mod(np.diff(phi), 2 * np.pi)
    np.testing.assert_allclose(gaps, 2 * np.pi / n, atol=np.radians(1.0))
    # V_p decreases (eq. 13) once the errors are away from the ±π wrap
    tail = np.array(v_p[len(v_p) // 4:])
    assert (np.diff(tail) <= 1e-12).all()
