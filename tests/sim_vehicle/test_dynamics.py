"""Unit tests of sim_vehicle.dynamics: limits of eq. (3), lags, ground contact, wind."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from sim_vehicle.config import Limits
from sim_vehicle.dynamics import (
    MULTIROTOR,
    Command,
    DynamicsParams,
    VehicleState,
    WindModel,
    step,
    wrap_pi,
)

DT = 0.02
FW = Limits().dynamics("fixed-wing")
MC = Limits().dynamics(MULTIROTOR)


def fly(state, command, seconds, params):
    states = [state]
    for _ in range(int(round(seconds / DT))):
        states.append(step(states[-1], command, DT, params))
    return states


def cruise(v=50.0, psi=0.0, z=1000.0):
    return VehicleState(0.0, 0.0, z, v, psi, 0.0, 0.0, on_ground=False)


def test_reversal_takes_at_least_pi_over_omega_and_never_turns_faster():
    states = fly(cruise(), Command(-50.0, 0.0, 0.0), 20.0, FW)
    psi = np.array([s.psi_rad for s in states])
    rates = np.abs([wrap_pi(b - a) for a, b in zip(psi[:-1], psi[1:], strict=True)]) / DT
    assert rates.max() <= FW.omega_max_rad_s * (1 + 1e-9)
    reversed_at = next(i for i, p in enumerate(psi) if abs(wrap_pi(p - math.pi)) < 1e-3) * DT
    assert reversed_at >= math.pi / FW.omega_max_rad_s
    assert reversed_at < math.pi / FW.omega_max_rad_s + 3.0  # and it does get there


@pytest.mark.parametrize(("commanded", "expected"), [(10.0, 30.0), (0.0, 30.0), (100.0, 70.0),
                                                    (45.0, 45.0)])
def test_fixed_wing_speed_is_held_within_limits(commanded, expected):
    end = fly(cruise(), Command(commanded, 0.0, 0.0), 30.0, FW)[-1]
    assert_allclose(end.v_mps, expected, atol=0.05)


def test_climb_steeper_than_gamma_max_yields_gamma_max():
    states = fly(cruise(), Command(50.0, 0.0, 60.0), 10.0, FW)
    gammas = [s.gamma_rad for s in states]
    assert max(gammas) <= FW.gamma_max_rad + 1e-12
    assert_allclose(gammas[-1], FW.gamma_max_rad, atol=1e-3)
    climb = (states[-1].z_m - states[-51].z_m) / (50 * DT)
    assert_allclose(climb, 50.0 * math.tan(FW.gamma_max_rad), rtol=0.01)


def test_dive_limited_by_gamma_min():
    end = fly(cruise(), Command(50.0, 0.0, -200.0), 10.0, FW)[-1]
    assert_allclose(end.gamma_rad, FW.gamma_min_rad, atol=1e-3)


def test_acceleration_limit():
    states = fly(cruise(v=30.0), Command(70.0, 0.0, 0.0), 5.0, FW)
    dv = np.diff([s.v_mps for s in states]) / DT
    assert dv.max() <= FW.accel_max_mps2 + 1e-9


def test_multirotor_brakes_to_hover_and_follows_velocity():
    s = VehicleState(0, 0, 10, 5.0, 0.0, 0.0, 0.0, on_ground=False)
    assert fly(s, Command(0, 0, 0), 10.0, MC)[-1].v_mps < 0.01
    end = fly(s, Command(0.0, -3.0, 1.0), 10.0, MC)[-1]
    assert_allclose(end.velocity_enu_mps, (0.0, -3.0, 1.0), atol=0.02)


def test_multirotor_speed_capped_at_v_max():
    s = VehicleState(0, 0, 10, 0.0, 0.0, 0.0, 0.0, on_ground=False)
    end = fly(s, Command(100.0, 100.0, 0.0), 30.0, MC)[-1]
    assert_allclose(end.v_mps, MC.v_max_mps, atol=1e-6)


def test_fixed_wing_hitting_the_ground_crashes():
    states = fly(cruise(z=30.0), Command(50.0, 0.0, -30.0), 10.0, FW)
    assert states[-1].crashed and states[-1].z_m == 0.0
    assert step(states[-1], Command(50, 0, 50), DT, FW) == states[-1]  # a crash is final


def test_multirotor_gentle_touchdown_lands():
    s = VehicleState(0, 0, 3.0, 0.0, 0.0, 0.0, 0.0, on_ground=False)
    end = fly(s, Command(0, 0, -1.0), 6.0, MC)[-1]
    assert end.on_ground and not end.crashed and end.z_m == 0.0


def test_multirotor_takes_off_vertically():
    s = VehicleState(0, 0, 0.0)
    end = fly(s, Command(0, 0, 2.0), 3.0, MC)[-1]
    assert not end.on_ground and end.z_m > 3.0 and abs(end.x_m) < 1e-9


def test_fixed_wing_takeoff_rolls_to_v_min_before_climbing():
    states = fly(VehicleState(0, 0, 0.0), Command(50.0, 0.0, 30.0), 30.0, FW)
    liftoff = next(s for s in states if not s.on_ground)
    assert liftoff.v_mps >= FW.v_min_mps - 1e-9
    assert states[-1].z_m > 50.0 and states[-1].gamma_rad <= FW.gamma_max_rad + 1e-12


def test_unpowered_airborne_vehicle_falls_and_crashes():
    s = VehicleState(0, 0, 50.0, 0.0, 0.0, 0.0, 0.0, on_ground=False)
    end = fly(s, Command(motors_on=False), 10.0, MC)[-1]
    assert end.crashed


def test_wind_is_seeded_and_drifts_the_ground_track():
    a = WindModel((3.0, -1.0), 1.0, rng=np.random.default_rng(5))
    b = WindModel((3.0, -1.0), 1.0, rng=np.random.default_rng(5))
    sa = [a.sample(DT) for _ in range(100)]
    assert sa == [b.sample(DT) for _ in range(100)]
    calm = WindModel((3.0, -1.0))
    s = VehicleState(0, 0, 10, 0.0, 0.0, 0.0, 0.0, on_ground=False)
    for _ in range(100):
        w = calm.sample(DT)
        s = step(s, Command(0, 0, 0, wind_x_mps=w[0], wind_y_mps=w[1]), DT, MC)
    assert_allclose((s.x_m, s.y_m), (6.0, -2.0), atol=1e-9)


def test_invalid_params_are_rejected():
    with pytest.raises(ValueError, match="airframe"):
        DynamicsParams(airframe="blimp")
    with pytest.raises(ValueError, match="v_min"):
        DynamicsParams(v_min_mps=80.0, v_max_mps=70.0)


finite = st.floats(-500, 500, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=40),
       st.sampled_from(["fixed-wing", MULTIROTOR]))
def test_invariants_under_random_commands(commands, airframe):
    p = FW if airframe == "fixed-wing" else MC
    s = VehicleState(0, 0, 2000.0, 50.0 if p is FW else 0.0, 0.0, 0.0, 0.0, on_ground=False)
    for c in commands:
        for _ in range(10):
            s = step(s, Command(*c), DT, p)
            assert all(math.isfinite(v) for v in (s.x_m, s.y_m, s.z_m, s.v_mps, s.psi_rad))
            assert p.v_min_mps - 1e-9 <= s.v_mps <= p.v_max_mps + 1e-9
            if p is FW:
                assert p.gamma_min_rad - 1e-12 <= s.gamma_rad <= p.gamma_max_rad + 1e-12
            else:
                assert -p.vz_down_max_mps - 1e-9 <= s.vz_mps <= p.vz_up_max_mps + 1e-9
