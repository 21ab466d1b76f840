"""Bytes in and out for the emulated vehicles: pymavlink codec and the UDP endpoint.

`Codec` wraps pymavlink's generated `MAVLink` class as a codec only (it owns the sequence
number and, when configured, MAVLink 2 signing): it encodes message specs as MAVLink 2
frames and decodes one datagram at a time, counting malformed frames (bad CRC, truncated,
bad prefix) and unknown message ids instead of raising. `UdpEndpoint` is an asyncio
DatagramProtocol bound to a fixed port that sends to fixed remotes and to learned peers
(peers expire after `peer_timeout_s` of silence) and reads every queued datagram on a
wake-up (`drain`; asyncio reads one); `SerialEndpoint` is the same over a
serial port (pyserial-asyncio-fast). No blocking `mavutil` connection.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

log = logging.getLogger(__name__)
Address = tuple[str, int]


# with signing required, these are dropped unless correctly signed
SIGNED_ONLY = frozenset({
    mavlink.MAVLINK_MSG_ID_COMMAND_LONG, mavlink.MAVLINK_MSG_ID_COMMAND_INT,
    mavlink.MAVLINK_MSG_ID_SET_MODE, mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, mavlink.MAVLINK_MSG_ID_PARAM_SET,
})


def _allow_unsigned(mav, msgid: int) -> bool:
    return msgid not in SIGNED_ONLY


@dataclass
class Decoded:
    messages: list
    malformed: int = 0
    unknown: int = 0
    mavlink1: int = 0
    unsigned: int = 0


class Codec:
    """MAVLink 2 encoder / tolerant decoder for one vehicle (sysid, compid)."""

    def __init__(self, sysid: int, compid: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
                 signing_key: bytes | None = None) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.signing_required = signing_key is not None
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError(f"signing key must be 32 bytes, got {len(signing_key)}")
            s = self.mav.signing
            s.secret_key = signing_key
            s.sign_outgoing = True
            s.link_id = 0
            s.allow_unsigned_callback = _allow_unsigned
            s.timestamp = int((time.time() - 1420070400) * 100_000)  # 10 us since 2015

    def encode(self, spec: tuple[str, dict]) -> bytes:
        name, fields = spec
        msg = getattr(self.mav, name + "_encode")(**fields)
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(buf)

    def decode(self, data: bytes, stream: bool = False) -> Decoded:
        """All frames of one datagram; leftovers of a truncated frame are counted, dropped.

        With `stream` (a serial byte stream) a partial frame at the end is kept for the
        next chunk instead.
        """
        mav = self.mav
        if not stream:
            mav.buf = bytearray()  # each datagram stands alone: no partial frame carries over
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        out = Decoded([])
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception as err:  # pymavlink raises on a few malformed headers
            log.debug("decode error: %s", err)
            out.malformed += 1
            msgs = []
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                if "signature" in str(m.reason):
                    out.unsigned += 1
                else:
                    out.malformed += 1
            elif isinstance(m, mavlink.MAVLink_unknown):
                out.unknown += 1
            else:
                buf = m.get_msgbuf()
                if buf and buf[0] == mavlink.PROTOCOL_MARKER_V1:
                    out.mavlink1 += 1
                out.messages.append(m)
        if stream:
            return out
        if mav.buf_len() > 0:
            out.malformed += 1  # a truncated frame at the end of the datagram
        mav.buf = bytearray()
        mav.buf_index = 0
        return out


#: datagrams an endpoint reads per wake-up beyond asyncio's one (`UdpEndpoint.drain`)
DRAIN_MAX = 256


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpEndpoint) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr) -> None:
        self.owner.on_datagram(data, (addr[0], addr[1]))
        self.owner.drain()

    def error_received(self, exc: Exception) -> None:
        self.owner.send_errors += 1


class UdpEndpoint:
    """One vehicle's UDP socket: fixed remotes plus learned peers."""

    stream = False

    def __init__(self, remotes: tuple[Address, ...], on_datagram: Callable[[bytes, Address], None],
                 peer_timeout_s: float = 10.0) -> None:
        self.remotes = tuple(remotes)
        self.peers: dict[Address, float] = {}
        self.peer_timeout_s = peer_timeout_s
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None
        self.send_errors = 0
        self.local: Address | None = None
        self._sock: socket.socket | None = None

    async def open(self, host: str, port: int) -> Address:
        loop = asyncio.get_running_loop()
        infos = await loop.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
        if not infos:
            raise OSError(f"udp {host}:{port}: no address")
        family, _, proto, _, addr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM, proto)
        try:
            sock.setblocking(False)
            sock.bind(addr)
            transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(self),
                                                               sock=sock)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self.transport = transport  # type: ignore[assignment]
        name = transport.get_extra_info("sockname")
        self.local = (name[0], name[1])
        return self.local

    def drain(self) -> None:
        """Read the datagrams already queued (at most DRAIN_MAX) after the one asyncio
        handed over: its datagram transport reads one per wake-up, and a burst (a GCS
        listing every parameter, setpoints of a busy companion) would queue behind it."""
        for _ in range(DRAIN_MAX):
            sock = self._sock
            if sock is None or self.transport is None or self.transport.is_closing():
                return
            try:
                data, addr = sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.send_errors += 1   # ICMP unreachable reported on the next read
                return
            self.on_datagram(data, (addr[0], addr[1]))

    def learn(self, addr: Address, now_s: float) -> None:
        if addr not in self.remotes:
            self.peers[addr] = now_s

    def expire(self, now_s: float) -> None:
        for addr in [a for a, t in self.peers.items() if now_s - t > self.peer_timeout_s]:
            del self.peers[addr]

    def send(self, buf: bytes) -> int:
        """Send to every remote and live peer; returns the number of datagrams sent."""
        if self.transport is None or self.transport.is_closing():
            return 0
        n = 0
        for addr in self.remotes:
            try:
                self.transport.sendto(buf, addr)
                n += 1
            except OSError:
                self.send_errors += 1
        for addr in self.peers:
            try:
                self.transport.sendto(buf, addr)
                n += 1
            except OSError:
                self.send_errors += 1
        return n

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


