"""The setpoint streamer: the newest plan out at >= 10 Hz, a stale plan becomes a hold.

Pure core (`StreamerCore`): `submit(plan, now)`, `next_deadline()`, `on_tick(now) ->
actions`; time is an argument, so tests run in lockstep. Rules:
- a fresh plan is sent at once (low latency), then re-sent every 1/rate s whatever
  the planner rate;
- a plan is never sent at or after its own deadline; when the newest plan goes stale
  the core asks for a hold once. Hold policy "mode" (default) commands the dialect's
  hold mode (PX4 AUTO.LOITER, ArduPilot LOITER): it works for fixed-wing vehicles,
  which cannot hover on a zero velocity, and it does not depend on the offboard-loss
  failsafe. Policy "zero_velocity" (multicopters) keeps streaming a (0, 0, 0) setpoint
  instead, staying in OFFBOARD/GUIDED;
- a fresh plan after a mode hold is sent with `resume=True`: the adapter switches back
  to OFFBOARD/GUIDED after that setpoint (the pre-stream PX4 wants).
`SetpointStreamer` is the thin async adapter over a `VehicleLink`.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.errors import VehicleError
from companion.mavlink import codec as C
from companion.mavlink.frames import VecEnu

log = logging.getLogger(__name__)
MIN_RATE_HZ = 10.0
DEFAULT_RATE_HZ = 12.0  # margin over the 10 Hz floor for timer jitter at high speed factors
ZERO_ENU = VecEnu(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Plan:
    """A planner output for one vehicle: ENU velocity, valid until `deadline_s`."""

    velocity_enu_mps: VecEnu
    issued_s: float
    deadline_s: float
    tag: Any = None  # opaque (e.g. the telemetry sample it came from)


@dataclass(frozen=True)
class Send:
    velocity_enu_mps: VecEnu
    plan: Plan | None  # None for a zero-velocity hold
    resume: bool = False


@dataclass(frozen=True)
class EnterHold:
    reason: str


Action = Send | EnterHold


class StreamerCore:
    """State machine idle -> streaming -> holding (-> streaming on a fresh plan)."""

    def __init__(self, rate_hz: float = DEFAULT_RATE_HZ, hold_policy: str = "mode") -> None:
        if not rate_hz >= MIN_RATE_HZ:
            raise ValueError(f"streamer: rate {rate_hz} Hz below the {MIN_RATE_HZ} Hz minimum")
        if hold_policy not in ("mode", "zero_velocity"):
            raise ValueError(f"streamer: hold_policy {hold_policy!r}: 'mode' or 'zero_velocity'")
        self.period_s = 1.0 / rate_hz
        self.hold_policy = hold_policy
        self.plan: Plan | None = None
        self.state = "idle"
        self._next_send_s = math.inf
        self.rejected_stale = 0
        self.holds = 0

    def submit(self, plan: Plan, now: float) -> bool:
        """Take the newest plan; a plan already past its deadline is refused."""
        if not plan.deadline_s > now:
            self.rejected_stale += 1
            return False
        if self.plan is not None and plan.issued_s < self.plan.issued_s:
            return False  # an older plan overtaken by a newer one
        self.plan = plan
        self._next_send_s = now
        return True

    def next_deadline(self) -> float:
        """Mission time of the next `on_tick` that has something to do (inf: none)."""
        if self.plan is not None and self.state != "holding":
            return min(self._next_send_s, self.plan.deadline_s)
        if self.state == "holding" and self.hold_policy == "zero_velocity":
            return self._next_send_s
        if self.state == "holding" and self.plan is not None and self._fresh(self._next_send_s):
            return self._next_send_s
        return math.inf

    def _fresh(self, now: float) -> bool:
        return self.plan is not None and now < self.plan.deadline_s

    def _schedule_next(self, now: float) -> None:
        # fixed-rate: a late tick does not push every later send back (the mean rate
        # stays at rate_hz); after a gap of more than a period, restart from now
        late_s = now - self._next_send_s
        base = self._next_send_s if 0.0 <= late_s < self.period_s else now
        self._next_send_s = base + self.period_s

    def on_tick(self, now: float) -> list[Action]:
        if self.plan is None:
            return []
        if self._fresh(now):
            if now < self._next_send_s:
                return []
            resume = self.state == "holding" and self.hold_policy == "mode"
            self.state = "streaming"
            self._schedule_next(now)
            return [Send(self.plan.velocity_enu_mps, self.plan, resume)]
        actions: list[Action] = []
        if self.state != "holding":
            self.state = "holding"
            self.holds += 1
            self._next_send_s = now
            age = now - self.plan.issued_s
            actions.append(EnterHold(f"plan from t={self.plan.issued_s:.2f} s is {age:.2f} s "
                                     f"old, past its deadline {self.plan.deadline_s:.2f} s"))
        if self.hold_policy == "zero_velocity" and now >= self._next_send_s:
            self._schedule_next(now)
            actions.append(Send(ZERO_ENU, None))
        elif self.hold_policy == "mode":
            self._next_send_s = math.inf
        return actions


class SetpointStreamer:
    """Async adapter: runs a StreamerCore against a VehicleLink on the link's clock."""

    def __init__(self, link, core: StreamerCore | None = None,
                 on_sent: Callable[[Send, float], None] | None = None) -> None:
        self.link = link
        self.core = core or StreamerCore()
        self.on_sent = on_sent
        self.sent = 0
        self.resume_attempts = 0
        self._wake = asyncio.Event()
        self._tasks: set[asyncio.Task] = set()
        self._resume_pending = False  # we put the vehicle in hold and want it back
        self._resume_task: asyncio.Task | None = None
        self._hold_task: asyncio.Task | None = None  # our hold command, until it lands

    def submit(self, velocity_enu_mps: VecEnu, valid_for_s: float, tag: Any = None) -> bool:
        now = self.link.clock.now()
        ok = self.core.submit(Plan(velocity_enu_mps, now, now + valid_for_s, tag), now)
        if ok:  # a fresh plan leaves now, not at the next loop iteration (latency)
            for action in self.core.on_tick(now):
                self._execute(action)
            self._wake.set()
        return ok

    async def run(self) -> None:
        clock = self.link.clock
        while True:
            wait_s = clock.wall_s(self.core.next_deadline() - clock.now())
            if wait_s > 0:
                self._wake.clear()
                try:
                    async with asyncio.timeout(None if math.isinf(wait_s) else wait_s):
                        await self._wake.wait()
                except TimeoutError:
                    pass
            for action in self.core.on_tick(clock.now()):
                self._execute(action)

    @property
    def in_own_hold(self) -> bool:
        """The vehicle's hold mode is ours: held for a stale plan, or resuming from it."""
        return self.core.state == "holding" or self._resume_pending or self._hold_in_flight

    @property
    def _hold_in_flight(self) -> bool:
        return self._hold_task is not None and not self._hold_task.done()

    def _execute(self, action: Action) -> None:
        link = self.link
        if isinstance(action, EnterHold):
            log.warning("vehicle %d: hold: %s", link.sysid, action.reason)
            if self.core.hold_policy == "mode":
                self._hold_task = self._background(
                    C.hold(link.sysid, link.compid, link.dialect), "hold")
            return
        if link.send_velocity_enu(action.velocity_enu_mps):
            self.sent += 1
            if self.on_sent is not None:
                self.on_sent(action, time.perf_counter())
        if action.resume:
            self._resume_pending = True
        if self._resume_pending:
            self._check_resume()

    def _resume(self) -> None:
        link = self.link
        spec = C.set_mode(link.sysid, link.compid, link.dialect, link.dialect.offboard_mode)
        self.resume_attempts += 1
        # PX4 wants the setpoint stream to have lasted prestream_s before OFFBOARD
        self._resume_task = self._background(spec, "resume offboard",
                                             delay_s=link.dialect.prestream_s)

    def _check_resume(self) -> None:
        """After our own hold, get back to OFFBOARD/GUIDED until the vehicle shows it: a
        resume command lost or refused is tried again (one in flight at a time). A mode
        that is neither ours nor our hold was set by someone else (a pilot, a failsafe of
        the autopilot): never fight it, stop trying."""
        d = self.link.dialect
        mode = self.link.telemetry.mode
        if mode == d.offboard_mode:
            # a fresh plan can come while our hold command is still on its way: the
            # vehicle will enter hold after this, so keep wanting it back
            self._resume_pending = self._hold_in_flight
        elif mode not in (d.hold_mode, "UNKNOWN"):
            self._resume_pending = False
            log.warning("vehicle %d: mode %s was not set by the companion: not resuming "
                        "%s", self.link.sysid, mode, d.offboard_mode)
        elif self._resume_task is None or self._resume_task.done():
            self._resume()

    def _background(self, spec: C.Spec, step: str, delay_s: float = 0.0) -> asyncio.Task:
        async def go() -> None:
            try:
                if delay_s > 0:
                    await self.link.clock.sleep(delay_s)
                    if self.core.state != "streaming":
                        return  # the plan went stale again meanwhile: stay in hold
                await self.link.command(spec, step=step)
            except VehicleError as exc:
                log.error("%s", exc)

        task = asyncio.create_task(go(), name=f"{step} sys{self.link.sysid}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task
