"""When a vehicle's sample was taken, on this process's mission clock (`SampleClock`).

A message's arrival time is not its sample time: a stalled event loop, a socket backlog
or a slow link deliver samples late, and a state stamped with its arrival is taken as
fresh however old it is (docs/runtime.md, "Telemetry age"). The vehicle stamps its
position with its own boot clock (GLOBAL_POSITION_INT.time_boot_ms); `SampleClock` maps
that clock onto ours with the least arrival − boot offset seen, so the age of a sample
is its delay beyond the quickest delivery so far (the constant part of the latency is
in the offset, which the guard's vehicle model covers). The offset may creep up by
`drift_per_s` per second of arrivals (a vehicle clock slower than ours), and it is
re-learned when the boot clock steps back (a reboot, or the 49.7-day wrap).
Pure: times in, times out.
"""
from __future__ import annotations

import math

#: how far the boot clock may step back (s) before it counts as a reboot
REBOOT_STEP_S = 1.0


class SampleClock:
    """`sample_s(boot_s, arrival_s)` -> the sample's time on the arrival clock (≤ arrival)."""

    def __init__(self, drift_per_s: float = 1e-3) -> None:
        if not (drift_per_s >= 0 and math.isfinite(drift_per_s)):
            raise ValueError(f"SampleClock: drift_per_s must be finite and ≥ 0, "
                             f"got {drift_per_s!r}")
        self.drift_per_s = drift_per_s
        self.offset_s: float | None = None
        self._last: tuple[float, float] | None = None   # (boot_s, arrival_s)

    def sample_s(self, boot_s: float, arrival_s: float) -> float:
        """The time (arrival clock) the sample stamped `boot_s` was taken; updates the
        offset. Non-finite input returns `arrival_s` and leaves the state alone."""
        if not (math.isfinite(boot_s) and math.isfinite(arrival_s)):
            return arrival_s
        seen = arrival_s - boot_s
        if self.offset_s is None or self._last is None or boot_s < self._last[0] - REBOOT_STEP_S:
            self.offset_s = seen
        else:
            creep = self.drift_per_s * max(0.0, arrival_s - self._last[1])
            self.offset_s = min(self.offset_s + creep, seen)
        self._last = (boot_s, arrival_s)
        return min(arrival_s, boot_s + self.offset_s)

    def age_s(self, boot_s: float, arrival_s: float) -> float:
        """`arrival_s − sample_s(...)`: how late the sample arrived (≥ 0)."""
        return arrival_s - self.sample_s(boot_s, arrival_s)
