"""eq. (3) on live telemetry: rounding to MAVLink's integers is not a breach; a real
breach still is."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.metrics import MAVLINK_TELEMETRY, UavTrack, uav_metrics
from companion.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


def _turning_track(rate_dps: float, rng: np.random.Generator) -> UavTrack:
    """A 50 m/s level circle at `rate_dps`, sampled at 10 Hz like GLOBAL_POSITION_INT:
    velocity rounded to cm/s, stamps to whole ms, with delivery jitter already removed."""
    t = np.round(np.arange(0.0, 60.0, 0.1) + rng.uniform(-4e-4, 4e-4, 600), 3)
    psi = np.radians(rate_dps) * t
    v = np.round(np.stack([50 * np.cos(psi), 50 * np.sin(psi), np.zeros_like(t)], 1), 2)
    r = 50 / np.radians(rate_dps)
    p = np.stack([r * np.sin(psi), r - r * np.cos(psi), np.full_like(t, 1000.0)], 1)
    return UavTrack(t_s=t, position_m=p, velocity_mps=v, planning_ms=np.full_like(t, np.nan))


def _turn_breaches(m: dict) -> int:
    return sum(1 for v in m["violations"] if v["what"] == "|turn_rate| > omega_max")


def test_rounded_telemetry_on_the_limit_is_not_a_breach() -> None:
    sc = load_scenario(ROOT / "configs" / "scenarios" / "paper-6.1.toml")
    track = _turning_track(sc.limits.omega_max_dps, np.random.default_rng(5))
    assert _turn_breaches(uav_metrics(sc, track, {})) > 0  # raw: rounding looks like breaches
    assert _turn_breaches(uav_metrics(sc, track, {}, MAVLINK_TELEMETRY)) == 0


def test_a_real_breach_is_still_reported_with_quantisation() -> None:
    sc = load_scenario(ROOT / "configs" / "scenarios" / "paper-6.1.toml")
    track = _turning_track(1.05 * sc.limits.omega_max_dps, np.random.default_rng(5))
    m = uav_metrics(sc, track, {}, MAVLINK_TELEMETRY)
    assert _turn_breaches(m) > 0 and not m["feasible"]
