"""Transports of the vehicle link: MAVSDK-style URLs and thin asyncio byte movers.

Owns `parse_url` (udpin://host:port, udpout://host:port, tcp://host:port,
serial:///dev/ttyX:baud) and one asyncio transport per scheme. They only move bytes:
`send(data)` out, `on_data(data, datagram)` in. UDP uses a DatagramProtocol that drains
the queued datagrams on each wake-up (`DRAIN_MAX`; asyncio reads one) (udpin
learns its peer from the first datagram it receives; udpout sends to a fixed peer),
TCP reconnects with a pure backoff policy, serial uses serial_asyncio_fast.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import socket
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import urlsplit

log = logging.getLogger(__name__)

OnData = Callable[[bytes, bool], None]  # (data, is_datagram)
#: datagrams a UDP transport reads per readiness event beyond asyncio's one (`_drain`)
DRAIN_MAX = 256
MAX_DATAGRAM = 65536
SCHEMES = ("udpin", "udpout", "tcp", "serial")


class UrlError(ValueError):
    """A connection URL that cannot be used (the message names the URL)."""


@dataclass(frozen=True)
class Endpoint:
    scheme: str  # udpin | udpout | tcp | serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """MAVSDK-style connection URL -> Endpoint; UrlError naming the URL when bad."""
    if not isinstance(url, str) or "://" not in url:
        raise UrlError(f"connection URL {url!r}: expected scheme://..., one of "
                       f"{', '.join(s + '://' for s in SCHEMES)}")
    scheme, rest = url.split("://", 1)
    if scheme not in SCHEMES:
        raise UrlError(f"connection URL {url!r}: unknown scheme {scheme!r}; expected one of "
                       f"{', '.join(SCHEMES)}")
    if scheme == "serial":
        device, sep, baud_s = rest.rpartition(":")
        if not sep or not device.startswith("/"):
            raise UrlError(f"connection URL {url!r}: expected serial:///dev/ttyX:baud")
        try:
            baud = int(baud_s)
        except ValueError:
            raise UrlError(f"connection URL {url!r}: baud {baud_s!r} is not an integer") from None
        if baud <= 0:
            raise UrlError(f"connection URL {url!r}: baud must be positive")
        return Endpoint("serial", device=device, baud=baud)
    try:
        parts = urlsplit(f"{scheme}://{rest}")
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise UrlError(f"connection URL {url!r}: {exc}") from None
    if parts.path not in ("", "/") or parts.query:
        raise UrlError(f"connection URL {url!r}: unexpected path or query")
    lowest = 0 if scheme == "udpin" else 1  # udpin port 0: an ephemeral port (tests)
    if port is None or not (lowest <= port <= 65535):
        raise UrlError(f"connection URL {url!r}: a port {lowest}-65535 is required")
    if not host:
        if scheme == "udpin":
            host = "0.0.0.0"
        else:
            raise UrlError(f"connection URL {url!r}: a host is required for {scheme}")
    return Endpoint(scheme, host=host, port=port)


def backoff_s(attempt: int, base_s: float = 0.2, cap_s: float = 5.0,
              jitter: float = 0.0) -> float:
    """Reconnect delay for attempt n >= 0: exponential, capped, plus a jitter fraction."""
    return min(cap_s, base_s * 2 ** max(0, attempt)) * (1.0 + jitter)


class Transport:
    """Base: `await open()`, `send(bytes)`, `await close()`; inbound via `on_data`."""

    datagram = False

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        self.endpoint = endpoint
        self.on_data = on_data
        self.bytes_out = 0
        self.bytes_in = 0
        self.dropped_out = 0  # sends with nowhere to go (no peer, disconnected)

    async def open(self) -> None:
        raise NotImplementedError

    def send(self, data: bytes) -> bool:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError

    @property
    def connected(self) -> bool:
        return False

    def confirm_peer(self) -> None:
        """Stream and fixed-peer transports have nothing to learn."""


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr) -> None:
        self.owner._received(data, addr)
        self.owner._drain()

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable etc.
        log.debug("udp %s: %s", self.owner.endpoint, exc)


class UdpTransport(Transport):
    """udpin: bind host:port, reply to the first peer heard. udpout: send to host:port."""

    datagram = True

    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        super().__init__(endpoint, on_data)
        self._tr: asyncio.DatagramTransport | None = None
        self._sock: socket.socket | None = None
        self.peer: tuple[str, int] | None = None
        self.other_peers = 0  # datagrams from addresses other than the learned peer
        # udpin: when True the peer is learned only via confirm_peer() (the owner checks
        # the datagram first, e.g. its MAVLink sysid), so a spoofer cannot claim it
        self.confirm_peers = False
        self.last_addr: tuple[str, int] | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        infos = await loop.getaddrinfo(ep.host, ep.port, type=socket.SOCK_DGRAM)
        if not infos:
            raise OSError(f"udp {ep}: no address for {ep.host!r}")
        family, _, proto, _, addr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM, proto)
        try:
            sock.setblocking(False)
            if ep.scheme == "udpin":
                sock.bind(addr)
            else:
                sock.connect(addr)
                self.peer = (ep.host, ep.port)
            self._tr, _ = await loop.create_datagram_endpoint(lambda: _UdpProtocol(self),
                                                              sock=sock)
        except BaseException:
            sock.close()
            raise
        self._sock = sock

    def _drain(self) -> None:
        """Read the datagrams already queued (at most DRAIN_MAX), after the one asyncio
        handed over: its datagram transport reads one per readiness event, so a busy loop
        (4 × mission speed, five vehicles) fell seconds behind its vehicles while every
        timer ran on time (docs/runtime.md, "Telemetry age")."""
        sock = self._sock
        for _ in range(DRAIN_MAX):
            if sock is None or self._tr is None:
                return
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:   # ICMP unreachable on a connected socket, closed, …
                log.debug("udp %s: %s", self.endpoint, exc)
                return
            self._received(data, addr)

    @property
    def local_address(self) -> tuple[str, int]:
        assert self._tr is not None
        return self._tr.get_extra_info("sockname")[:2]

    def _received(self, data: bytes, addr) -> None:
        self.last_addr = (addr[0], addr[1])
        if self.peer is None and not self.confirm_peers:
            self.peer = self.last_addr
        elif self.peer is not None and self.last_addr != self.peer \
                and self.endpoint.scheme == "udpin":
            self.other_peers += 1
        self.bytes_in += len(data)
        self.on_data(data, True)

    def confirm_peer(self) -> None:
        """Adopt the sender of the datagram being handled as the peer (udpin, once)."""
        if self.peer is None and self.last_addr is not None:
            self.peer = self.last_addr

    def send(self, data: bytes) -> bool:
        if self._tr is None or self.peer is None:
            self.dropped_out += 1
            return False
        if self.endpoint.scheme == "udpin":
            self._tr.sendto(data, self.peer)
        else:
            self._tr.sendto(data)
        self.bytes_out += len(data)
        return True

    @property
    def connected(self) -> bool:
        return self._tr is not None and self.peer is not None

    async def close(self) -> None:
        if self._tr is not None:
            self._tr.close()
            self._tr = None
        self._sock = None


class _StreamProtocol(asyncio.Protocol):
    def __init__(self, owner: _StreamTransport) -> None:
        self.owner = owner

    def connection_made(self, transport) -> None:
        self.owner._tr = transport

    def data_received(self, data: bytes) -> None:
        self.owner.bytes_in += len(data)
        self.owner.on_data(data, False)

    def connection_lost(self, exc) -> None:
        self.owner._tr = None
        self.owner._lost.set()


class _StreamTransport(Transport):
    def __init__(self, endpoint: Endpoint, on_data: OnData) -> None:
        super().__init__(endpoint, on_data)
        self._tr: asyncio.Transport | None = None
        self._lost = asyncio.Event()

    def send(self, data: bytes) -> bool:
        if self._tr is None or self._tr.is_closing():
            self.dropped_out += 1
            return False
        self._tr.write(data)
        self.bytes_out += len(data)
        return True

    @property
    def connected(self) -> bool:
        return self._tr is not None and not self._tr.is_closing()


class TcpTransport(_StreamTransport):
    """TCP client; a background task reconnects with capped exponential backoff."""

    def __init__(self, endpoint: Endpoint, on_data: OnData, *, connect_timeout_s: float = 3.0,
                 rng: random.Random | None = None) -> None:
        super().__init__(endpoint, on_data)
        self.connect_timeout_s = connect_timeout_s
        self.reconnects = 0
        self._task: asyncio.Task | None = None
        self._rng = rng or random.Random(0)

    async def _connect_once(self) -> None:
        loop = asyncio.get_running_loop()
        async with asyncio.timeout(self.connect_timeout_s):
            await loop.create_connection(lambda: _StreamProtocol(self),
                                         self.endpoint.host, self.endpoint.port)
        self._lost.clear()

    async def open(self) -> None:
        await self._connect_once()  # the first connection must work: a config error else
        self._task = asyncio.create_task(self._keep(), name=f"tcp-reconnect {self.endpoint}")

    async def _keep(self) -> None:
        while True:
            await self._lost.wait()
            attempt = 0
            while True:
                await asyncio.sleep(backoff_s(attempt, jitter=self._rng.random() * 0.2))
                try:
                    await self._connect_once()
                    self.reconnects += 1
                    break
                except (OSError, TimeoutError) as exc:
                    log.info("tcp %s: reconnect failed: %s", self.endpoint, exc)
                    attempt += 1

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        if self._tr is not None:
            self._tr.close()
            self._tr = None


class SerialTransport(_StreamTransport):
    """A serial port through serial_asyncio_fast."""

    async def open(self) -> None:
        import serial_asyncio_fast

        loop = asyncio.get_running_loop()
        await serial_asyncio_fast.create_serial_connection(
            loop, lambda: _StreamProtocol(self), self.endpoint.device,
            baudrate=self.endpoint.baud)

    async def close(self) -> None:
        if self._tr is not None:
            self._tr.close()
            self._tr = None


def create_transport(endpoint: Endpoint | str, on_data: OnData) -> Transport:
    ep = parse_url(endpoint) if isinstance(endpoint, str) else endpoint
    if ep.scheme in ("udpin", "udpout"):
        return UdpTransport(ep, on_data)
    if ep.scheme == "tcp":
        return TcpTransport(ep, on_data)
    return SerialTransport(ep, on_data)
