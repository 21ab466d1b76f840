"""In-process bus specifics: the crash will, determinism, the shared Protocol, drop logs."""

from __future__ import annotations

import logging

from companion.bus import Bus, MemoryBus, MemoryHub, MqttBus, StateMsg, Topics

T = Topics("m1")


def state(sender: str, t_s: float) -> StateMsg:
    return StateMsg(sender, 0, t_s, (t_s, 0.0, 100.0), (20.0, 0.0, 0.0), 0.0, 0.0,
                    "offboard", True, True, 0.0)


async def test_abort_publishes_the_last_will_retained(clock):
    hub = MemoryHub()
    async with MemoryBus(hub, "uav2", T, clock=clock) as b:
        a = MemoryBus(hub, "uav1", T, clock=clock)
        await a.__aenter__()
        assert b.receiver.alive["uav1"] == "online"
        a.abort()
        assert b.receiver.alive["uav1"] == "offline"
        assert a.connected is False
        assert await a.publish(state("uav1", 1.0)) is False
    async with MemoryBus(hub, "uav3", T, clock=clock) as c:
        assert c.receiver.alive == {"uav1": "offline", "uav2": "offline"}


async def _run_once(clock) -> list[tuple[str, int, float]]:
    hub = MemoryHub()
    out = []
    async with MemoryBus(hub, "uav1", T, clock=clock) as a, \
            MemoryBus(hub, "uav2", T, clock=clock) as b:
        for i in range(5):
            await a.publish(state("uav1", float(i)))
            await b.publish(state("uav2", float(i)))
        while b.pending():
            m = await anext(b.messages())
            out.append((m.kind, m.seq, m.t_s))
    return out


async def test_memory_bus_is_deterministic(clock):
    first = await _run_once(clock)
    assert first == await _run_once(clock)
    assert [k for k, _, _ in first] == ["alive"] + ["state"] * 5


def test_both_buses_satisfy_the_protocol(clock):
    assert isinstance(MemoryBus(MemoryHub(), "uav1", T, clock=clock), Bus)
    assert isinstance(MqttBus("uav1", T, clock=clock), Bus)


async def test_drops_are_logged_with_reason(clock, caplog):
    hub = MemoryHub()
    with caplog.at_level(logging.WARNING, logger="companion.bus"):
        async with MemoryBus(hub, "uav2", T, clock=clock) as b:
            hub.inject("swarm/m1/uav/uav1/state", b"{{{")
    assert b.stats.dropped["invalid_json"] == 1
    assert any("invalid_json" in r.getMessage() and "uav1/state" in r.getMessage()
               for r in caplog.records)
