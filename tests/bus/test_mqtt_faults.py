"""MQTT faults against the real broker: a killed process, a restarted broker, no broker."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import aiomqtt
import numpy as np
import pytest

from companion.bus import MqttBus, MqttSettings, StateMsg, Topics
from companion.errors import BusError

pytestmark = pytest.mark.integration

TOPICS = Topics("m1")
PEER = Path(__file__).with_name("peer_process.py")


def state(sender: str, t_s: float) -> StateMsg:
    return StateMsg(sender, 0, t_s, (0.0, 0.0, 100.0), (20.0, 0.0, 0.0), 0.0, 0.0,
                    "offboard", True, True, 0.0)


async def wait_for(pred, timeout_s: float, what: str) -> float:
    """Poll `pred` until true (bounded); return the seconds it took."""
    t0 = time.monotonic()
    try:
        async with asyncio.timeout(timeout_s):
            while not pred():
                await asyncio.sleep(0.01)
    except TimeoutError:
        raise AssertionError(f"{what} not within {timeout_s} s") from None
    return time.monotonic() - t0


async def drain(bus: MqttBus) -> None:
    async for _ in bus.messages():
        pass


async def test_last_will_seen_when_a_client_process_is_killed(mosquitto_broker):
    keepalive_s = 2
    proc = subprocess.Popen(
        [sys.executable, str(PEER), str(mosquitto_broker.port), "m1", "uav9", str(keepalive_s)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        settings = MqttSettings(port=mosquitto_broker.port, keepalive_s=5)
        async with MqttBus("uav1", TOPICS, settings) as peer, asyncio.TaskGroup() as tg:
            task = tg.create_task(drain(peer))
            await wait_for(lambda: peer.receiver.alive.get("uav9") == "online"
                           and "uav9" in peer.receiver.states, 20.0, "uav9 online + state")
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(5)
            took = await wait_for(lambda: peer.receiver.alive.get("uav9") == "offline",
                                  1.5 * keepalive_s, "uav9's Last Will")
            assert took < 1.5 * keepalive_s
            task.cancel()
        # retained: a client that comes later still reads it
        async with aiomqtt.Client("127.0.0.1", mosquitto_broker.port, timeout=2.0) as c:
            await c.subscribe(TOPICS.name("alive", "uav9"), 1)
            async with asyncio.timeout(3.0):
                async for m in c.messages:
                    assert m.retain and b'"status":"offline"' in m.payload
                    break
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


async def test_frozen_process_shows_in_state_age_before_its_will(mosquitto_broker):
    """SIGSTOP: the socket stays open, so only the state stream's age tells at once; the
    broker publishes the will after 1.5 x keepalive."""
    keepalive_s = 2
    proc = subprocess.Popen(
        [sys.executable, str(PEER), str(mosquitto_broker.port), "m1", "uav8", str(keepalive_s)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        settings = MqttSettings(port=mosquitto_broker.port, keepalive_s=5)
        async with MqttBus("uav1", TOPICS, settings) as peer, asyncio.TaskGroup() as tg:
            task = tg.create_task(drain(peer))
            await wait_for(lambda: "uav8" in peer.receiver.states, 20.0, "uav8 state")
            os.kill(proc.pid, signal.SIGSTOP)
            t_stop = time.monotonic()
            # the peer's states carry time.monotonic(): their age grows past 0.5 s...
            await wait_for(lambda: time.monotonic() - peer.receiver.states["uav8"].t_s > 0.5,
                           2.0, "state age growing")
            assert peer.receiver.alive["uav8"] == "online"  # ...while the will has not come
            await wait_for(lambda: peer.receiver.alive.get("uav8") == "offline",
                           1.5 * keepalive_s + 3.0, "uav8's will after keepalive")
            assert time.monotonic() - t_stop >= 1.0 * keepalive_s
            task.cancel()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)


async def test_reconnects_resubscribes_and_flows_after_broker_restart(mosquitto_broker):
    settings = MqttSettings(port=mosquitto_broker.port, keepalive_s=5, op_timeout_s=1.0,
                            backoff_base_s=0.05, backoff_cap_s=0.5)
    a = MqttBus("uav1", TOPICS, settings, rng=np.random.default_rng(1))
    b = MqttBus("uav2", TOPICS, settings, rng=np.random.default_rng(2))
    async with a, b, asyncio.TaskGroup() as tg:
        drains = [tg.create_task(drain(x)) for x in (a, b)]
        await a.publish(state("uav1", 1.0))
        await wait_for(lambda: "uav1" in b.receiver.states, 5.0, "first state")

        mosquitto_broker.stop()
        await wait_for(lambda: not a.connected and not b.connected, 5.0, "loss noticed")
        assert await a.publish(state("uav1", 2.0)) is False
        assert a.stats.publish_dropped["disconnected"] == 1

        mosquitto_broker.restart()
        assert await a.wait_connected(10.0) and await b.wait_connected(10.0)
        assert a.stats.reconnects >= 1 and b.stats.reconnects >= 1
        await wait_for(lambda: b.receiver.alive.get("uav1") == "online"
                       and a.receiver.alive.get("uav2") == "online", 5.0, "alive republished")
        # re-subscribed: a new state flows (bounded; QoS 0 may race the subscription)
        async def newer() -> bool:
            await a.publish(state("uav1", 3.0))
            return b.receiver.states["uav1"].t_s == 3.0
        t0 = time.monotonic()
        while not await newer():
            assert time.monotonic() - t0 < 5.0, "no state after reconnect"
            await asyncio.sleep(0.05)
        for d in drains:
            d.cancel()


async def test_no_broker_is_a_clear_error_within_the_bound(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from brokers import free_port

    port = free_port()
    settings = MqttSettings(port=port, first_connect_timeout_s=0.5, backoff_base_s=0.05)
    t0 = time.monotonic()
    with pytest.raises(BusError, match=f"127.0.0.1:{port}"):
        async with MqttBus("uav1", TOPICS, settings):
            pass
    assert time.monotonic() - t0 < 3.0


@pytest.mark.parametrize("nodelay", [True, False])
async def test_client_socket_has_tcp_nodelay_as_configured(mosquitto_broker, nodelay):
    import socket

    settings = MqttSettings(port=mosquitto_broker.port, tcp_nodelay=nodelay)
    async with MqttBus("uav1", TOPICS, settings) as bus:
        sock = bus._client._client.socket()  # aiomqtt's paho client: no public accessor
        flag = sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        assert bool(flag) is nodelay


async def test_started_without_broker_connects_when_it_appears(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from brokers import free_port, start_mosquitto

    port = free_port()
    settings = MqttSettings(port=port, first_connect_timeout_s=None, backoff_base_s=0.05,
                            backoff_cap_s=0.3)
    async with MqttBus("uav1", TOPICS, settings, rng=np.random.default_rng(3)) as bus:
        assert not bus.connected
        assert await bus.publish(state("uav1", 1.0)) is False
        _, stop = start_mosquitto(tmp_path, port=port)
        try:
            assert await bus.wait_connected(10.0)
            assert await bus.publish(state("uav1", 2.0)) is True
        finally:
            stop()
    assert bus.stats.connects == 1 and bus.stats.publish_dropped["disconnected"] == 1



def _broker_pid(port: int) -> int:
    """The mosquitto serving `port` (tests/brokers.py names its config after the port)."""
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmd = (proc / "cmdline").read_bytes()
            except OSError:
                continue
            if f"mosquitto-{port}.conf".encode() in cmd:
                return int(proc.name)
    raise AssertionError(f"no mosquitto process for port {port}")


async def test_publish_leaves_in_the_call_and_a_backlog_behind_a_stalled_broker_arrives_whole(
        mosquitto_broker):
    """`_write_eagerly`: the packet is on the socket when `publish()` returns (no hop
    through the event loop's writer). With the broker stopped (SIGSTOP) the socket fills,
    the rest queues in paho and goes out through aiomqtt's writer once the broker runs
    again: nothing lost, nothing reordered."""
    import socket

    settings = MqttSettings(port=mosquitto_broker.port, op_timeout_s=30.0)
    async with MqttBus("uav1", TOPICS, settings, kinds=("state",)) as tx, \
            MqttBus("uav2", TOPICS, settings, kinds=("state",), max_queue=100_000) as rx:
        paho = tx._client._client  # aiomqtt's paho client: no public accessor
        assert await tx.publish(state("uav1", 1.0))
        assert not paho.want_write()
        paho.socket().setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        count = 4000
        pid = _broker_pid(mosquitto_broker.port)
        os.kill(pid, signal.SIGSTOP)
        try:
            sends = [asyncio.create_task(tx.publish(state("uav1", 2.0 + k)))
                     for k in range(count)]
            await wait_for(lambda: len(paho._out_packet) > 100, 10.0, "a backlog in paho")
        finally:
            os.kill(pid, signal.SIGCONT)
        got: list[float] = []

        async def collect() -> None:
            async for msg in rx.messages():
                if msg.t_s >= 2.0:
                    got.append(msg.t_s)
                if len(got) == count:
                    return

        async with asyncio.timeout(30.0):
            await collect()
            assert all(await asyncio.gather(*sends))
        assert got == [2.0 + k for k in range(count)]
        assert not paho.want_write()
