"""A minimal fake autopilot for the link tests, written on pymavlink's codec only.

Not the project's emulator (sim_vehicle): just enough of a PX4 / ArduPilot peer to
exercise the link over real loopback sockets or a pseudo-terminal: heartbeat,
GLOBAL_POSITION_INT, SYS_STATUS (PREARM_CHECK), EXTENDED_SYS_STATE, HOME_POSITION,
COMMAND_LONG/INT with COMMAND_ACK, and setpoints integrated into its position.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time

import pymap3d
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2

ORIGIN = (47.397742, 8.545594, 488.0)  # lat, lon, alt AMSL (PX4 SITL's Zurich home)
PREARM = 0x10000000


class _Sink:
    def write(self, _b):
        pass


class FakeAutopilot:
    """PX4-like (autopilot 12) or ArduPilot-like (3) vehicle; rates in real seconds."""

    def __init__(self, *, sysid=1, autopilot="px4", vehicle="copter", airborne=False,
                 home=ORIGIN, start_enu=(0.0, 0.0, 0.0), prearm_ok=True, deny=(),
                 rate_hz=20.0, require_prestream=True):
        self.sysid, self.autopilot, self.vehicle = sysid, autopilot, vehicle
        self.mav = mav2.MAVLink(_Sink(), srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.home = home
        self.enu = list(start_enu)
        self.vel_enu = [0.0, 0.0, 0.0]
        self.armed = airborne
        self.in_air = airborne
        px4 = autopilot == "px4"
        self.custom_mode = (4 << 16 | 3 << 24) if px4 else 5 if airborne else 0
        self.prearm_ok = prearm_ok
        self.deny = set(deny)
        self.rate_hz = rate_hz
        self.require_prestream = require_prestream
        self.setpoints: list[tuple[float, object]] = []  # (perf_counter, message)
        self.commands: list[object] = []
        self.received: list[object] = []
        self.peers: set = set()
        self.write = None  # bytes -> None, set by the transport
        self._task = None
        if airborne and self.enu[2] < 10:
            self.enu[2] = 50.0

    # ---- wire --------------------------------------------------------------------
    def send(self, msg):
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.write is not None:
            self.write(buf)

    def feed(self, data: bytes):
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            self.received.append(m)
            self.handle(m)

    def ack(self, cmd, result):
        self.send(mav2.MAVLink_command_ack_message(cmd, result, 0, 0, 245, 191))

    def handle(self, m):
        t = m.get_type()
        if getattr(m, "target_system", self.sysid) not in (0, self.sysid):
            return
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append((time.perf_counter(), m))
            if self.offboard():
                self.vel_enu = [m.vy, m.vx, -m.vz]
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            self.commands.append(m)
            self.command(m)

    def offboard(self):
        return self.custom_mode == (6 << 16 if self.autopilot == "px4" else
                                    (15 if self.vehicle == "plane" else 4))

    def command(self, m):
        c = m.command
        if c in self.deny:
            return self.ack(c, 2)  # DENIED
        if c == 400:
            if m.param1 == 1 and not self.prearm_ok:
                return self.ack(c, 2)
            self.armed = m.param1 == 1
            self.ack(c, 0)
            self.heartbeat()
        elif c == 176:
            custom = (int(m.param2) << 16 | int(m.param3) << 24) if self.autopilot == "px4" \
                else int(m.param2)
            if self.autopilot == "px4" and custom == 6 << 16 and self.require_prestream:
                recent = [s for s, _ in self.setpoints if time.perf_counter() - s < 1.0]
                if not recent:
                    return self.ack(c, 2)
            self.custom_mode = custom
            self.ack(c, 0)
            self.heartbeat()
        elif c == 22:
            if not self.armed:
                return self.ack(c, 2)
            self.in_air = True
            self.enu[2] = 30.0
            self.custom_mode = (4 << 16 | 2 << 24) if self.autopilot == "px4" else \
                self.custom_mode
            self.ack(c, 0)
        elif c in (511, 512, 20, 21, 43000, 43001, 43002):
            self.ack(c, 0)
        else:
            self.ack(c, 3)

    # ---- telemetry ------------------------------------------------------------------
    def heartbeat(self):
        base = 1 | (128 if self.armed else 0)
        ap = 12 if self.autopilot == "px4" else 3
        self.send(mav2.MAVLink_heartbeat_message(1 if self.vehicle == "plane" else 2, ap,
                                                 base, self.custom_mode, 4, 3))

    def geodetic(self):
        return pymap3d.enu2geodetic(*self.enu, *self.home)

    def telemetry(self):
        lat, lon, alt = self.geodetic()
        ve, vn, vu = self.vel_enu
        self.send(mav2.MAVLink_global_position_int_message(
            int(time.monotonic() * 1000) & 0xFFFFFFFF, round(lat * 1e7), round(lon * 1e7),
            round(alt * 1000), round(self.enu[2] * 1000), round(vn * 100), round(ve * 100),
            round(-vu * 100), 65535))
        health = PREARM if self.prearm_ok else 0
        self.send(mav2.MAVLink_sys_status_message(PREARM, PREARM, health, 500, 12000, -1, 90,
                                                  0, 0, 0, 0, 0, 0))
        self.send(mav2.MAVLink_extended_sys_state_message(0, 2 if self.in_air else 1))

    async def run(self):
        period = 1.0 / self.rate_hz
        n = 0
        while True:
            if n % int(self.rate_hz) == 0:
                self.heartbeat()
                lat, lon, alt = self.home
                self.send(mav2.MAVLink_home_position_message(
                    round(lat * 1e7), round(lon * 1e7), round(alt * 1000), 0, 0, 0,
                    [1, 0, 0, 0], 0, 0, 0))
            for i in range(3):
                self.enu[i] += self.vel_enu[i] * period
            self.telemetry()
            n += 1
            await asyncio.sleep(period)


class _FakeUdp(asyncio.DatagramProtocol):
    def __init__(self, fake):
        self.fake = fake

    def datagram_received(self, data, addr):
        self.fake.peers.add(addr)
        self.fake.feed(data)


@contextlib.asynccontextmanager
async def fake_udp(fake: FakeAutopilot, send_to=None):
    """Serve `fake` on 127.0.0.1:<ephemeral>; answers every peer (and `send_to`)."""
    loop = asyncio.get_running_loop()
    tr, _ = await loop.create_datagram_endpoint(lambda: _FakeUdp(fake),
                                                local_addr=("127.0.0.1", 0))
    if send_to is not None:
        fake.peers.add(send_to)

    def write(buf):
        for p in list(fake.peers):
            tr.sendto(buf, p)

    fake.write = write
    fake.port = tr.get_extra_info("sockname")[1]
    fake.sendto = tr.sendto
    task = asyncio.create_task(fake.run())
    try:
        yield fake
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        tr.close()


@contextlib.asynccontextmanager
async def fake_pty(fake: FakeAutopilot):
    """Serve `fake` on the master side of a pty; yields the slave device path."""
    master, slave = os.openpty()
    os.set_blocking(master, False)
    import tty
    tty.setraw(slave)
    loop = asyncio.get_running_loop()

    def readable():
        with contextlib.suppress(BlockingIOError, OSError):
            fake.feed(os.read(master, 65536))

    loop.add_reader(master, readable)
    fake.write = lambda buf: os.write(master, buf)
    task = asyncio.create_task(fake.run())
    try:
        yield os.ttyname(slave)
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        loop.remove_reader(master)
        os.close(master)
        os.close(slave)


@contextlib.asynccontextmanager
async def fake_tcp(fake: FakeAutopilot):
    """Serve `fake` as a TCP server on 127.0.0.1:<ephemeral> (one client at a time);
    `fake.drop()` closes the current connection (the link must reconnect)."""
    conns = []

    async def handle(reader, writer):
        conns.append(writer)
        fake.write = writer.write
        with contextlib.suppress(ConnectionError):
            while data := await reader.read(65536):
                fake.feed(data)

    srv = await asyncio.start_server(handle, "127.0.0.1", 0)
    fake.port = srv.sockets[0].getsockname()[1]
    fake.connections = conns

    def drop():
        fake.write = None
        conns[-1].close()

    fake.drop = drop
    task = asyncio.create_task(fake.run())
    try:
        yield fake
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        for w in conns:
            w.close()
        srv.close()


@pytest.fixture
def origin():
    from companion.mavlink.frames import Geodetic
    return Geodetic(*ORIGIN)


@pytest.fixture
def fakes():
    """The fake autopilot and its servers (conftest modules are not importable here)."""
    import types
    return types.SimpleNamespace(FakeAutopilot=FakeAutopilot, udp=fake_udp, pty=fake_pty,
                                 tcp=fake_tcp, ORIGIN=ORIGIN)
