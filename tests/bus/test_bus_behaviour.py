"""One behaviour suite, run on the in-process bus and on MQTT through real mosquitto."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import AsyncIterator

import aiomqtt
import pytest

from companion.bus import (
    AliveMsg,
    Bus,
    CommandMsg,
    MemoryBus,
    MemoryHub,
    MqttBus,
    MqttSettings,
    PlanMsg,
    StateMsg,
    TargetMsg,
    Topics,
    encode,
)
from companion.errors import BusError

TOPICS = Topics("m1")
WAIT_S = 5.0


def state(sender: str, t_s: float = 10.0, x: float = 0.0) -> StateMsg:
    return StateMsg(sender, 0, t_s, (x, 0.0, 100.0), (20.0, 0.0, 0.0), 0.0, 0.0,
                    "offboard", True, True, 0.0)


class Harness:
    """Makes bus nodes and injects raw payloads, for one bus implementation."""

    def __init__(self, kind: str, clock, port: int | None = None) -> None:
        self.kind = kind
        self.clock = clock
        self.port = port
        self.hub = MemoryHub()

    def make(self, node_id: str, **kw) -> Bus:
        if self.kind == "memory":
            return MemoryBus(self.hub, node_id, TOPICS, clock=self.clock, **kw)
        settings = MqttSettings(port=self.port, keepalive_s=5, op_timeout_s=2.0)
        return MqttBus(node_id, TOPICS, settings, clock=self.clock, **kw)

    async def inject(self, items: list[tuple[str, bytes]]) -> None:
        if self.kind == "memory":
            for topic, payload in items:
                self.hub.inject(topic, payload)
            return
        async with aiomqtt.Client("127.0.0.1", self.port, timeout=2.0) as raw:
            for topic, payload in items:
                await raw.publish(topic, payload, qos=1)


@pytest.fixture(params=["memory", pytest.param("mqtt", marks=pytest.mark.integration)])
def harness(request, clock):
    if request.param == "memory":
        return Harness("memory", clock)
    broker = request.getfixturevalue("mosquitto_broker")
    return Harness("mqtt", clock, broker.port)


async def next_of(it: AsyncIterator, kind: str | None = None, sender: str | None = None):
    """The next message of `kind` (and `sender`) from `it`, within WAIT_S."""
    async with asyncio.timeout(WAIT_S):
        async for msg in it:
            if (kind is None or msg.kind == kind) and (sender is None or msg.sender == sender):
                return msg
    raise AssertionError("bus closed before the message came")


async def test_every_kind_reaches_the_peer_and_not_the_sender(harness):
    async with harness.make("uav1") as a, harness.make("uav2") as b:
        assert a.connected and b.connected
        sent = [
            state("uav1", 10.0, 1.0),
            PlanMsg("uav1", 0, 10.0, (1.0, 0.0, 100.0), (19.0, 1.0, 0.0), 2.0),
            TargetMsg("uav1", 0, 10.0, "observation", (5.0, 5.0, 0.0), None,
                      ((4.0, 0.0, 0.0), (0.0, 4.0, 0.0), (0.0, 0.0, 1.0))),
            CommandMsg("uav1", 0, 10.0, "c1", "hold", 600.0),
        ]
        for m in sent:
            assert await a.publish(m) is True
        it = b.messages()
        got = [await next_of(it, m.kind, "uav1") for m in sent]
        assert [dataclasses.replace(g, seq=0) for g in got] == sent
        assert [g.seq for g in got] == sorted({g.seq for g in got})  # strictly increasing
        assert b.receiver.states["uav1"] == got[0]
        assert a.stats.published == len(sent)
        assert a.stats.delivered <= 1  # only uav2's online: own messages are not echoed
        assert a.stats.dropped.total() == 0 and b.stats.dropped.total() == 0


async def test_peer_sees_online_and_late_joiner_sees_retained_offline(harness):
    async with harness.make("uav2") as b:
        it = b.messages()
        async with harness.make("uav1"):
            msg = await next_of(it, "alive", "uav1")
            assert isinstance(msg, AliveMsg) and msg.status == "online"
        msg = await next_of(it, "alive", "uav1")
        assert msg.status == "offline"
    async with harness.make("uav3") as c:
        msg = await next_of(c.messages(), "alive", "uav1")
        assert msg.status == "offline"  # retained


async def test_garbage_is_dropped_and_counted_and_the_loop_goes_on(harness):
    async with harness.make("uav2") as b:
        good = encode(dataclasses.replace(state("uav1", 10.0, 7.0), seq=5))
        await harness.inject([
            ("swarm/m1/uav/uav1/state", b"\x00\x01garbage"),
            ("swarm/m1/uav/uav1/state", good.replace(b"10.0", b"NaN", 1)),
            ("swarm/m1/uav/uav1/state", good.replace(b'"v":1', b'"v":99')),
            ("swarm/m1/uav/uav9/state", good),  # spoofed: uav1 writing uav9's topic
            ("swarm/m1/uav/uav1/state", good),
            ("swarm/m1/uav/uav1/state", good),  # a repeat
            ("swarm/m1/uav/uav1/state",
             encode(dataclasses.replace(state("uav1", 11.0, 8.0), seq=6))),
        ])
        it = b.messages()
        first = await next_of(it, "state")
        second = await next_of(it, "state")
        assert (first.seq, second.seq) == (5, 6)
        assert first.position_enu_m[0] == 7.0
        assert dict(b.stats.dropped) == {"invalid_json": 1, "non_finite": 1, "version": 1,
                                         "sender_mismatch": 1, "repeat": 1}
        assert b.connected


async def test_expired_command_dropped_live_one_delivered(harness):
    harness.clock.now_s = 50.0
    async with harness.make("gcs") as op, harness.make("uav1") as a:
        await op.publish(CommandMsg("gcs", 0, 30.0, "old", "land", 40.0))
        await op.publish(CommandMsg("gcs", 0, 49.0, "new", "return", 60.0))
        msg = await next_of(a.messages(), "command")
        assert (msg.id, msg.action) == ("new", "return")
        assert a.stats.dropped["expired"] == 1


async def test_publish_outside_the_context_is_dropped_not_raised(harness):
    bus = harness.make("uav1")
    assert bus.connected is False
    assert await bus.publish(state("uav1")) is False
    assert bus.stats.publish_dropped["disconnected"] == 1


async def test_publishing_as_someone_else_is_a_programming_error(harness):
    async with harness.make("uav1") as a:
        with pytest.raises(BusError, match="uav2"):
            await a.publish(state("uav2"))


async def test_messages_end_when_the_bus_closes(harness):
    bus = harness.make("uav1")
    async with bus:
        it = bus.messages()
    async with asyncio.timeout(WAIT_S):
        rest = [m async for m in it]
    assert all(m.kind == "alive" for m in rest)


async def test_slow_consumer_keeps_newest(harness):
    async with harness.make("uav1") as a, harness.make("uav2", max_queue=3) as b:
        for i in range(10):
            await a.publish(state("uav1", 10.0 + i, float(i)))
        async with asyncio.timeout(WAIT_S):  # bounded poll until the last one is in
            while "uav1" not in b.receiver.states or b.receiver.states["uav1"].t_s < 19.0:
                await asyncio.sleep(0.01)
        assert b.receiver.states["uav1"].position_enu_m[0] == 9.0
        assert b.pending() == 3
        assert b.stats.dropped["queue_full"] >= 7
        assert not math.isnan(b.receiver.ages_s(20.0)["uav1"])
