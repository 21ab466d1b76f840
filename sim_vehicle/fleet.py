"""Run N emulated vehicles in the current asyncio event loop (the in-process API).

```python
async with VehicleSet(create_vehicle_configs(3, base_port=0), speed_factor=10) as fleet:
    port = fleet.vehicles[0].port          # the UDP port vehicle 1 is bound to
    await fleet.wait_mission_time(5.0)     # bounded by a wall-time timeout
summary = fleet.summary()                  # counters per vehicle, mission-time drift
```
One physics task steps every vehicle at `physics_hz` in mission time (lockstep: mission
time = ticks x dt, never skipped), streams the due telemetry and carries out the
autopilot's events. If the event loop stalls, the physics catches up; with `max_lag_s`
a stall longer than that is dropped instead (mission time pauses; `dropped_mission_s`).
Received datagrams are handled on arrival at the current mission time.
`run_vehicles(configs, duration_s=...)` is the same as one coroutine returning the summary.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
from pathlib import Path
from typing import IO

import numpy as np

from sim_vehicle.autopilot import Autopilot
from sim_vehicle.clock import MissionClock
from sim_vehicle.config import VehicleConfig
from sim_vehicle.faults import FaultyEndpoint, LinkFaults
from sim_vehicle.link import Codec, SerialEndpoint, UdpEndpoint
from sim_vehicle.personality import mode_name
from sim_vehicle.telemetry import build_by_name, heartbeat

log = logging.getLogger(__name__)


class SimVehicle:
    """One vehicle: autopilot + codec + UDP (or serial) endpoint."""

    def __init__(self, cfg: VehicleConfig, *, log_fn=None, signing_key: bytes | None = None,
                 peer_timeout_s: float = 10.0) -> None:
        self.cfg = cfg
        self.autopilot = Autopilot(cfg, log=log_fn)
        self.counters = self.autopilot.counters
        self.codec = Codec(cfg.sysid, signing_key=signing_key)
        self.endpoint: UdpEndpoint | SerialEndpoint | FaultyEndpoint
        if cfg.serial:
            self.endpoint = SerialEndpoint(cfg.serial, self._on_datagram)
        else:
            self.endpoint = UdpEndpoint(cfg.remotes, self._on_datagram, peer_timeout_s)
        self.now_s = 0.0
        self.handler_errors = 0
        self._last_expire_s = 0.0

    @property
    def sysid(self) -> int:
        return self.cfg.sysid

    @property
    def port(self) -> int:
        """The bound UDP port (0 for a serial vehicle)."""
        assert self.endpoint.local is not None, "vehicle not started"
        return self.endpoint.local[1]

    async def open(self) -> None:
        await self.endpoint.open(self.cfg.bind_host, self.cfg.bind_port)

    def send(self, spec) -> None:
        try:
            buf = self.codec.encode(spec)
        except Exception as err:  # a builder bug must not stop the loop
            self.handler_errors += 1
            log.warning("vehicle %d: cannot encode %s: %s", self.sysid, spec[0], err)
            return
        self.counters.frames_out += self.endpoint.send(buf)

    def flush_events(self) -> None:
        events, self.autopilot.events = self.autopilot.events, []
        sent_hb = False
        for spec in events:
            if spec[0] == "heartbeat_event":
                if not sent_hb:
                    self.send(heartbeat(self.autopilot))
                    sent_hb = True
            else:
                self.send(spec)

    def tick(self, now_s: float, dt_s: float) -> None:
        self.now_s = now_s
        ap = self.autopilot
        ap.update(now_s, dt_s)
        for name in ap.streams.due(now_s):
            self.send(build_by_name(ap, name))
        self.flush_events()
        if now_s - self._last_expire_s >= 1.0:
            self.endpoint.expire(now_s)
            self._last_expire_s = now_s

    def _on_datagram(self, data: bytes, addr) -> None:
        c = self.counters
        dec = self.codec.decode(data, stream=self.endpoint.stream)
        c.malformed += dec.malformed
        c.unknown += dec.unknown
        c.mavlink1_in += dec.mavlink1
        if dec.unsigned:
            c.unsigned_dropped += dec.unsigned
            self.autopilot.statustext(4, "Unsigned or badly signed command dropped")
        c.frames_in += len(dec.messages) + dec.malformed + dec.unknown + dec.unsigned
        if dec.messages or dec.unknown:
            self.endpoint.learn(addr, self.now_s)
        for msg in dec.messages:
            ts = getattr(msg, "target_system", None)
            tc = getattr(msg, "target_component", None)
            if (ts is not None and ts not in (0, self.sysid)) or \
                    (tc is not None and tc not in (0, 1)):
                c.foreign += 1
                continue
            try:
                replies = self.autopilot.handle(msg, self.now_s)
            except Exception:  # never let one bad message stop the vehicle
                self.handler_errors += 1
                log.exception("vehicle %d: error handling %s", self.sysid, msg.get_type())
                continue
            for spec in replies:
                self.send(spec)
        self.flush_events()

    def status(self) -> dict:
        ap, s = self.autopilot, self.autopilot.state
        age = ap.setpoint_age_s()
        return {
            "sysid": self.sysid, "mode": mode_name(ap.autopilot, ap.mode), "armed": ap.armed,
            "position_enu_m": [round(s.x_m, 1), round(s.y_m, 1), round(s.z_m, 1)],
            "speed_mps": round(math.hypot(*s.velocity_enu_mps[:2]), 2),
            "setpoint_age_s": round(age, 2) if math.isfinite(age) else None,
            "crashed": s.crashed, "failsafe": ap.failsafe or None, "parked": ap.parked,
        }

    def set_faults(self, faults: LinkFaults | None, seed: int = 0) -> None:
        """Install (or with None remove) link faults on this vehicle's endpoint."""
        if isinstance(self.endpoint, FaultyEndpoint):
            self.endpoint = self.endpoint.unwrap()
        if faults is not None:
            self.endpoint = FaultyEndpoint(self.endpoint, faults, np.random.default_rng(seed))

    def close(self) -> None:
        self.endpoint.close()


