"""The live planner loop serves its I/O between ticks, however long a tick takes.

A planner step is CPU-bound and holds the event loop. When a tick takes longer than 1.5
planning periods, the loop starts the next tick at once (the vehicles must not wait for
a plan). Before `team.serve_io`, neither tick suspended, so the loop read no telemetry
and sent no setpoint until a tick happened to come out short. Measured live with five
UAVs at 10× beside a threat: stalls of 0.3 s wall, and every vehicle declared "lost" a
dozen times.

Here `TeamRuntime._planner_loop` runs on a stub runtime whose ticks burn CPU for twice
the period. A thread sends a datagram every millisecond to a loopback UDP endpoint on
the same event loop (the vehicles' telemetry). Every tick after the first must begin
with every datagram read that was in the socket when the tick before it ended.
"""

from __future__ import annotations

import asyncio
import select
import socket
import threading
import time

import pytest

from companion.mavlink import MissionClock
from companion.runtime.team import TeamRuntime, serve_io

pytestmark = pytest.mark.integration

SPEED = 10.0
RATE_HZ = 10.0          # a 0.1 s mission period: 10 ms wall
TICK_WALL_S = 0.02      # each tick burns 2 periods of CPU
DURATION_S = 6.0        # mission seconds: 0.6 s wall, about 30 ticks


class _Telemetry(asyncio.DatagramProtocol):
    """Counts the datagrams read; drains the socket on each readiness event, as the
    links' UDP transport does (asyncio hands over one datagram per event)."""

    def __init__(self, rt: _Runtime) -> None:
        self.rt = rt
        self.received = 0
        self.sock: socket.socket | None = None

    def datagram_received(self, data: bytes, addr: object) -> None:
        self.received += 1
        while self.sock is not None:
            try:
                self.sock.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                break
            self.received += 1
        self.rt._fresh_telemetry.add("uav1")
        self.rt._telemetry_event.set()


class _Runtime:
    """What `_planner_loop` uses of a TeamRuntime, with CPU-bound ticks."""

    mission_t = TeamRuntime.mission_t
    _planner_loop = TeamRuntime._planner_loop

    def __init__(self) -> None:
        self.cfg = type("Cfg", (), {"plan_rate_hz": RATE_HZ})()
        self.clock = MissionClock(SPEED)
        self.t0 = self.clock.now()
        self.duration_s = DURATION_S
        self.own = ["uav1"]
        self._fresh_telemetry: set[str] = set()
        self._telemetry_event = asyncio.Event()
        self.telemetry: _Telemetry | None = None
        self.sent = 0                       # datagrams in the socket (the sender counts)
        self.seen_at_tick: list[int] = []   # read when each tick began
        self.sent_by_end: list[int] = []    # sent when each tick ended

    async def _tick(self, t: float, period: float) -> None:
        assert self.telemetry is not None
        self.seen_at_tick.append(self.telemetry.received)
        end = time.perf_counter() + TICK_WALL_S
        while time.perf_counter() < end:    # a planner step: CPU, no await
            pass
        self.sent_by_end.append(self.sent)

    async def _stop_bridges(self) -> None:
        return None


async def test_a_tick_longer_than_the_period_still_lets_the_telemetry_in() -> None:
    loop = asyncio.get_running_loop()
    rt = _Runtime()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    raw.setblocking(False)
    transport, proto = await loop.create_datagram_endpoint(lambda: _Telemetry(rt), sock=raw)
    rt.telemetry = proto
    proto.sock = raw
    addr = transport.get_extra_info("sockname")
    stop = threading.Event()

    def vehicle() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(5000):                       # bounded: 5 s at most
                if stop.wait(0.001):
                    return
                s.sendto(b"position", addr)             # on loopback: in the socket now
                rt.sent += 1

    sender = threading.Thread(target=vehicle, daemon=True)
    sender.start()
    try:
        async with asyncio.timeout(10.0):
            await rt._planner_loop()
    finally:
        stop.set()
        sender.join(timeout=5.0)
        transport.close()
    seen, sent = rt.seen_at_tick, rt.sent_by_end
    assert len(seen) >= 10, f"only {len(seen)} ticks in {DURATION_S} mission s"
    assert sent[-1] > len(seen), "the sender hardly ran: the test would not show anything"
    # every datagram in the socket when a tick ended was read before the next one began
    starved = [k for k in range(1, len(seen)) if seen[k] < sent[k - 1]]
    assert not starved, (f"ticks {starved} of {len(seen)} began with telemetry unread that "
                         f"had arrived before the tick before ended: the loop ran them "
                         f"back to back")


async def test_serve_io_runs_the_callbacks_the_selector_queued() -> None:
    """One full loop pass: a datagram already waiting in the socket is read."""
    loop = asyncio.get_running_loop()
    got: list[bytes] = []

    class _P(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: object) -> None:
            got.append(data)

    transport, _ = await loop.create_datagram_endpoint(_P, local_addr=("127.0.0.1", 0))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"x", transport.get_extra_info("sockname"))
        sock = transport.get_extra_info("socket")
        ready, _, _ = select.select([sock.fileno()], [], [], 5.0)   # bounded wait
        assert ready, "the datagram never reached the socket"
        await serve_io()
        assert got == [b"x"]
    finally:
        transport.close()
