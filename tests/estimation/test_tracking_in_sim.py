"""The EKF in the real simulation path: the 6.4 team with a sensed, noisy target."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.scenario import load_scenario
from companion.sim import simulate

SC64 = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / "paper-6.4.toml"
NOISE_M = 20.0


@pytest.mark.slow
def test_team_flies_the_prediction_until_seen_then_the_estimate_beats_the_noise():
    sc = load_scenario(SC64, overrides={
        "target.known": "false", "sensing.noise_m": str(NOISE_M),
        "estimation.process_noise_mps2": "0.2", "rolling.enabled": "false",
        "scenario.duration_s": "250"})
    run = simulate(sc)
    t = np.asarray(run.target.t_s)
    err = np.linalg.norm(np.asarray(run.target.estimate_m) - np.asarray(run.target.true_m),
                         axis=1)
    uav = np.stack([np.asarray(tr.position_m) for tr in run.uavs.values()])  # (U, T, 3)
    d_h = np.min(np.hypot(*(uav[..., :2] - np.asarray(run.target.true_m)[None, :, :2])
                          .transpose(2, 0, 1)), axis=0)
    seen = d_h <= sc.sensing.detect_radius_m
    assert not seen[0] and seen.any()          # 5 km away at the start: briefed prior only
    first = int(np.argmax(seen))
    # before the first observation the estimate is the prior (the start position)
    np.testing.assert_allclose(np.asarray(run.target.estimate_m)[first - 1],
                               np.asarray(run.target.true_m)[0], atol=1e-6)
    # the team closed in on the prediction and keeps the target in view from then on
    settled = slice(first + 60, None)
    assert seen[settled].all()
    rms = math.sqrt(float(np.mean(err[settled] ** 2)))
    assert rms < 0.5 * math.sqrt(3.0) * NOISE_M
    assert t[-1] == pytest.approx(250.0)
    assert np.all(np.isfinite(err))
