"""The reconnect policy: capped exponential backoff with jitter (pure)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.bus import backoff


@pytest.mark.parametrize(("attempt", "lo", "hi"), [
    (0, 0.05, 0.1), (1, 0.1, 0.2), (3, 0.4, 0.8), (6, 2.5, 5.0), (50, 2.5, 5.0),
    (10_000, 2.5, 5.0)])
def test_bounds_grow_then_cap(attempt, lo, hi):
    rng = np.random.default_rng(1)
    waits = [backoff(attempt, rng, base_s=0.1, cap_s=5.0) for _ in range(200)]
    assert min(waits) >= lo and max(waits) <= hi
    assert max(waits) - min(waits) > 0.2 * (hi - lo)  # jittered, not constant


def test_deterministic_for_a_seeded_generator():
    a = [backoff(i, np.random.default_rng(7)) for i in range(8)]
    b = [backoff(i, np.random.default_rng(7)) for i in range(8)]
    assert a == b


@pytest.mark.parametrize(("attempt", "base", "cap"), [(-1, 0.1, 1.0), (0, 0.0, 1.0),
                                                      (0, 2.0, 1.0)])
def test_bad_arguments_refused(attempt, base, cap):
    with pytest.raises(ValueError):
        backoff(attempt, np.random.default_rng(0), base_s=base, cap_s=cap)
