"""The in-process bus: the embedded default. Deterministic, no broker, no threads.

A `MemoryHub` stands for the broker: it keeps retained messages and hands every publish,
synchronously and in order, to each attached `MemoryBus` whose subscriptions match
(MQTT filter rules). Payloads go through the real codec, so a node on the hub sees
exactly what it would see over MQTT: own echoes filtered, bad payloads dropped and
counted. `MemoryBus.abort()` stands for a crashed process (its Last Will is published);
`MemoryHub.inject(topic, payload)` puts raw bytes on the bus (fault tests).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Iterable

from companion.bus.core import BusCore
from companion.bus.messages import BusMessageError, Message
from companion.bus.topics import KINDS, Topics, topic_matches
from companion.errors import BusError


class MemoryHub:
    """The in-process broker shared by the `MemoryBus` nodes of one process."""

    def __init__(self) -> None:
        self._nodes: list[MemoryBus] = []
        self.retained: dict[str, bytes] = {}

    def publish(self, topic: str, payload: bytes, retain: bool = False) -> None:
        """Deliver `payload` to every matching node now (and keep it if `retain`)."""
        if retain:
            if payload:
                self.retained[topic] = payload
            else:
                self.retained.pop(topic, None)
        # decoded once per Topics, not once per node (messages are immutable): a team of
        # ten in one process spent most of a tick decoding the same state nine times
        decoded: dict[Topics, Message | BusMessageError] = {}
        for node in list(self._nodes):
            if node._wants(topic):
                if node.topics not in decoded:
                    decoded[node.topics] = node._decode(topic, payload)
                node._on_decoded(decoded[node.topics])

    inject = publish

    def _attach(self, node: MemoryBus) -> None:
        if node in self._nodes:
            raise BusError(f"memory bus node {node.node_id!r} is already attached")
        self._nodes.append(node)
        for topic, payload in list(self.retained.items()):
            if node._wants(topic):
                node._on_payload(topic, payload)

    def _detach(self, node: MemoryBus) -> None:
        if node in self._nodes:
            self._nodes.remove(node)


class MemoryBus(BusCore):
    """One node on a `MemoryHub`; the same async interface as `MqttBus`."""

    def __init__(
        self,
        hub: MemoryHub,
        node_id: str,
        topics: Topics,
        *,
        clock: Callable[[], float] = time.monotonic,
        seq_start: int = 0,
        kinds: Iterable[str] = KINDS,
        max_queue: int = 1024,
        commanders: Collection[str] | None = None,
        vehicles: Collection[str] | None = None,
    ) -> None:
        super().__init__(node_id, topics, clock=clock, seq_start=seq_start, kinds=kinds,
                         max_queue=max_queue, commanders=commanders, vehicles=vehicles)
        self.hub = hub
        self._filters = [f for f, _ in topics.filters(self.kinds)]
        self._connected = False
        self._will: tuple[str, bytes] | None = None

    @property
    def connected(self) -> bool:
        return self._connected

    def _wants(self, topic: str) -> bool:
        return any(topic_matches(f, topic) for f in self._filters)

    async def __aenter__(self) -> MemoryBus:
        if self._closed:
            raise BusError(f"memory bus {self.node_id!r} was closed; make a new one")
        online_seq = self._next_seq()
        self._will = self._alive("offline", self._next_seq())
        self.hub._attach(self)
        self._connected = True
        self.stats.connects += 1
        self.hub.publish(*self._alive("online", online_seq), retain=True)
        return self

    async def close(self) -> None:
        """Publish a retained `offline`, leave the hub, end `messages()`."""
        if self._connected:
            self.hub.publish(*self._alive("offline", self._next_seq()), retain=True)
            self._disconnect()

    def abort(self) -> None:
        """Vanish like a killed process: the hub publishes this node's Last Will."""
        if self._connected:
            will = self._will
            self._disconnect()
            if will is not None:
                self.hub.publish(*will, retain=True)

    def _disconnect(self) -> None:
        self.hub._detach(self)
        self._connected = False
        self._close_queue()

    async def publish(self, msg: Message) -> bool:
        """Hand `msg` to the hub; False (counted, not raised) if this node is not attached."""
        topic, payload, _qos, retain = self._stamp(msg)
        if not self._connected:
            self.stats.publish_dropped["disconnected"] += 1
            return False
        self.stats.published += 1
        self.hub.publish(topic, payload, retain)
        return True
