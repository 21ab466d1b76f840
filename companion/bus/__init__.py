"""The state bus (spec/bus.md): one interface, two implementations.

- `MemoryBus` on a `MemoryHub`: in-process, deterministic, the embedded default.
- `MqttBus`: aiomqtt 2.x against a real broker (TCP_NODELAY, Last Will, reconnect).

Both satisfy `Bus`:

    async with bus:                      # connect (alive `online`), close (`offline`)
        await bus.publish(msg)           # False, counted, if it could not be sent
        async for msg in bus.messages(): # decoded, validated, accepted messages only
            ...
    bus.stats, bus.connected, bus.receiver (the team state: latest value wins)

`create_bus("memory://" | "mqtt://host:port", node_id, topics, ...)` makes the one a run
config names. The planner never sees which one it is on. Messages and the codec live in
`companion.bus.messages`, topic configuration in `companion.bus.topics`.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from types import TracebackType
from typing import Protocol, runtime_checkable

from companion.bus.factory import create_bus, parse_bus_url
from companion.bus.memory import MemoryBus, MemoryHub
from companion.bus.messages import (
    SCHEMA_VERSION,
    AliveMsg,
    BusMessageError,
    CommandMsg,
    Message,
    PlanMsg,
    StateMsg,
    TargetMsg,
    decode,
    encode,
    topic_of,
)
from companion.bus.mqtt import MqttBus, MqttSettings, backoff
from companion.bus.receiver import BusStats, Receiver
from companion.bus.topics import KINDS, Topics, TopicSpec


@runtime_checkable
class Bus(Protocol):
    """What the runtime relies on, whichever bus it is given."""

    node_id: str
    topics: Topics
    stats: BusStats
    receiver: Receiver

    @property
    def connected(self) -> bool: ...

    async def __aenter__(self) -> Bus: ...

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    async def publish(self, msg: Message) -> bool: ...

    async def close(self) -> None: ...

    def messages(self) -> AsyncIterator[Message]: ...


__all__ = [
    "KINDS", "SCHEMA_VERSION", "AliveMsg", "Bus", "BusMessageError", "BusStats",
    "CommandMsg", "MemoryBus", "MemoryHub", "Message", "MqttBus", "MqttSettings",
    "PlanMsg", "Receiver", "StateMsg", "TargetMsg", "TopicSpec", "Topics", "backoff",
    "create_bus", "decode", "encode", "parse_bus_url", "topic_of",
]
