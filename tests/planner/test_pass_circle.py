"""The pass rule of the virtual spheres (cooperation.pass_sides, docs/planner.md "Back on
the circle at every team size"): with the scenario's settings a follower passes an
earlier UAV's virtual sphere over or under it, so overtaking on the standoff circle does
not push it off the circle."""

from __future__ import annotations

import numpy as np
import pytest

from companion.planner.cooperation import PASS_THETA_RAD, pass_sides
from companion.planner.params import PlannerParams
from companion.planner.planner import AvoidanceSettings, Planner, TeamSnapshot

PP3 = PlannerParams(n_uavs=3)
R_M, H_M = PP3.standoff_radius_m, PP3.height_m


def test_pass_sides_over_at_or_above_under_below():
    z = np.array([1000.0, 900.0, 1000.0, 1200.0])
    s = pass_sides(z)
    assert s.shape == (4, 3)
    # row i, column j: +1 where z_i >= z_j (equal heights: over)
    assert s.tolist() == [[1, 1, 1], [-1, 1, -1], [1, 1, 1], [1, 1, 1]]
    assert pass_sides(np.array([5.0])).shape == (1, 0)
    with pytest.raises(ValueError, match="pass_sides"):
        pass_sides(np.zeros((2, 3)))


def _fly(settings_fn, duration_s: float = 800.0, dt_s: float = 0.5):
    """Three UAVs on the standoff circle about a static target, dt_s Euler steps through
    Planner.step: uav2 starts 0.25 rad behind the leader and 60 m below it (inside the
    leader's 120 m sphere once level), so eq. (14) makes it overtake the leader; uav3 at
    its slot. Returns (radius (S, 3), min uav1–uav2 distance, final phase errors,
    z2 − z1 at that closest approach)."""
    planner = Planner(PP3)
    phi = np.array([0.0, -0.25, -2.0 * np.pi / 3.0])
    z = np.array([H_M + 300.0, H_M + 240.0, H_M + 300.0])
    pos = np.stack([R_M * np.cos(phi), R_M * np.sin(phi), z], axis=1)
    vel = np.stack([-PP3.v0_mps * np.sin(phi), PP3.v0_mps * np.cos(phi), np.zeros(3)], axis=1)
    radius, d12, dz = [], [], []
    for k in range(int(duration_s / dt_s)):
        snap = TeamSnapshot(k * dt_s, pos, vel, np.zeros(3), np.zeros(3), ())
        step = planner.step(snap, dt_s, settings_fn(snap))
        vel = step.velocity_mps
        pos = pos + vel * dt_s
        radius.append(np.hypot(pos[:, 0], pos[:, 1]))
        d12.append(np.linalg.norm(pos[0] - pos[1]))
        dz.append(pos[1, 2] - pos[0, 2])
    err = step.info["phase_errors_rad"]
    return np.array(radius), min(d12), err, dz[int(np.argmin(d12))]


def _theta_zero(snap):
    """The scenario's θ = 0 for the virtual spheres too (the rule before this one)."""
    n = snap.n_uavs
    return AvoidanceSettings(np.empty((n, 0)), np.empty((n, 0)), np.empty((n, 0)),
                             virtual=np.stack([np.full((n, n - 1), PP3.rho),
                                               np.full((n, n - 1), PP3.sigma),
                                               np.zeros((n, n - 1))]))


def _pass_rule_as_settings(snap):
    """The pass rule written out as AvoidanceSettings.virtual (θ = ±π/2 by height)."""
    n = snap.n_uavs
    theta = PASS_THETA_RAD * pass_sides(snap.positions_m[:, 2])
    return AvoidanceSettings(np.empty((n, 0)), np.empty((n, 0)), np.empty((n, 0)),
                             virtual=np.stack([np.full((n, n - 1), PP3.rho),
                                               np.full((n, n - 1), PP3.sigma), theta]))


def test_an_overtaking_follower_passes_under_the_leader_and_stays_on_the_circle():
    radius, d_min, err, dz_pass = _fly(lambda snap: None)
    # the pass happens (the phase errors settle) at a safe distance, under the leader ...
    assert np.abs(err).max() < np.radians(10.0), np.degrees(err)
    assert d_min >= PP3.d_safe_m
    assert dz_pass < 0.0
    # ... and nobody leaves the circle by more than 10 % of R on the way
    worst_new = float(np.abs(radius - R_M).max())
    assert worst_new <= 0.1 * R_M, worst_new
    # with θ = 0 the leader's sphere pushes the follower sideways, i.e. radially: further off
    radius_old, d_old, _, _ = _fly(_theta_zero)
    assert d_old >= PP3.d_safe_m
    assert float(np.abs(radius_old - R_M).max()) > worst_new


def test_the_scenario_settings_equal_the_pass_rule_written_as_settings():
    """Planner.step with settings None flies exactly θ = ±π/2 by height for the virtual
    spheres (what a rollout given AvoidanceSettings.virtual would fly)."""
    planner = Planner(PP3)
    rng = np.random.default_rng(7)
    for _ in range(20):
        pos = rng.uniform([-300, -300, 700], [300, 300, 900], (3, 3))
        vel = rng.uniform(-40, 40, (3, 3))
        snap = TeamSnapshot(0.0, pos, vel, np.array([600.0, 0.0, 0.0]), np.zeros(3), ())
        a = planner.step(snap, 0.5, None)
        b = planner.step(snap, 0.5, _pass_rule_as_settings(snap))
        np.testing.assert_array_equal(a.desired_mps, b.desired_mps)
        np.testing.assert_array_equal(a.velocity_mps, b.velocity_mps)
