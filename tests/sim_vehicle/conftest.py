"""Loopback helpers for the sim_vehicle integration tests: free ports, a pymavlink client."""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class MavClient(asyncio.DatagramProtocol):
    """A GCS / companion on loopback: pymavlink codec over an asyncio UDP socket."""

    def __init__(self, sysid: int = 245, compid: int = 191) -> None:
        self.mav = mavlink.MAVLink(None, sysid, compid)
        self.parser = mavlink.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.messages: list = []
        self.transport = None
        self._new = asyncio.Event()

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data, addr) -> None:
        for m in self.parser.parse_buffer(data) or []:
            if not isinstance(m, mavlink.MAVLink_bad_data):
                m.src_port = addr[1]  # vehicles send from the port they are bound to
                self.messages.append(m)
        self._new.set()

    @property
    def port(self) -> int:
        return self.transport.get_extra_info("sockname")[1]

    def send(self, msg, port: int) -> None:
        self.transport.sendto(msg.pack(self.mav), ("127.0.0.1", port))
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes, port: int) -> None:
        self.transport.sendto(data, ("127.0.0.1", port))

    async def wait_for(self, pred, timeout_s: float = 5.0, start: int = 0):
        """First message (from index `start`) matching pred, within a wall-time bound."""
        i = start
        async with asyncio.timeout(timeout_s):
            while True:
                while i < len(self.messages):
                    if pred(self.messages[i]):
                        return self.messages[i]
                    i += 1
                self._new.clear()
                await self._new.wait()

    async def command(self, port: int, target: int, command: int, *params, timeout_s=5.0):
        p = list(params) + [0.0] * (7 - len(params))
        start = len(self.messages)
        self.send(self.mav.command_long_encode(target, 1, command, 0, *p), port)
        ack = await self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command
                                  and m.get_srcSystem() == target, timeout_s, start)
        return ack.result

    def setpoint(self, port: int, target: int, n: float, e: float, d: float,
                 mask: int = 0x0DC7, frame: int = 1) -> None:
        self.send(self.mav.set_position_target_local_ned_encode(
            0, target, 1, frame, mask, 0, 0, 0, n, e, d, 0, 0, 0, 0, 0), port)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


@pytest.fixture
async def mav_client():
    clients = []

    async def make(port: int = 0) -> MavClient:
        loop = asyncio.get_running_loop()
        _, proto = await loop.create_datagram_endpoint(MavClient, local_addr=("127.0.0.1", port))
        clients.append(proto)
        return proto

    yield make
    for c in clients:
        c.close()


@pytest.fixture
def udp_port():
    return free_udp_port