class VehicleSet:
    """N vehicles in this event loop: `await start()` / `await stop()` or `async with`."""

    def __init__(self, configs: list[VehicleConfig], *, speed_factor: float = 1.0,
                 physics_hz: float = 50.0, clock=None, log_jsonl: str | Path | None = None,
                 signing_key: bytes | None = None, peer_timeout_s: float = 10.0,
                 max_catchup_steps: int = 50, max_lag_s: float | None = None) -> None:
        if not physics_hz > 0:
            raise ValueError(f"physics_hz must be > 0, got {physics_hz}")
        self.clock = clock or MissionClock(speed_factor)
        self.dt_s = 1.0 / physics_hz
        self.ticks = 0
        self.lag_events = 0
        self.max_catchup_steps = max_catchup_steps
        self.max_lag_s = max_lag_s
        self.dropped_s = 0.0
        self._log_file: IO[str] | None = open(log_jsonl, "a", encoding="utf-8") if log_jsonl \
            else None
        self.vehicles = [SimVehicle(c, log_fn=self._log if self._log_file else None,
                                    signing_key=signing_key, peer_timeout_s=peer_timeout_s)
                         for c in configs]
        self._task: asyncio.Task | None = None
        self._tick_event = asyncio.Event()

    @property
    def now_s(self) -> float:
        """Mission time of the last physics tick."""
        return self.ticks * self.dt_s

    def _log(self, record: dict) -> None:
        if self._log_file is not None:
            self._log_file.write(json.dumps(record) + "\n")

    async def start(self) -> None:
        try:
            for v in self.vehicles:
                await v.open()
        except OSError:
            for v in self.vehicles:
                v.close()
            raise
        self._t0_mission_s = self.clock.now()
        self._task = asyncio.create_task(self.run(), name="sim-vehicle-physics")

    def mission_clock_s(self) -> float:
        return self.clock.now() - self._t0_mission_s

    async def run(self) -> None:
        """The physics loop (long-lived; cancellation is shutdown)."""
        dt = self.dt_s
        while True:
            target = self.mission_clock_s()
            if self.max_lag_s is not None and target - self.now_s > self.max_lag_s + dt:
                # the loop stalled: drop the excess instead of jumping the physics
                excess = target - self.now_s - dt
                self._t0_mission_s += excess
                self.dropped_s += excess
                target -= excess
            n = 0
            while (self.ticks + 1) * dt <= target and n < self.max_catchup_steps:
                self.ticks += 1
                now = self.ticks * dt
                for v in self.vehicles:
                    try:
                        v.tick(now, dt)
                    except Exception:  # one vehicle's bug must not stop the others
                        v.handler_errors += 1
                        if v.handler_errors <= 3:
                            log.exception("vehicle %d: error in tick", v.sysid)
                n += 1
            if n == self.max_catchup_steps:
                self.lag_events += 1
            self._tick_event.set()
            self._tick_event = asyncio.Event()
            wait = self.clock.wall_delay_s((self.ticks + 1) * dt - self.mission_clock_s())
            await asyncio.sleep(wait)

    async def wait_mission_time(self, t_s: float, timeout_s: float = 30.0) -> None:
        """Wait (bounded, wall seconds) until mission time reaches t_s."""
        async with asyncio.timeout(timeout_s):
            while self.now_s < t_s:
                if self._task is not None and self._task.done():
                    self._task.result()
                    raise RuntimeError("physics loop stopped")
                await self._tick_event.wait()

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except asyncio.CancelledError:
                pass
            self._task = None
        for v in self.vehicles:
            v.close()
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None

    async def __aenter__(self) -> VehicleSet:
        await self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.stop()

    def summary(self) -> dict:
        clock_s = self.mission_clock_s() if hasattr(self, "_t0_mission_s") else 0.0
        return {
            "mission_time_s": round(self.now_s, 3),
            "clock_mission_s": round(clock_s, 3),
            # behind the clock by more than the one tick in progress, as a fraction
            "drift_fraction": round(max(0.0, clock_s - self.now_s - self.dt_s) / clock_s, 5)
            if clock_s > 0 else 0.0,
            "lag_events": self.lag_events,
            "dropped_mission_s": round(self.dropped_s, 3),
            "vehicles": [{**v.status(), "port": v.endpoint.local[1] if v.endpoint.local else None,
                          "counters": v.counters.as_dict(), "handler_errors": v.handler_errors,
                          "send_errors": v.endpoint.send_errors}
                         for v in self.vehicles],
        }


async def run_vehicles(configs: list[VehicleConfig], duration_s: float | None = None,
                       **kwargs) -> dict:
    """Run the vehicles until `duration_s` mission seconds (None: until cancelled)."""
    fleet = VehicleSet(configs, **kwargs)
    async with fleet:
        if duration_s is None:
            await asyncio.Event().wait()
        else:
            await fleet.wait_mission_time(duration_s, timeout_s=duration_s / max(
                fleet.clock.speed_factor, 1e-9) * 2 + 10)
    return fleet.summary()
