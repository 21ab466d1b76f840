"""TargetEKF: convergence below the observation noise, CT model and Jacobian, guards."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.estimation import EkfParams, EstimationError, TargetEKF
from companion.estimation.ekf import ct_jacobian, ct_transition

NOISE_M = 20.0
# 3-D RMS of the raw observation error is √3·noise; "well below the noise" = half of it.
BOUND_3D_M = 0.5 * math.sqrt(3.0) * NOISE_M


def circle_64(t: float) -> tuple[np.ndarray, np.ndarray]:
    """The target of section 6.4: x = 5000 cos 0.004t, y = 5000 sin 0.004t."""
    w = 0.004
    pos = np.array([5000 * math.cos(w * t), 5000 * math.sin(w * t), 0.0])
    vel = np.array([-5000 * w * math.sin(w * t), 5000 * w * math.cos(w * t), 0.0])
    return pos, vel


def line(t: float) -> tuple[np.ndarray, np.ndarray]:
    vel = np.array([14.0, -9.0, 0.5])
    return np.array([1000.0, 200.0, 10.0]) + vel * t, vel


def run_filter(params: EkfParams, truth, seed: int, n: int = 400, settle: int = 100):
    rng = np.random.default_rng(seed)
    ekf = TargetEKF(params)
    pos_err, vel_err = [], []
    for k in range(n):
        t = float(k)
        if k:
            ekf.predict(1.0)
        p, v = truth(t)
        ekf.update(p + rng.normal(0.0, params.noise_m, 3))
        if k >= settle:
            pos_err.append(np.linalg.norm(ekf.state[:3] - p))
            vel_err.append(np.linalg.norm(ekf.state[3:] - v))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    return rms(pos_err), rms(vel_err), ekf


@pytest.mark.parametrize(
    ("model", "q", "truth"),
    [("cv", 0.2, circle_64), ("ct", 0.1, circle_64), ("cv", 0.2, line), ("ct", 0.2, line)],
)
def test_position_error_well_below_noise(model, q, truth):
    params = EkfParams(model=model, process_noise_mps2=q, noise_m=NOISE_M)
    pos_rms, vel_rms, _ = run_filter(params, truth, seed=3)
    assert pos_rms < BOUND_3D_M
    assert vel_rms < 2.0  # m/s, against a 20 m/s target


def test_ct_learns_the_turn_rate_of_the_circle():
    params = EkfParams(model="ct", process_noise_mps2=0.1, noise_m=NOISE_M)
    _, vel_rms, ekf = run_filter(params, circle_64, seed=5)
    assert ekf.turn_rate_rps == pytest.approx(0.004, abs=0.001)
    assert vel_rms < 1.0


def test_ct_prediction_follows_the_circle_cv_goes_straight():
    """A converged CT filter predicts the circle 60 s ahead far better than CV does."""
    errs = {}
    for model in ("cv", "ct"):
        params = EkfParams(model=model, process_noise_mps2=0.1, noise_m=5.0)
        _, _, ekf = run_filter(params, circle_64, seed=2, n=300)
        path = ekf.predict_path(60, 1.0)
        truth = np.array([circle_64(299.0 + k)[0] for k in range(1, 61)])
        errs[model] = float(np.linalg.norm(path[-1, :3] - truth[-1]))
    assert errs["ct"] < 0.3 * errs["cv"]
    assert errs["ct"] < 60.0


@pytest.mark.parametrize("w", [0.0, 1e-9, 1e-4, 0.004, 0.3, -0.7])
@pytest.mark.parametrize("dt", [0.1, 1.0, 5.0])
def test_ct_jacobian_matches_finite_differences(w, dt):
    x = np.array([100.0, -50.0, 30.0, 12.0, -7.0, 1.5, w])
    jac = ct_jacobian(x, dt)
    num = np.empty((7, 7))
    h = 1e-6
    for j in range(7):
        e = np.zeros(7)
        e[j] = h
        num[:, j] = (ct_transition(x + e, dt) - ct_transition(x - e, dt)) / (2 * h)
    np.testing.assert_allclose(jac, num, rtol=1e-5, atol=1e-5)


def test_ct_with_zero_turn_is_constant_velocity():
    x = np.array([1.0, 2.0, 3.0, 4.0, -5.0, 6.0, 0.0])
    nxt = ct_transition(x, 2.0)
    np.testing.assert_allclose(nxt[:3], x[:3] + 2.0 * x[3:6])
    np.testing.assert_allclose(nxt[3:6], x[3:6])


@pytest.mark.parametrize("model", ["cv", "ct"])
def test_predict_path_does_not_mutate_and_matches_predict(model):
    params = EkfParams(model=model, noise_m=10.0)
    _, _, ekf = run_filter(params, circle_64, seed=1, n=50, settle=0)
    before_x, before_p = ekf.state, ekf.covariance
    path = ekf.predict_path(7, 0.5)
    assert path.shape == (7, 6)
    np.testing.assert_array_equal(ekf.state, before_x)
    np.testing.assert_array_equal(ekf.covariance, before_p)
    for k in range(7):
        ekf.predict(0.5)
        np.testing.assert_allclose(path[k], ekf.state, rtol=1e-9, atol=1e-6)
    assert ekf.predict_path(0, 1.0).shape == (0, 6)


@pytest.mark.parametrize("model", ["cv", "ct"])
def test_same_seed_same_estimates(model):
    params = EkfParams(model=model, noise_m=NOISE_M)
    a = run_filter(params, circle_64, seed=11, n=80, settle=0)[2]
    b = run_filter(params, circle_64, seed=11, n=80, settle=0)[2]
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_array_equal(a.covariance, b.covariance)


def test_first_observation_initialises_with_configured_uncertainty():
    params = EkfParams(init_pos_std_m=40.0, init_vel_std_mps=15.0)
    ekf = TargetEKF(params)
    assert not ekf.initialized
    ekf.predict(1.0)  # nothing to propagate yet: a no-op
    with pytest.raises(EstimationError, match="no observation"):
        _ = ekf.state
    ekf.update([1.0, 2.0, 3.0])
    np.testing.assert_array_equal(ekf.state, [1.0, 2.0, 3.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(np.diag(ekf.covariance), [1600] * 3 + [225] * 3)


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0], "abc"])
def test_non_finite_or_malformed_observation_is_refused(bad):
    ekf = TargetEKF(EkfParams())
    ekf.update([0.0, 0.0, 0.0])
    with pytest.raises((EstimationError, ValueError)):
        ekf.update(bad)
    np.testing.assert_array_equal(ekf.state, np.zeros(6))  # untouched


@pytest.mark.parametrize("dt", [math.nan, math.inf, -1.0])
def test_bad_dt_is_refused(dt):
    ekf = TargetEKF(EkfParams())
    ekf.update([0.0, 0.0, 0.0])
    with pytest.raises(EstimationError, match="dt_s"):
        ekf.predict(dt)


@pytest.mark.parametrize(
    "kwargs",
    [{"model": "ca"}, {"noise_m": -1.0}, {"process_noise_mps2": math.nan},
     {"init_pos_std_m": 0.0}, {"init_vel_std_mps": math.inf}],
)
def test_bad_params_are_refused(kwargs):
    with pytest.raises(EstimationError):
        EkfParams(**kwargs)


def test_noise_free_sensor_keeps_the_filter_finite():
    ekf = TargetEKF(EkfParams(noise_m=0.0, process_noise_mps2=0.0))
    for k in range(200):
        ekf.predict(1.0)
        ekf.update(line(float(k))[0])
    assert np.all(np.isfinite(ekf.covariance))
    np.testing.assert_allclose(ekf.state[3:], line(0.0)[1], atol=1e-3)


coord = st.floats(-1e5, 1e5, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    model=st.sampled_from(["cv", "ct"]),
    obs=st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=30),
    dts=st.lists(st.floats(0.0, 10.0), min_size=30, max_size=30),
    noise=st.floats(0.0, 500.0),
)
def test_any_bounded_observations_keep_state_finite_and_covariance_psd(model, obs, dts, noise):
    ekf = TargetEKF(EkfParams(model=model, noise_m=noise))
    for z, dt in zip(obs, dts, strict=False):
        ekf.predict(dt)
        ekf.update(z)
    p = ekf.covariance
    assert np.all(np.isfinite(ekf.state)) and np.all(np.isfinite(p))
    np.testing.assert_allclose(p, p.T, rtol=1e-6, atol=1e-6)
    assert np.min(np.linalg.eigvalsh(0.5 * (p + p.T))) > -1e-6 * max(1.0, np.max(np.abs(p)))
    assert np.all(np.isfinite(ekf.predict_path(5, 1.0)))
