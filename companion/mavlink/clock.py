"""Mission time for the link adapters: monotonic seconds × a speed factor.

Shared idea with sim_vehicle: at speed factor K one wall second is K mission seconds,
and every rate, timeout and deadline of the link is in mission seconds, so a run at
10× behaves like the same run at 1×. The pure cores (streamer, liveness) take `now`
as an argument; only adapters hold a clock.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable


class MissionClock:
    """now() = (monotonic() - t0) × speed_factor; sleep() in mission seconds."""

    def __init__(self, speed_factor: float = 1.0,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if not speed_factor > 0:
            raise ValueError(f"mission clock: speed_factor must be > 0, got {speed_factor}")
        self.speed_factor = float(speed_factor)
        self._monotonic = monotonic
        self._t0 = monotonic()

    def now(self) -> float:
        return (self._monotonic() - self._t0) * self.speed_factor

    def wall_s(self, mission_s: float) -> float:
        return max(0.0, mission_s) / self.speed_factor

    async def sleep(self, mission_s: float) -> None:
        await asyncio.sleep(self.wall_s(mission_s))

    async def sleep_until(self, mission_t: float) -> None:
        await asyncio.sleep(self.wall_s(mission_t - self.now()))
