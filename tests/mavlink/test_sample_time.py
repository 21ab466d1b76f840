"""SampleClock: a sample's time on our clock from the vehicle's time_boot_ms — a late
arrival shows as age, the quickest delivery sets the offset, reboots re-learn it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.mavlink.sample_time import SampleClock


def test_a_backlog_shows_as_the_samples_age():
    """Samples every 0.1 s over a 5 ms link; from the 20th on they sit in a queue that
    grows to 2 s and drains again: the age is the queueing, not the link latency."""
    clock = SampleClock()
    boot0, ours0 = 1000.0, 5.0            # vehicle booted long before we started
    for k in range(100):
        boot = boot0 + 0.1 * k
        queued = 0.0 if k < 20 else min(2.0, 0.05 * (k - 20)) if k < 70 else 0.0
        arrival = ours0 + 0.1 * k + 0.005 + queued
        age = clock.age_s(boot, arrival)
        assert age == pytest.approx(queued, abs=1e-3 * (0.1 * k + queued) + 1e-9)  # creep
        assert clock.sample_s(boot, arrival) <= arrival


def test_the_offset_creeps_up_for_a_slow_vehicle_clock_and_a_reboot_relearns_it():
    clock = SampleClock(drift_per_s=1e-3)
    # the vehicle's clock runs 100 ppm slow: arrival − boot grows 0.1 ms per s
    for k in range(2000):
        t = 0.1 * k
        age = clock.age_s(t * (1 - 1e-4), 50.0 + t)
    assert age < 1e-3                      # tracked (it would be 20 ms without the creep)
    # reboot: the boot clock starts again at 0 while our clock goes on
    assert clock.age_s(0.0, 300.0) == 0.0
    assert clock.age_s(0.1, 300.1) == pytest.approx(0.0, abs=1e-9)
    assert clock.offset_s == pytest.approx(300.0)


def test_non_finite_input_changes_nothing():
    clock = SampleClock()
    clock.sample_s(10.0, 20.0)
    assert clock.sample_s(math.nan, 20.1) == 20.1
    assert clock.sample_s(10.1, math.inf) == math.inf
    assert clock.offset_s == 10.0
    with pytest.raises(ValueError, match="drift_per_s"):
        SampleClock(drift_per_s=-1.0)


@given(st.lists(st.tuples(st.floats(0.0, 0.05), st.floats(0.0, 3.0)), min_size=2,
                max_size=60))
def test_age_is_never_negative_nor_more_than_the_extra_delay(delays):
    """Any sequence of (jitter, queueing) delays: 0 ≤ age ≤ the delay beyond the
    quickest delivery seen so far (plus the allowed creep)."""
    clock = SampleClock(drift_per_s=1e-3)
    least = math.inf
    for k, (jitter, queued) in enumerate(delays):
        d = 0.01 + jitter + queued
        least = min(least, d)
        age = clock.age_s(0.1 * k, 0.1 * k + d)
        assert age >= 0.0
        assert age <= d - least + 1e-3 * 0.1 * (len(delays) + 3 * 30) + 1e-9
    assert np.isfinite(clock.offset_s)
