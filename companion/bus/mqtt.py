"""The MQTT bus on aiomqtt 2.x: one connection per node, kept up by a supervisor task.

- TCP_NODELAY on the client socket (aiomqtt's `socket_options`, applied right after the
  TCP connect); the broker needs `set_tcp_nodelay true` too (spec/bus.md, Latency).
- Last Will: a retained `offline` on the node's alive topic; a retained `online` is
  published on every connect and a retained `offline` on clean exit.
- aiomqtt does not reconnect: `_run()` reconnects with capped exponential backoff and
  jitter (`backoff()`, a pure policy), re-subscribes and republishes `online`.
- Every wait is bounded (`op_timeout_s` for subscribe / publish / disconnect, paho's 5 s
  TCP connect timeout, `first_connect_timeout_s` on entry).
- While disconnected, `publish()` drops the message and counts it
  (`stats.publish_dropped["disconnected"]`) instead of raising or queueing: state is
  "latest value wins", so a stale queued state would only mislead, and `alive` is
  republished on reconnect anyway.
- Writes go out in the `publish()` call itself (`_write_eagerly`), as paho does on its
  own, instead of aiomqtt's hop through `add_writer` (measured: −0.4 ms p50 one way).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import threading
import time
import uuid
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass

import aiomqtt
import numpy as np

from companion.bus.core import BusCore
from companion.bus.messages import Message
from companion.bus.topics import KINDS, Topics
from companion.errors import BusError

log = logging.getLogger("companion.bus.mqtt")


def _write_eagerly(client: aiomqtt.Client) -> None:
    """Send a queued packet at once from the event loop's thread.

    aiomqtt registers a writer through `call_soon_threadsafe` for every packet, so a
    publish leaves one or two loop iterations later (0.5 ms p50 after an idle 50 ms on
    this machine, bench_bus). paho writes at once itself when no external loop is
    registered and it is not inside a callback; this restores that: from the loop's
    thread and outside a paho callback, `loop_write()` now; whatever is left (a full
    socket buffer) or any other thread (aiomqtt connects in an executor) goes to
    aiomqtt's writer as before. Uses paho's `_in_callback_mutex` (paho 2.x); when the
    attributes are missing the client is left as it is.
    """
    paho = getattr(client, "_client", None)
    in_callback = getattr(paho, "_in_callback_mutex", None)
    fallback = getattr(paho, "on_socket_register_write", None)
    if paho is None or in_callback is None or fallback is None:
        return
    loop_thread = threading.get_ident()

    def register_write(c, userdata, sock) -> None:  # noqa: ANN001 - paho's signature
        if threading.get_ident() == loop_thread and in_callback.acquire(blocking=False):
            in_callback.release()
            c.loop_write()
            if not c.want_write():
                return  # all sent; loop_write has unregistered the write interest
        fallback(c, userdata, sock)

    paho.on_socket_register_write = register_write


def backoff(attempt: int, rng: np.random.Generator, *, base_s: float = 0.1,
            cap_s: float = 5.0) -> float:
    """Seconds to wait before reconnect attempt `attempt` (0-based).

    Capped exponential with "equal jitter": uniform in [d/2, d] with
    d = min(cap_s, base_s * 2**attempt), so waits never collapse to zero and never pass
    `cap_s`, and nodes that lost the broker together do not return together.
    """
    if attempt < 0:
        raise ValueError(f"backoff attempt must be >= 0, got {attempt}")
    if not (0.0 < base_s <= cap_s):
        raise ValueError(f"backoff needs 0 < base_s <= cap_s, got {base_s}, {cap_s}")
    d = min(cap_s, base_s * 2.0 ** min(attempt, 64))
    return float(rng.uniform(0.5 * d, d))


@dataclass(frozen=True)
class MqttSettings:
    """Connection settings of an `MqttBus` (seconds; `keepalive_s` is whole seconds)."""

    host: str = "127.0.0.1"
    port: int = 1883
    username: str | None = None
    password: str | None = None
    keepalive_s: int = 10
    tcp_nodelay: bool = True
    op_timeout_s: float = 2.0
    first_connect_timeout_s: float | None = 5.0
    backoff_base_s: float = 0.1
    backoff_cap_s: float = 5.0

    @property
    def url(self) -> str:
        return f"mqtt://{self.host}:{self.port}"


class MqttBus(BusCore):
    """A bus node on an MQTT broker; the same async interface as `MemoryBus`."""

    def __init__(
        self,
        node_id: str,
        topics: Topics,
        settings: MqttSettings | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        rng: np.random.Generator | None = None,
        seq_start: int | None = None,
        kinds: Iterable[str] = KINDS,
        max_queue: int = 1024,
        commanders: Collection[str] | None = None,
        vehicles: Collection[str] | None = None,
    ) -> None:
        # Wall-clock microseconds: a restarted process starts above its previous run.
        start = time.time_ns() // 1000 if seq_start is None else seq_start
        super().__init__(node_id, topics, clock=clock, seq_start=start, kinds=kinds,
                         max_queue=max_queue, commanders=commanders, vehicles=vehicles)
        self.settings = settings or MqttSettings()
        s = self.settings
        if s.keepalive_s < 1 or s.op_timeout_s <= 0:
            raise BusError(f"{s.url}: keepalive_s must be >= 1 and op_timeout_s > 0")
        self.rng = rng if rng is not None else np.random.default_rng()
        self._client: aiomqtt.Client | None = None
        self._connected = False
        self._attempt = 0
        self._task: asyncio.Task[None] | None = None
        self._stop = asyncio.Event()
        self._up = asyncio.Event()
        self.last_error = ""

    @property
    def connected(self) -> bool:
        return self._connected

    async def __aenter__(self) -> MqttBus:
        if self._task is not None or self._closed:
            raise BusError(f"mqtt bus {self.node_id!r} cannot be entered twice")
        self._task = asyncio.create_task(self._run(), name=f"bus-mqtt-{self.node_id}")
        t = self.settings.first_connect_timeout_s
        if t is not None:
            try:
                async with asyncio.timeout(t):
                    await self._up.wait()
            except TimeoutError:
                await self.close()
                raise BusError(f"{self.settings.url}: no connection within {t} s "
                               f"({self.last_error or 'no answer'})") from None
        return self

    async def wait_connected(self, timeout_s: float) -> bool:
        """Wait (bounded) until connected; True if it is."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(timeout_s):
                while not self._connected:
                    self._up.clear()
                    await self._up.wait()
        return self._connected

    async def close(self) -> None:
        """Publish a retained `offline` (bounded), disconnect cleanly, end `messages()`."""
        if self._task is None:
            return
        client = self._client
        if client is not None and self._connected:
            topic, payload = self._alive("offline", self._next_seq())
            try:
                await client.publish(topic, payload, qos=1, retain=True,
                                     timeout=self.settings.op_timeout_s)
            except aiomqtt.MqttError as err:
                log.warning("bus %s: could not publish offline on exit: %s", self.node_id, err)
        self._stop.set()
        task, self._task = self._task, None
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, TimeoutError):
            async with asyncio.timeout(self.settings.op_timeout_s + 1.0):
                await task
        self._connected = False
        if not self._closed:
            self._close_queue()

    async def publish(self, msg: Message) -> bool:
        """Send `msg`; False (counted, never raised) if disconnected or the send failed."""
        topic, payload, qos, retain = self._stamp(msg)
        client = self._client
        if client is None or not self._connected:
            self.stats.publish_dropped["disconnected"] += 1
            return False
        try:
            await client.publish(topic, payload, qos=qos, retain=retain,
                                 timeout=self.settings.op_timeout_s)
        except aiomqtt.MqttError as err:
            self.stats.publish_dropped["error"] += 1
            log.debug("bus %s: publish on %s failed: %s", self.node_id, topic, err)
            return False
        self.stats.published += 1
        return True

    # ---- the supervisor ----
    async def _run(self) -> None:
        """Connect, serve, and on any loss reconnect after `backoff()`; ends on close."""
        s = self.settings
        while not self._stop.is_set():
            try:
                await self._session()
            except asyncio.CancelledError:
                raise
            except Exception as err:  # noqa: BLE001 - any failure means: reconnect
                self.last_error = f"{type(err).__name__}: {err}"
                log.warning("bus %s: %s: %s", self.node_id, s.url, self.last_error)
            finally:
                self._connected = False
                self._client = None
            if self._stop.is_set():
                break
            delay = backoff(self._attempt, self.rng, base_s=s.backoff_base_s,
                            cap_s=s.backoff_cap_s)
            self._attempt += 1
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(delay):
                    await self._stop.wait()

    def _socket_options(self) -> tuple[tuple[int, int, int], ...]:
        return ((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1 if self.settings.tcp_nodelay else 0),)

    async def _session(self) -> None:
        s = self.settings
        online_seq = self._next_seq()
        will_topic, will_payload = self._alive("offline", self._next_seq())
        alive_qos = self.topics.qos("alive")
        client = aiomqtt.Client(
            s.host, s.port, username=s.username, password=s.password,
            identifier=f"{self.node_id}-{uuid.uuid4().hex[:8]}",
            will=aiomqtt.Will(will_topic, will_payload, qos=alive_qos, retain=True),
            keepalive=s.keepalive_s, timeout=s.op_timeout_s, clean_session=True,
            socket_options=self._socket_options(),
            queue_type=self._direct_queue(),
        )
        _write_eagerly(client)
        async with client:
            self._client = client
            for topic_filter, qos in self.topics.filters(self.kinds):
                await client.subscribe(topic_filter, qos, timeout=s.op_timeout_s)
            topic, payload = self._alive("online", online_seq)
            await client.publish(topic, payload, qos=alive_qos, retain=True,
                                 timeout=s.op_timeout_s)
            if self.stats.connects:
                self.stats.reconnects += 1
            self.stats.connects += 1
            self._attempt = 0
            self._connected = True
            self._up.set()
            log.info("bus %s: connected to %s", self.node_id, s.url)
            # Messages are handled in paho's on_message callback (see _direct_queue), so
            # this iterator never yields: it ends, raising MqttError, on disconnection.
            async for _ in client.messages:
                pass

    def _direct_queue(self) -> type[asyncio.Queue[aiomqtt.Message]]:
        """A `queue_type` for aiomqtt whose `put_nowait` handles the message at once.

        aiomqtt's own iterator costs a task and an `asyncio.wait` per message; handling
        each message in the callback that received it keeps the fan-out latency down.
        """
        bus = self

        class _Deliver(asyncio.Queue):  # type: ignore[type-arg]
            def put_nowait(self, item: aiomqtt.Message) -> None:
                bus._on_message(item)

        return _Deliver

    def _on_message(self, m: aiomqtt.Message) -> None:
        payload = m.payload
        if isinstance(payload, str):
            payload = payload.encode()
        elif not isinstance(payload, bytes | bytearray):
            payload = b""
        try:
            self._on_payload(m.topic.value, bytes(payload))
        except Exception as err:  # noqa: BLE001 - a bug here must not drop the link
            self.stats.count_drop("internal_error", f"message on {m.topic.value!r}: {err!r}")
