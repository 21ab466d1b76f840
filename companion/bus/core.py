"""What every bus implementation shares: stamping outgoing messages and the incoming path.

Outgoing: the node's own sender id is checked and its sequence number assigned, then the
message is encoded (so the in-process bus runs the same codec as MQTT). Incoming: decode
and validate, drop our own echoes, apply the `Receiver` rules, and queue what is accepted
for `messages()`. The queue is bounded: when the consumer falls behind the oldest
message is dropped (counted as `queue_full`), because the newest state is what counts.
"""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import AsyncIterator, Callable, Collection, Iterable
from types import TracebackType

from companion.bus.messages import AliveMsg, BusMessageError, Message, decode, encode, topic_of
from companion.bus.receiver import BusStats, Receiver
from companion.bus.topics import KINDS, Topics, check_name
from companion.errors import BusError

_CLOSED = object()


class BusCore:
    """Base of `MemoryBus` and `MqttBus` (not used on its own)."""

    def __init__(
        self,
        node_id: str,
        topics: Topics,
        *,
        clock: Callable[[], float],
        seq_start: int = 1,
        kinds: Iterable[str] = KINDS,
        max_queue: int = 1024,
        commanders: Collection[str] | None = None,
        vehicles: Collection[str] | None = None,
    ) -> None:
        self.node_id = check_name("bus node id", node_id)
        self.topics = topics
        self.clock = clock
        self.kinds = tuple(kinds)
        for k in self.kinds:
            if k not in KINDS:
                raise BusError(f"cannot subscribe to unknown kind {k!r} (known: {KINDS})")
        if max_queue < 1:
            raise BusError(f"max_queue must be >= 1, got {max_queue}")
        self.max_queue = max_queue
        self.stats = BusStats()
        self.receiver = Receiver(self.stats, commanders=commanders, vehicles=vehicles)
        self._seq = int(seq_start)
        self._queue: asyncio.Queue[object] = asyncio.Queue()
        self._closed = False

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()  # type: ignore[attr-defined]  # each bus defines close()

    # ---- outgoing ----
    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def _stamp(self, msg: Message) -> tuple[str, bytes, int, bool]:
        """(topic, payload, qos, retain) of `msg` with this node's next sequence number."""
        if msg.sender != self.node_id:
            raise BusError(f"bus {self.node_id!r} cannot publish as sender {msg.sender!r}")
        msg = dataclasses.replace(msg, seq=self._next_seq())
        return (topic_of(msg, self.topics), encode(msg), self.topics.qos(msg.kind),
                self.topics.retain(msg.kind))

    def _alive(self, status: str, seq: int) -> tuple[str, bytes]:
        msg = AliveMsg(self.node_id, seq, float(self.clock()), status)
        return self.topics.name("alive", self.node_id), encode(msg)

    # ---- incoming ----
    def _decode(self, topic: str, payload: bytes) -> Message | BusMessageError:
        """The message on `topic`, or the reason it is refused (never raises)."""
        try:
            return decode(topic, payload, self.topics)
        except BusMessageError as err:
            return err

    def _on_payload(self, topic: str, payload: bytes) -> None:
        """Decode, filter and queue one payload (never raises for bad input)."""
        self._on_decoded(self._decode(topic, payload))

    def _on_decoded(self, msg: Message | BusMessageError) -> None:
        """Filter and queue a decoded message; count and log a refused one."""
        self.stats.received += 1
        if isinstance(msg, BusMessageError):
            self.receiver.reject(msg)
            return
        if msg.sender == self.node_id:
            self.stats.own += 1
            return
        if not self.receiver.accept(msg, float(self.clock())):
            return
        if self._queue.qsize() >= self.max_queue:
            self._queue.get_nowait()
            self.stats.count_drop("queue_full", f"oldest queued message (queue {self.max_queue})")
        self.stats.delivered += 1
        self._queue.put_nowait(msg)

    def _close_queue(self) -> None:
        self._closed = True
        self._queue.put_nowait(_CLOSED)

    async def _iterate(self) -> AsyncIterator[Message]:
        while True:
            item = await self._queue.get()
            if item is _CLOSED:
                self._queue.put_nowait(_CLOSED)  # wake any other iterator too
                return
            yield item  # type: ignore[misc]

    def messages(self) -> AsyncIterator[Message]:
        """Accepted messages from the other nodes, in arrival order; ends at close."""
        return self._iterate()

    def pending(self) -> int:
        """How many accepted messages wait in the queue."""
        return self._queue.qsize()
