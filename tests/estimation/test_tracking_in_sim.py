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


def test_a_target_never_found_is_reported(capsys):
    """Generated world 9: the target starts 5.8 km out, beyond the detection radius, and
    moves on at 17 m/s; the EKF, briefed with its position only, predicts it standing
    still, and the team orbits there without seeing it (docs/estimation.md, known limit).
    The run is feasible, so the metrics and the summary are what tell the user."""
    import sys

    from companion.cli import _print_summary
    from companion.metrics import run_metrics

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from worlds import generated_world

    sc = generated_world(9, rolling=False)[0]
    m = run_metrics(simulate(sc))
    err = m["tracking"]["estimate_error_m"]
    assert err["final"] > sc.sensing.detect_radius_m, err
    _print_summary(m, sc)
    out = capsys.readouterr().out
    assert "beyond the detection radius" in out
    assert "estimation.brief_velocity=true" in out
    found = run_metrics(simulate(load_scenario(SC64, overrides={
        "target.known": "false", "rolling.enabled": "false", "scenario.duration_s": "120"})))
    assert found["tracking"]["estimate_error_m"]["final"] < 1.0, found["tracking"]


def test_a_target_briefed_with_its_velocity_is_found():
    """The same world 9 with `[estimation] brief_velocity = true`: the filter's prior
    carries the target's start velocity, the prediction leads the team to it, and the
    team ends tracking it (docs/estimation.md, "Briefing the velocity")."""
    import sys

    from companion.metrics import run_metrics

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from worlds import generated_world

    sc = generated_world(9, rolling=False, overrides={"estimation.brief_velocity": True})[0]
    assert sc.estimation.brief_velocity
    m = run_metrics(simulate(sc))
    assert m["tracking"]["estimate_error_m"]["final"] < 50.0, m["tracking"]
    assert m["feasible"]
