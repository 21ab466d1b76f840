"""After its own hold, the streamer gets the vehicle back to OFFBOARD: a resume that was
lost is retried; a mode someone else chose (a pilot) is never fought.

Mission time here is a `StepClock` the test moves itself: no wall clock, so the order
of events (a plan going stale, a hold landing 0.3 s later) is the same on a loaded
machine. (With `MissionClock(50)` a loaded CI machine let the hold land before the
assertion that it had not yet.)"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field

from companion.errors import VehicleError
from companion.mavlink import Px4Dialect, SetpointStreamer, StreamerCore, VecEnu


class StepClock:
    """What the streamer and FakeLink use of a MissionClock, on a mission time that moves
    only in `advance`: a task sleeping on it wakes once the time has moved past its
    deadline (to within one 10 ms quantum)."""

    speed_factor = 1.0
    QUANTUM_S = 0.01

    def __init__(self) -> None:
        self._quanta = 0            # an integer count: the time never drifts
        self._moved = asyncio.Event()

    def now(self) -> float:
        return self._quanta * self.QUANTUM_S

    def wall_s(self, mission_s: float) -> float:
        return 0.0

    async def sleep(self, mission_s: float) -> None:
        target = self.now() + max(0.0, mission_s)
        while self.now() < target - 1e-9:
            await self._moved.wait()

    async def advance(self, mission_s: float) -> None:
        """Move the time on by mission_s in quanta, letting every woken task run."""
        # (MissionClock's injectable monotonic would not do: its sleep waits on the wall)
        for _ in range(max(1, round(mission_s / self.QUANTUM_S))):
            self._quanta += 1
            moved, self._moved = self._moved, asyncio.Event()
            moved.set()
            for _ in range(5):   # the woken sleepers, and what they start, run now
                await asyncio.sleep(0)


@dataclass
class _Tel:
    mode: str = "OFFBOARD"


@dataclass
class FakeLink:
    """Just what SetpointStreamer touches; commands are recorded, ACK'd or refused."""

    clock: StepClock
    sysid: int = 1
    compid: int = 1
    dialect: Px4Dialect = field(default_factory=Px4Dialect)
    telemetry: _Tel = field(default_factory=_Tel)
    refuse: bool = False
    hold_delay_s: float = 0.0  # mission time our hold command takes to land
    commands: list = field(default_factory=list)

    def send_velocity_enu(self, v: VecEnu) -> bool:
        return True

    async def command(self, spec, *, step: str, **_kw) -> int:
        self.commands.append(step)
        if self.refuse:
            raise VehicleError(f"vehicle 1: {step}: command 176 not accepted")
        if step == "hold":
            await self.clock.sleep(self.hold_delay_s)
            self.telemetry.mode = self.dialect.hold_mode
        elif step == "resume offboard":
            self.telemetry.mode = self.dialect.offboard_mode
        return 0


async def _drive(st: SetpointStreamer, link: FakeLink, plans: range, stop_at: int,
                 step_s: float = 0.1) -> None:
    for k in range(stop_at):
        if k in plans:
            st.submit(VecEnu(50.0, 0.0, 0.0), valid_for_s=0.5)
        for action in st.core.on_tick(link.clock.now()):
            st._execute(action)
        await link.clock.advance(step_s)


async def test_lost_resume_is_retried_until_offboard() -> None:
    link = FakeLink(StepClock())
    st = SetpointStreamer(link, StreamerCore(20.0))
    link.refuse = True  # hold and the first resumes fail
    task = asyncio.create_task(_drive(st, link, range(0, 10), 10))
    await task
    plans = list(range(20, 80))
    link.telemetry.mode = link.dialect.hold_mode  # the autopilot's own failsafe held it
    st.core.state = "holding"

    async def heal() -> None:
        await link.clock.sleep(3.0)
        link.refuse = False
    healer = asyncio.create_task(heal())
    await _drive(st, link, range(0, len(plans)), len(plans))
    await healer
    assert link.telemetry.mode == "OFFBOARD"
    assert st.resume_attempts >= 2  # the refused ones were tried again


async def test_a_pilots_mode_is_not_fought() -> None:
    link = FakeLink(StepClock())
    st = SetpointStreamer(link, StreamerCore(20.0))
    await _drive(st, link, range(0, 5), 15)  # plan goes stale → our hold
    assert link.telemetry.mode == link.dialect.hold_mode
    link.telemetry.mode = "POSCTL"  # the pilot takes over
    await _drive(st, link, range(0, 40), 40)
    assert link.telemetry.mode == "POSCTL"
    assert st.resume_attempts <= 1


async def test_a_plan_back_before_the_hold_lands_still_gets_offboard_back() -> None:
    """CI, ArduPilot demo at 5x: a plan went stale, the hold command left, a fresh plan
    came before the vehicle showed LOITER; the streamer took the vehicle for resumed,
    and it loitered to the end of the run with its setpoints ignored."""
    link = FakeLink(StepClock(), hold_delay_s=0.3)
    st = SetpointStreamer(link, StreamerCore(20.0))
    await _drive(st, link, range(0, 5), 11, step_s=0.1)  # stale at ≈ 0.9 s: hold sent
    assert link.commands == ["hold"] and link.telemetry.mode == "OFFBOARD"
    seen_hold_ours = []

    async def watch() -> None:  # what the runtime's note_modes sees, every 50 ms
        for _ in range(60):
            if link.telemetry.mode == link.dialect.hold_mode:
                seen_hold_ours.append(st.in_own_hold)
            await link.clock.sleep(0.05)
    watcher = asyncio.create_task(watch())
    await _drive(st, link, range(0, 30), 30)  # fresh plans from now on
    watcher.cancel()   # it samples while the drive runs; stop it where the drive ends
    with contextlib.suppress(asyncio.CancelledError):
        await watcher
    assert link.telemetry.mode == "OFFBOARD", link.commands
    assert "resume offboard" in link.commands
    assert seen_hold_ours and all(seen_hold_ours)  # our hold, never someone else's
