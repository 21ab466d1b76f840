"""`VehicleLink`: the async MAVLink link to one vehicle, and its typed telemetry.

Owns: receiving (bytes -> Codec -> filtered messages -> `VehicleTelemetry` in the
mission ENU frame, in the transport's data callback), the 1 Hz companion heartbeat,
liveness by age (a pure function), commands with COMMAND_ACK and bounded retries,
dropping and counting frames from unexpected sysids (spoofing), addressed to others,
or malformed, and the optional `flight.tlog` recording of both directions.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from companion.errors import VehicleError
from companion.mavlink import codec as C
from companion.mavlink.clock import MissionClock
from companion.mavlink.dialects import MAV_MODE_FLAG_SAFETY_ARMED, Dialect
from companion.mavlink.frames import Geodetic, VecEnu, VecNed, global_position_int_to_enu
from companion.mavlink.sample_time import SampleClock
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.transport import Transport, create_transport

log = logging.getLogger(__name__)

MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
              4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}
PREARM_CHECK_BIT = 0x10000000  # MAV_SYS_STATUS_PREARM_CHECK


@dataclass(frozen=True)
class VehicleTelemetry:
    """What the link knows of its vehicle; times are mission seconds (link clock)."""

    sysid: int
    position_enu_m: VecEnu | None = None
    velocity_enu_mps: VecEnu | None = None
    alt_amsl_m: float | None = None
    relative_alt_m: float | None = None
    heading_deg: float | None = None
    mode: str = "UNKNOWN"
    custom_mode: int | None = None
    armed: bool = False
    autopilot: int | None = None
    mav_type: int | None = None
    system_status: int | None = None
    landed_state: int | None = None  # MAV_LANDED_STATE: 1 ground, 2 air, 3 takeoff, 4 land
    prearm_ok: bool | None = None  # None: the vehicle does not report PREARM_CHECK
    home: Geodetic | None = None
    position_time_boot_ms: int | None = None
    position_rx_perf_s: float | None = None  # perf_counter at arrival (latency figures)
    # when the newest position was taken, on the link clock: its time_boot_ms mapped by
    # `SampleClock` (≤ its arrival in last_heard_s; a backlog shows as the difference)
    position_sample_s: float | None = None
    last_heard_s: dict[str, float] = field(default_factory=dict)

    def ages(self, now_s: float) -> dict[str, float]:
        """Age in mission seconds of the newest message of each type at `now_s`."""
        return message_ages(self.last_heard_s, now_s)


def message_ages(last_heard_s: dict[str, float], now_s: float) -> dict[str, float]:
    """Age in seconds of the newest message of each type (pure)."""
    return {name: now_s - t for name, t in last_heard_s.items()}


def is_alive(last_heard_s: dict[str, float], now_s: float, timeout_s: float) -> bool:
    """A vehicle is alive while its newest HEARTBEAT is at most `timeout_s` old (pure)."""
    t = last_heard_s.get("HEARTBEAT")
    return t is not None and now_s - t <= timeout_s


@dataclass
class LinkCounters:
    spoofed: int = 0  # from a sysid that is not this vehicle
    not_for_us: int = 0  # addressed to another system
    other_component: int = 0  # same sysid, not the autopilot (kept out of telemetry)
    refused_setpoints: int = 0
    setpoints_sent: int = 0  # SET_POSITION_TARGET_LOCAL_NED frames handed to the transport


class VehicleLink:
    """One vehicle over one transport. `async with VehicleLink(...)`, then `run()`."""

    def __init__(self, url: str, *, vehicle_sysid: int, dialect: Dialect, origin: Geodetic,
                 vehicle_compid: int = 1, codec: C.Codec | None = None,
                 clock: MissionClock | None = None, tlog: TlogWriter | None = None,
                 heartbeat_period_s: float = 1.0, timeout_s: float = 3.0,
                 mav_type: int = C.MAV_TYPE_ONBOARD_CONTROLLER,
                 limits: C.SetpointLimits | None = None) -> None:
        if not 1 <= vehicle_sysid <= 255:
            raise ValueError(f"link {url}: vehicle sysid {vehicle_sysid} not in 1..255")
        self.url = url
        self.sysid = vehicle_sysid
        self.compid = vehicle_compid
        self.dialect = dialect
        self.origin = origin
        self.codec = codec or C.Codec()
        self.clock = clock or MissionClock()
        self.tlog = tlog
        self.heartbeat_period_s = heartbeat_period_s
        self.timeout_s = timeout_s
        self.mav_type = mav_type
        self.limits = limits or C.SetpointLimits()
        self.counters = LinkCounters()
        self.telemetry = VehicleTelemetry(sysid=vehicle_sysid)
        self.transport: Transport = create_transport(url, self._on_data)
        if hasattr(self.transport, "confirm_peers"):
            self.transport.confirm_peers = True  # udpin: reply only to the real vehicle
        self._waiters: list[tuple[Callable[[Any], bool], asyncio.Future]] = []
        self._listeners: list[Callable[[str, Any], None]] = []
        self._confirmation = 0
        self._lost_reported = False
        self._plane_last: dict[int, tuple[float, tuple[float, float]]] = {}
        self._sample_clock = SampleClock()

    # ---- lifecycle -----------------------------------------------------------------
    async def open(self) -> None:
        await self.transport.open()

    async def close(self) -> None:
        await self.transport.close()
        for _, fut in self._waiters:
            if not fut.done():
                fut.cancel()

    async def __aenter__(self) -> VehicleLink:
        await self.open()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def run(self) -> None:
        """Heartbeat and liveness as named tasks until cancelled.

        Receiving needs no task of its own: the transport's data callback parses and
        dispatches at once (no queue hop: the telemetry-to-setpoint latency), and
        `process` never raises into the loop.
        """
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self.heartbeat_loop(), name=f"hb sys{self.sysid}")
            tg.create_task(self.liveness_loop(), name=f"alive sys{self.sysid}")

    # ---- inbound -------------------------------------------------------------------
    def _on_data(self, data: bytes, datagram: bool) -> None:
        self.process(data, datagram, time.perf_counter())

    def process(self, data: bytes, datagram: bool = True, rx_perf: float | None = None) -> None:
        """Parse bytes, filter, update telemetry, wake waiters. Never raises."""
        for msg in self.codec.parse(data, datagram=datagram):
            if self.tlog is not None:
                self.tlog.write(msg.get_msgbuf())
            try:
                self._handle(msg, time.perf_counter() if rx_perf is None else rx_perf)
            except Exception:  # a bad field must never stop the loop
                log.exception("link sys%d: message %s not handled", self.sysid, msg.get_type())

    def _handle(self, msg: Any, rx_perf: float) -> None:
        if msg.get_srcSystem() != self.sysid:
            self.counters.spoofed += 1
            return
        self.transport.confirm_peer()  # a good frame from the vehicle's sysid
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.codec.mav.srcSystem):
            self.counters.not_for_us += 1
            return
        name = msg.get_type()
        if msg.get_srcComponent() != self.compid:
            self.counters.other_component += 1
        else:
            self._update(name, msg, rx_perf)
        for listener in list(self._listeners):
            listener(name, msg)
        for pred, fut in list(self._waiters):
            if not fut.done() and pred(msg):
                fut.set_result(msg)

    def _update(self, name: str, m: Any, rx_perf: float) -> None:
        t = self.telemetry
        heard = dict(t.last_heard_s)
        heard[name] = self.clock.now()
        ch: dict[str, Any] = {"last_heard_s": heard}
        if name == "HEARTBEAT":
            ch.update(custom_mode=m.custom_mode, autopilot=m.autopilot, mav_type=m.type,
                      system_status=m.system_status,
                      armed=bool(m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
                      mode=self.dialect.decode_mode(m.custom_mode))
            self._lost_reported = False
        elif name == "GLOBAL_POSITION_INT":
            pos = global_position_int_to_enu(m.lat, m.lon, m.alt, self.origin)
            vel = VecEnu(east=m.vy / 100.0, north=m.vx / 100.0, up=-m.vz / 100.0)
            ch.update(position_enu_m=pos, velocity_enu_mps=vel, alt_amsl_m=m.alt / 1000.0,
                      relative_alt_m=m.relative_alt / 1000.0,
                      position_time_boot_ms=m.time_boot_ms, position_rx_perf_s=rx_perf,
                      position_sample_s=self._sample_clock.sample_s(m.time_boot_ms / 1000.0,
                                                                    heard[name]))
            if m.hdg != 65535:
                ch["heading_deg"] = m.hdg / 100.0
        elif name == "SYS_STATUS":
            if m.onboard_control_sensors_present & PREARM_CHECK_BIT:
                ch["prearm_ok"] = bool(m.onboard_control_sensors_health & PREARM_CHECK_BIT)
        elif name == "EXTENDED_SYS_STATE":
            ch["landed_state"] = m.landed_state
        elif name == "HOME_POSITION":
            ch["home"] = Geodetic(m.latitude * 1e-7, m.longitude * 1e-7, m.altitude / 1000.0)
        elif name == "ATTITUDE" and t.heading_deg is None:
            ch["heading_deg"] = math.degrees(m.yaw) % 360.0
        self.telemetry = replace(t, **ch)

    def add_listener(self, fn: Callable[[str, Any], None]) -> None:
        """fn(name, msg) for every accepted message (called in the receive task)."""
        self._listeners.append(fn)

    async def wait_for(self, predicate: Callable[[Any], bool], timeout_s: float) -> Any:
        """The next accepted message matching `predicate`, within `timeout_s` mission s."""
        fut: asyncio.Future = asyncio.get_running_loop().create_future()
        entry = (predicate, fut)
        self._waiters.append(entry)
        try:
            async with asyncio.timeout(self.clock.wall_s(timeout_s)):
                return await fut
        finally:
            self._waiters.remove(entry)

    async def wait_message(self, name: str, timeout_s: float) -> Any:
        return await self.wait_for(lambda m: m.get_type() == name, timeout_s)

    # ---- outbound ------------------------------------------------------------------
    def send(self, spec: C.Spec) -> bool:
        buf = self.codec.encode(spec)
        if self.tlog is not None:
            self.tlog.write(buf)
        return self.transport.send(buf)

    def time_boot_ms(self) -> int:
        return int(self.clock.now() * 1000.0)

    def send_velocity_enu(self, v_enu: VecEnu, time_boot_ms: int | None = None) -> bool:
        """ENU velocity -> SET_POSITION_TARGET_LOCAL_NED; refused (counted) if invalid."""
        v_ned = VecNed(north=v_enu.north, east=v_enu.east, down=-v_enu.up)
        tb = self.time_boot_ms() if time_boot_ms is None else time_boot_ms
        try:
            if not self.dialect.has_velocity_control:
                C.check_velocity(v_ned, self.limits)
                return self._send_plane_guided(v_enu)
            spec = C.velocity_setpoint(self.sysid, self.compid, v_ned, tb, self.dialect,
                                       self.limits)
        except C.SetpointError as exc:
            self.counters.refused_setpoints += 1
            log.warning("link sys%d: %s", self.sysid, exc)
            return False
        ok = self.send(spec)
        self.counters.setpoints_sent += ok
        return ok

    def _send_plane_guided(self, v_enu: VecEnu) -> bool:
        """ArduPlane: speed/course/altitude commands, re-sent only on a change or 1 Hz.

        Each is a COMMAND_INT with an ACK, so streaming all three at the setpoint rate
        would load the link for nothing; ArduPlane keeps the last target until told.
        """
        alt = self.telemetry.alt_amsl_m
        if alt is None:
            raise C.SetpointError("guided commands refused: no altitude heard yet "
                                  "(GLOBAL_POSITION_INT)")
        now = self.clock.now()
        ok = True
        for spec in C.plane_guided(self.sysid, self.compid, self.dialect, v_enu, alt):
            f = spec[1]
            value = (f["param2"], f["z"])
            last = self._plane_last.get(f["command"])
            if last is not None and now - last[0] < 1.0 and _close(last[1], value):
                continue
            self._plane_last[f["command"]] = (now, value)
            ok = self.send(spec) and ok
        return ok

    async def heartbeat_loop(self) -> None:
        spec = C.heartbeat(self.mav_type)
        while True:
            self.send(spec)
            await self.clock.sleep(self.heartbeat_period_s)

    @property
    def alive(self) -> bool:
        return is_alive(self.telemetry.last_heard_s, self.clock.now(), self.timeout_s)

    async def liveness_loop(self, period_s: float = 0.5) -> None:
        while True:
            await self.clock.sleep(period_s)
            heard = "HEARTBEAT" in self.telemetry.last_heard_s
            if heard and not self.alive and not self._lost_reported:
                self._lost_reported = True
                log.warning("link sys%d: vehicle silent for more than %.1f s", self.sysid,
                            self.timeout_s)

    async def read_param(self, name: str, *, timeout_s: float = 1.0,
                         retries: int = 3) -> float | int:
        """A parameter's value, decoded with the dialect's encoding (VehicleError if none)."""
        for _ in range(retries):
            self.send(C.param_request_read(self.sysid, self.compid, name))
            try:
                m = await self.wait_for(lambda m: m.get_type() == "PARAM_VALUE"
                                        and m.param_id == name, timeout_s)
            except TimeoutError:
                continue
            return self.dialect.decode_param(m.param_value, m.param_type)
        raise VehicleError(f"vehicle {self.sysid}: read parameter {name}: no PARAM_VALUE "
                           f"after {retries} tries")

    async def set_param(self, name: str, value: float, param_type: int, *,
                        timeout_s: float = 1.0, retries: int = 3) -> float | int:
        """PARAM_SET until the echoed PARAM_VALUE carries `value`; returns it."""
        spec = C.param_set(self.sysid, self.compid, self.dialect, name, value, param_type)
        for _ in range(retries):
            self.send(spec)
            try:
                m = await self.wait_for(lambda m: m.get_type() == "PARAM_VALUE"
                                        and m.param_id == name, timeout_s)
            except TimeoutError:
                continue
            got = self.dialect.decode_param(m.param_value, m.param_type)
            if got == value or (isinstance(got, float) and math.isclose(got, value,
                                                                          rel_tol=1e-6)):
                return got
            raise VehicleError(f"vehicle {self.sysid}: set parameter {name}={value}: "
                               f"vehicle kept {got}")
        raise VehicleError(f"vehicle {self.sysid}: set parameter {name}: no PARAM_VALUE "
                           f"after {retries} tries")

    async def command(self, spec: C.Spec, *, step: str, timeout_s: float = 1.0,
                      retries: int = 3) -> int:
        """Send a COMMAND_LONG/INT until ACCEPTED; VehicleError(step, reason) otherwise."""
        name, fields = spec
        cmd = fields["command"]
        for attempt in range(retries):
            if name == "COMMAND_LONG":
                fields = dict(fields, confirmation=min(attempt, 255))
            self.send((name, fields))
            deadline = self.clock.now() + timeout_s
            while True:
                left = deadline - self.clock.now()
                if left <= 0:
                    break
                try:
                    ack = await self.wait_for(
                        lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, left)
                except TimeoutError:
                    break
                result = MAV_RESULT.get(ack.result, str(ack.result))
                if result == "ACCEPTED":
                    return ack.result
                if result == "IN_PROGRESS":
                    deadline = self.clock.now() + timeout_s
                    continue
                if result == "TEMPORARILY_REJECTED":
                    await self.clock.sleep(min(0.5, timeout_s))
                    break
                raise VehicleError(f"vehicle {self.sysid}: {step}: command {cmd} {result}")
        raise VehicleError(f"vehicle {self.sysid}: {step}: command {cmd} not accepted after "
                           f"{retries} tries ({timeout_s:.1f} s each)")


def _close(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Speed (m/s) or course (deg) within 0.5, altitude within 1 m."""
    return abs(a[0] - b[0]) < 0.5 and abs(a[1] - b[1]) < 1.0


@contextlib.asynccontextmanager
async def running(link: VehicleLink):
    """Open `link`, run its tasks in the background, yield it, then stop and close."""
    await link.open()
    task = asyncio.create_task(link.run(), name=f"link sys{link.sysid}")
    try:
        yield link
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await link.close()
