"""A live run that planned slower than its plan rate says so (status.plan_rate_warning):
the machine did not keep up at its speed factor, and the escape guard models each
command flown one configured tick."""

from __future__ import annotations

from types import SimpleNamespace

from companion.runtime.status import PLAN_RATE_WARN_FRACTION, plan_rate_warning, run_counters

CFG = SimpleNamespace(plan_rate_hz=10.0, speed_factor=10.0)


def test_a_run_at_its_plan_rate_is_not_warned_of() -> None:
    assert plan_rate_warning({"plan_rate_hz": 9.9}, CFG) is None
    assert plan_rate_warning({"plan_rate_hz": 10.0 * PLAN_RATE_WARN_FRACTION}, CFG) is None
    assert plan_rate_warning({}, CFG) is None            # no plan, or one: no rate


def test_a_run_below_its_plan_rate_names_the_rate_the_setting_and_the_cure() -> None:
    msg = plan_rate_warning({"plan_rate_hz": 6.6}, CFG)
    assert msg is not None
    assert "6.6 Hz" in msg and "companion.plan_rate_hz 10 Hz" in msg
    assert "speed factor 10" in msg and "--speed-factor" in msg


def test_the_rate_is_counted_over_the_ticks_flown() -> None:
    rt = SimpleNamespace(tick_count=661, tick_span=(0.1, 100.1), events=[], links={},
                         buses={}, planning_ms=[], loop_lag_ms=[], latency_ms={},
                         telemetry_delay_s={}, rolling=None)
    counters = run_counters(rt)
    assert counters["plan_rate_hz"] == 6.6
    assert plan_rate_warning(counters, CFG) is not None
