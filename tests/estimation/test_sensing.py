"""Sensing model and TargetTracker: detection radius, noise, prediction gaps, re-acquisition."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimation import (
    EkfParams,
    EstimationError,
    TargetTracker,
    known_motion_path,
    observe,
)

NOISE_M = 20.0
R_R = 2000.0


def test_detection_uses_horizontal_distance_only():
    rng = np.random.default_rng(0)
    target = np.array([0.0, 0.0, 0.0])
    high_above = np.array([[1500.0, 1000.0, 2900.0]])  # 1803 m horizontally, 3.4 km slant
    assert observe(rng, target, high_above, R_R, 0.0) is not None
    far = np.array([[1500.0, 1500.0, 0.0]])  # 2121 m horizontally
    assert observe(rng, target, far, R_R, 0.0) is None
    edge = np.array([[2000.0, 0.0, 500.0]])
    np.testing.assert_array_equal(observe(rng, target, edge, R_R, 0.0), target)


def test_any_uav_of_the_team_sees_for_all():
    rng = np.random.default_rng(0)
    target = np.array([5000.0, 0.0, 0.0])
    team = np.array([[0.0, 0.0, 1000.0], [0.0, 250.0, 1000.0], [4000.0, 500.0, 800.0]])
    assert observe(rng, target, team, R_R, 0.0) is not None
    assert observe(rng, target, team[:2], R_R, 0.0) is None
    assert observe(rng, target, np.zeros((0, 3)), R_R, 0.0) is None


def test_noise_is_gaussian_with_the_configured_std_and_seeded():
    target = np.array([10.0, -20.0, 5.0])
    team = np.array([[0.0, 0.0, 500.0]])
    rng = np.random.default_rng(42)
    z = np.array([observe(rng, target, team, R_R, NOISE_M) for _ in range(4000)])
    err = z - target
    assert np.all(np.abs(err.mean(axis=0)) < 1.5)  # 4 σ/√n ≈ 1.3 m
    np.testing.assert_allclose(err.std(axis=0), NOISE_M, rtol=0.06)
    rng2 = np.random.default_rng(42)
    z2 = np.array([observe(rng2, target, team, R_R, NOISE_M) for _ in range(4000)])
    np.testing.assert_array_equal(z, z2)


@pytest.mark.parametrize(
    ("true", "uavs", "radius", "noise", "match"),
    [
        ([np.nan, 0, 0], [[0, 0, 0]], R_R, 1.0, "true_pos_m"),
        ([0, 0, 0], [[0, np.inf, 0]], R_R, 1.0, "uav_positions_m"),
        ([0, 0, 0], [0, 0, 0], R_R, 1.0, r"\(N, 3\)"),
        ([0, 0, 0], [[0, 0, 0]], -1.0, 1.0, "detect_radius_m"),
        ([0, 0, 0], [[0, 0, 0]], R_R, math.nan, "noise_m"),
    ],
)
def test_bad_sensing_input_is_refused(true, uavs, radius, noise, match):
    with pytest.raises(EstimationError, match=match):
        observe(np.random.default_rng(0), true, uavs, radius, noise)


def turning_target(t: float) -> np.ndarray:
    """East at 20 m/s for 150 s, then a 90° left turn (north at 20 m/s)."""
    if t <= 150.0:
        return np.array([20.0 * t, 0.0, 0.0])
    return np.array([3000.0, 20.0 * (t - 150.0), 0.0])


def chaser(t: float) -> np.ndarray:
    """A UAV that follows the target for 100 s, hovers far away until 250 s, returns."""
    if t <= 100.0 or t >= 250.0:
        return turning_target(t) + np.array([-300.0, 200.0, 500.0])
    return np.array([-5000.0, -5000.0, 500.0])


def run_tracker(seed: int, n: int = 360):
    params = EkfParams(model="cv", process_noise_mps2=0.2, noise_m=NOISE_M)
    tracker = TargetTracker(params)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        t = float(k)
        est = tracker.sense_and_step(rng, t, turning_target(t), chaser(t)[None, :], R_R)
        out.append(est)
    return out


def test_prediction_continues_while_unseen_and_target_is_reacquired():
    est = run_tracker(seed=7)
    err = np.array([np.linalg.norm(e.position_m - turning_target(e.t_s)) for e in est])
    bound = 0.5 * math.sqrt(3.0) * NOISE_M
    # converged while seen
    assert np.sqrt(np.mean(err[50:100] ** 2)) < bound
    # unseen from 101 s to 249 s: never "observed", age grows, the estimate keeps moving
    gap = est[101:250]
    assert not any(e.observed for e in gap)
    np.testing.assert_allclose([e.time_since_observation_s for e in gap],
                               np.arange(1.0, 150.0))
    moved = gap[-1].position_m - gap[0].position_m
    assert np.linalg.norm(moved) > 0.8 * 20.0 * 148  # still flying the prediction east
    # straight part of the gap: the prediction stays good while the target does not turn
    assert err[150] < 150.0
    # after the unseen turn the prediction is far off ...
    assert err[249] > 1000.0
    # ... and the first observations after re-entry bring it back below the noise
    assert est[250].observed and est[250].time_since_observation_s == 0.0
    assert np.sqrt(np.mean(err[300:360] ** 2)) < bound
    vel = np.array([e.velocity_mps for e in est[300:360]])
    assert np.max(np.linalg.norm(vel - [0.0, 20.0, 0.0], axis=1)) < 3.0


def test_tracker_is_deterministic_with_a_seed():
    a, b = run_tracker(seed=3, n=120), run_tracker(seed=3, n=120)
    for ea, eb in zip(a, b, strict=True):
        np.testing.assert_array_equal(ea.position_m, eb.position_m)
        np.testing.assert_array_equal(ea.velocity_mps, eb.velocity_mps)
    c = run_tracker(seed=4, n=120)
    assert not np.array_equal(a[-1].position_m, c[-1].position_m)


def test_without_prior_there_is_no_estimate_until_first_seen():
    tracker = TargetTracker(EkfParams(noise_m=0.0))
    assert tracker.step(0.0, None) is None
    assert tracker.step(1.0, None) is None
    est = tracker.step(2.0, [1.0, 2.0, 3.0])
    assert est is not None and est.observed and est.time_since_observation_s == 0.0


def test_prior_gives_an_estimate_before_first_observation():
    tracker = TargetTracker(EkfParams(), prior_position_m=[5000.0, 0.0, 0.0],
                            prior_velocity_mps=[0.0, 20.0, 0.0])
    est = tracker.step(0.0, None)
    assert est is not None and not est.observed
    assert est.time_since_observation_s == math.inf
    est = tracker.step(10.0, None)
    np.testing.assert_allclose(est.position_m, [5000.0, 200.0, 0.0])
    path = tracker.predict_path(3, 1.0)
    np.testing.assert_allclose(path[:, 1], [220.0, 240.0, 260.0])


def test_time_going_back_is_refused():
    tracker = TargetTracker(EkfParams())
    tracker.step(5.0, [0.0, 0.0, 0.0])
    with pytest.raises(EstimationError, match="time went back"):
        tracker.step(4.0, None)


class _Circle:
    """Stand-in for scenario Motion (position_m / velocity_mps vectorised over t)."""

    def position_m(self, t):
        t = np.asarray(t, dtype=float)
        return np.stack([2100 + 15 * t, 2300 - 15 * t + 200 * np.sin(0.1 * t), 0 * t], -1)

    def velocity_mps(self, t):
        t = np.asarray(t, dtype=float)
        return np.stack([15 + 0 * t, -15 + 20 * np.cos(0.1 * t), 0 * t], -1)


def test_known_motion_path_samples_the_motion_ahead():
    path = known_motion_path(_Circle(), 10.0, 4, 1.0)
    assert path.shape == (4, 6)
    t = np.array([11.0, 12.0, 13.0, 14.0])
    np.testing.assert_allclose(path[:, :3], _Circle().position_m(t))
    np.testing.assert_allclose(path[:, 3:], _Circle().velocity_mps(t))
    assert known_motion_path(_Circle(), 0.0, 0, 1.0).shape == (0, 6)


def test_unknown_threat_motion_is_tracked_by_the_same_filter():
    """The 6.4 cylinder threat (known_motion = false): velocity estimated from positions."""
    motion = _Circle()
    tracker = TargetTracker(EkfParams(model="cv", process_noise_mps2=2.0, noise_m=5.0))
    rng = np.random.default_rng(1)
    team = np.array([[2000.0, 2000.0, 1000.0]])
    errs = []
    for k in range(120):
        t = float(k)
        est = tracker.sense_and_step(rng, t, motion.position_m(t), team, 1e5)
        if k >= 40:
            errs.append(np.linalg.norm(est.velocity_mps - motion.velocity_mps(t)))
    assert np.sqrt(np.mean(np.square(errs))) < 4.0  # the threat's speed is up to 35 m/s
