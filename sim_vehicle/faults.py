"""Link faults for the emulated vehicles: a wrapper around a transport, not logic flags.

`FaultyEndpoint(inner, faults, rng)` has the surface of `UdpEndpoint` / `SerialEndpoint`
and applies `LinkFaults` (seeded random loss in and out, duplication, a fixed delay of
outgoing datagrams in wall seconds, or a silent link) to whatever goes through it.
`SimVehicle.set_faults(faults)` installs or removes one on a running vehicle, e.g. to
test how a companion reacts to a vehicle that goes quiet.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LinkFaults:
    drop_in: float = 0.0  # probability an incoming datagram is lost
    drop_out: float = 0.0  # probability an outgoing datagram is lost
    duplicate_out: float = 0.0  # probability an outgoing datagram is sent twice
    delay_out_s: float = 0.0  # wall seconds added to every outgoing datagram
    silent: bool = False  # nothing in, nothing out

    def __post_init__(self) -> None:
        for name in ("drop_in", "drop_out", "duplicate_out"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"LinkFaults.{name}: a probability in [0, 1], got {p!r}")
        if not self.delay_out_s >= 0.0:
            raise ValueError(f"LinkFaults.delay_out_s: >= 0, got {self.delay_out_s!r}")


class FaultyEndpoint:
    """Wraps an endpoint; counts what it dropped (`dropped_in`, `dropped_out`)."""

    def __init__(self, inner, faults: LinkFaults, rng: np.random.Generator) -> None:
        self.inner = inner
        self.faults = faults
        self.rng = rng
        self.dropped_in = 0
        self.dropped_out = 0
        self._hook = "on_bytes" if hasattr(inner, "on_bytes") else "on_datagram"
        self._deliver = getattr(inner, self._hook)
        setattr(inner, self._hook, self._incoming)

    # the inner endpoint's surface
    stream = property(lambda self: self.inner.stream)
    local = property(lambda self: self.inner.local)
    remotes = property(lambda self: self.inner.remotes)
    peers = property(lambda self: self.inner.peers)
    send_errors = property(lambda self: self.inner.send_errors)

    async def open(self, host: str, port: int):
        return await self.inner.open(host, port)

    def learn(self, addr, now_s: float) -> None:
        self.inner.learn(addr, now_s)

    def expire(self, now_s: float) -> None:
        self.inner.expire(now_s)

    def close(self) -> None:
        self.inner.close()

    def unwrap(self):
        """Remove the faults: the inner endpoint delivers directly again."""
        setattr(self.inner, self._hook, self._deliver)
        return self.inner

    def _incoming(self, data: bytes, addr) -> None:
        f = self.faults
        if f.silent or (f.drop_in and self.rng.random() < f.drop_in):
            self.dropped_in += 1
            return
        self._deliver(data, addr)

    def send(self, buf: bytes) -> int:
        f = self.faults
        if f.silent or (f.drop_out and self.rng.random() < f.drop_out):
            self.dropped_out += 1
            return 0
        copies = 2 if f.duplicate_out and self.rng.random() < f.duplicate_out else 1
        if f.delay_out_s > 0.0:
            loop = asyncio.get_running_loop()
            for _ in range(copies):
                loop.call_later(f.delay_out_s, self.inner.send, buf)
            return copies
        return sum(self.inner.send(buf) for _ in range(copies))
