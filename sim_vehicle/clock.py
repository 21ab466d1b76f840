"""Mission time for the emulator: one clock object injected everywhere.

`MissionClock` runs `speed_factor` times faster than the monotonic clock, so every
timeout, rate and physics step of the emulated vehicles is in mission seconds and a run at
10x behaves like the same run at 1x. `ManualClock` is the test double: time moves only
when the test says so (no sleeps in unit tests).
"""

from __future__ import annotations

import time


class MissionClock:
    """Mission seconds since creation = monotonic wall seconds x speed_factor."""

    def __init__(self, speed_factor: float = 1.0) -> None:
        if not speed_factor > 0.0 or speed_factor != speed_factor:
            raise ValueError(f"speed_factor must be > 0, got {speed_factor!r}")
        self.speed_factor = float(speed_factor)
        self._t0_wall_s = time.monotonic()

    def now(self) -> float:
        """Mission time in seconds."""
        return (time.monotonic() - self._t0_wall_s) * self.speed_factor

    def wall_delay_s(self, mission_delay_s: float) -> float:
        """Wall seconds to wait for `mission_delay_s` mission seconds to pass."""
        return max(0.0, mission_delay_s) / self.speed_factor


class ManualClock:
    """A clock that only moves when `advance` is called (for lockstep tests)."""

    def __init__(self, start_s: float = 0.0, speed_factor: float = 1.0) -> None:
        self.t_s = float(start_s)
        self.speed_factor = float(speed_factor)

    def now(self) -> float:
        return self.t_s

    def advance(self, dt_s: float) -> float:
        self.t_s += dt_s
        return self.t_s

    def wall_delay_s(self, mission_delay_s: float) -> float:
        return max(0.0, mission_delay_s) / self.speed_factor