class _SerialProtocol(asyncio.Protocol):
    def __init__(self, owner: SerialEndpoint) -> None:
        self.owner = owner

    def data_received(self, data: bytes) -> None:
        self.owner.on_bytes(data, (self.owner.device, 0))


class SerialEndpoint:
    """A serial port (`/dev/ttyX:baud`) via pyserial-asyncio-fast; same surface as UDP."""

    stream = True

    def __init__(self, url: str, on_bytes: Callable[[bytes, Address], None]) -> None:
        device, _, baud = url.rpartition(":")
        if not device or not baud.isdigit():
            raise ValueError(f"serial endpoint wants /dev/ttyX:baud, got {url!r}")
        self.device, self.baud = device, int(baud)
        self.on_bytes = on_bytes
        self.remotes: tuple[Address, ...] = ()
        self.peers: dict[Address, float] = {}
        self.transport: asyncio.Transport | None = None
        self.send_errors = 0
        self.local: Address | None = None

    async def open(self, host: str = "", port: int = 0) -> Address:
        import serial_asyncio_fast

        loop = asyncio.get_running_loop()
        self.transport, _ = await serial_asyncio_fast.create_serial_connection(
            loop, lambda: _SerialProtocol(self), self.device, baudrate=self.baud)
        self.local = (self.device, 0)
        return self.local

    def learn(self, addr: Address, now_s: float) -> None:
        pass

    def expire(self, now_s: float) -> None:
        pass

    def send(self, buf: bytes) -> int:
        if self.transport is None or self.transport.is_closing():
            return 0
        self.transport.write(buf)
        return 1

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
