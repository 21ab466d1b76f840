"""Setpoint streamer core in lockstep (no sleeps): rate, freshness, hold, resume."""

import math

import numpy as np
import pytest

from companion.mavlink.frames import VecEnu
from companion.mavlink.streamer import EnterHold, Plan, Send, StreamerCore

V = VecEnu(5.0, 1.0, 0.0)
W = VecEnu(-2.0, 3.0, 0.5)


def run(core, t0, t1):
    """Tick the core at each of its deadlines in [t0, t1], as the adapter does."""
    out = []
    now = t0
    for _ in range(100_000):
        nd = core.next_deadline()
        if nd > t1:
            break
        now = max(now, nd)
        out += [(now, a) for a in core.on_tick(now)]
    return out


def sends(events):
    return [(t, a) for t, a in events if isinstance(a, Send)]


def test_idle_core_has_nothing_to_do():
    core = StreamerCore()
    assert core.next_deadline() == math.inf
    assert core.on_tick(0.0) == []


def test_a_slow_planner_is_still_streamed_at_10_hz_and_never_past_its_deadline():
    core = StreamerCore(rate_hz=10.0)
    core.submit(Plan(V, 0.0, 1.5), 0.0)  # a 1 Hz planner output valid for 1.5 s
    events = run(core, 0.0, 1.45)
    s = sends(events)
    times = [t for t, _ in s]
    assert len(s) >= 14
    assert max(b - a for a, b in zip(times, times[1:], strict=False)) <= 0.1 + 1e-9
    assert all(a.velocity_enu_mps == V and t < 1.5 for t, a in s)


def test_a_fresh_plan_goes_out_at_once_and_replaces_the_old_one():
    core = StreamerCore()
    core.submit(Plan(V, 0.0, 1.0), 0.0)
    assert isinstance(core.on_tick(0.0)[0], Send)
    assert core.on_tick(0.05) == []  # next send is due at 0.1
    core.submit(Plan(W, 0.05, 1.05), 0.05)
    assert core.next_deadline() == 0.05
    (a,) = core.on_tick(0.05)
    assert a.velocity_enu_mps == W


def test_an_older_plan_does_not_overtake_a_newer_one():
    core = StreamerCore()
    core.submit(Plan(W, 0.5, 2.0), 0.5)
    assert not core.submit(Plan(V, 0.2, 2.0), 0.6)
    assert core.on_tick(0.6)[0].velocity_enu_mps == W


def test_a_plan_already_stale_is_refused():
    core = StreamerCore()
    assert not core.submit(Plan(V, 0.0, 1.0), 1.0)
    assert core.rejected_stale == 1
    assert core.on_tick(1.0) == []


def test_stale_plan_becomes_one_mode_hold_and_is_never_resent():
    core = StreamerCore(hold_policy="mode")
    core.submit(Plan(V, 0.0, 0.35), 0.0)
    events = run(core, 0.0, 5.0)
    holds = [(t, a) for t, a in events if isinstance(a, EnterHold)]
    assert len(holds) == 1 and holds[0][0] == pytest.approx(0.35)
    assert "past its deadline" in holds[0][1].reason
    assert all(t < 0.35 for t, _ in sends(events))
    assert core.state == "holding" and core.next_deadline() == math.inf


def test_a_fresh_plan_after_a_mode_hold_resumes():
    core = StreamerCore(hold_policy="mode")
    core.submit(Plan(V, 0.0, 0.2), 0.0)
    run(core, 0.0, 1.0)
    assert core.state == "holding"
    core.submit(Plan(W, 1.0, 2.0), 1.0)
    (a,) = core.on_tick(1.0)
    assert isinstance(a, Send) and a.resume and a.velocity_enu_mps == W
    (b,) = core.on_tick(1.1)
    assert not b.resume


def test_zero_velocity_hold_keeps_streaming_zero_at_the_rate():
    core = StreamerCore(hold_policy="zero_velocity")
    core.submit(Plan(V, 0.0, 0.3), 0.0)
    events = run(core, 0.0, 1.0)
    late = [(t, a) for t, a in sends(events) if t >= 0.3]
    assert len(late) >= 7
    assert all(a.velocity_enu_mps == (0.0, 0.0, 0.0) and a.plan is None for _, a in late)
    assert sum(isinstance(a, EnterHold) for _, a in events) == 1


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="below the 10.0 Hz minimum"):
        StreamerCore(rate_hz=5.0)
    with pytest.raises(ValueError, match="hold_policy"):
        StreamerCore(hold_policy="pray")


def test_late_ticks_do_not_lower_the_mean_rate():
    """The adapter wakes late (timer jitter, a busy loop): sends keep a fixed rate."""
    core = StreamerCore(rate_hz=10.0)
    core.submit(Plan(V, 0.0, 100.0), 0.0)
    rng = np.random.default_rng(1)
    now, sent = 0.0, 0
    for _ in range(100_000):
        now = core.next_deadline() + rng.uniform(0.0, 0.05)  # up to half a period late
        if now >= 10.0:
            break
        sent += sum(isinstance(a, Send) for a in core.on_tick(now))
    assert sent >= 99  # 10 Hz over 10 s, not 10 / 1.25 Hz


def test_default_rate_has_margin_over_10_hz():
    assert StreamerCore().period_s < 0.1
