"""Bus latency on loopback through a real mosquitto, with and without TCP_NODELAY.

    .venv/bin/python benchmarks/bench_bus.py                 # 3 and 10 vehicles, 5 s each
    .venv/bin/python benchmarks/bench_bus.py --vehicles 10 --duration 10 --json out.json
    .venv/bin/python benchmarks/bench_bus.py --nodelay on --cpu-latency-us 0  # PM QoS held (root)

For each team size N and each TCP_NODELAY setting (client sockets and the broker's
`set_tcp_nodelay` together), N `MqttBus` nodes in this process each publish their state
at 20 Hz (phases spread evenly) and each subscribes to every state topic (fan-out: every
message reaches N-1 peers). Measured:
- fan-out latency: publish call -> message out of the peer's `messages()` (decoded,
  validated, filtered), one way, one clock (`time.perf_counter`), p50 / p99 / max;
- QoS 1 round trip: `publish()` of a command until its PUBACK returns, sequential.
The first 0.5 s of each run is warm-up and not counted. All nodes share one event loop
(and the machine's cores with mosquitto), so the figures include that queueing.
"""

from __future__ import annotations

import argparse
import asyncio
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.bus import CommandMsg, MqttBus, MqttSettings, StateMsg, Topics
from companion.runtime.heap import frozen_heap
from companion.runtime.latency import cpu_latency_request

ROOT = Path(__file__).resolve().parents[1]
WARMUP_S = 0.5


def _load_brokers():
    spec = importlib.util.spec_from_file_location("brokers", ROOT / "tests" / "brokers.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def _pcts(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e3
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


async def _node(bus: MqttBus, i: int, n: int, t_start: float, duration_s: float,
                rate_hz: float, latencies: list[float]) -> None:
    """Publish state at `rate_hz` from `t_start` (phase i/n) and time what arrives."""
    clock = time.perf_counter

    async def receive() -> None:
        async for msg in bus.messages():
            now = clock()
            if msg.kind == "state" and msg.t_s - t_start > WARMUP_S:
                latencies.append(now - msg.t_s)

    rx = asyncio.create_task(receive())
    period = 1.0 / rate_hz
    k = 0
    next_t = t_start + period * i / n
    while next_t < t_start + duration_s:
        await asyncio.sleep(max(0.0, next_t - clock()))
        await bus.publish(StateMsg(bus.node_id, 0, clock(), (float(k), 0.0, 100.0),
                                   (20.0, 0.0, 0.0), 0.0, 0.0, "offboard", True, True, 0.0))
        k += 1
        next_t += period
    await asyncio.sleep(0.3)  # let the last messages arrive (not a pass/fail wait)
    rx.cancel()


def _bus(port: int, i: int, nodelay: bool) -> MqttBus:
    settings = MqttSettings(port=port, tcp_nodelay=nodelay, keepalive_s=10)
    return MqttBus(f"uav{i + 1}", Topics("bench"), settings, clock=time.perf_counter,
                   kinds=("state", "command"), rng=np.random.default_rng(i))


async def _qos1_round_trips(bus: MqttBus, count: int) -> list[float]:
    rtts = []
    for j in range(count):
        t0 = time.perf_counter()
        await bus.publish(CommandMsg(bus.node_id, 0, t0, f"c{j}", "hold", t0 + 60.0))
        rtts.append(time.perf_counter() - t0)
        await asyncio.sleep(0.005)
    return rtts


async def _run(port: int, n: int, duration_s: float, rate_hz: float, nodelay: bool,
               qos1_count: int) -> dict:
    """All N nodes in this process, one event loop."""
    buses = [_bus(port, i, nodelay) for i in range(n)]
    latencies: list[float] = []
    for b in buses:
        await b.__aenter__()
    try:
        with frozen_heap():  # as the runtime flies (companion.runtime.heap)
            t_start = time.perf_counter() + 0.1
            cpu0 = time.process_time()
            await asyncio.gather(*(_node(b, i, n, t_start, duration_s, rate_hz, latencies)
                                   for i, b in enumerate(buses)))
            cpu_s = time.process_time() - cpu0
        rtts = await _qos1_round_trips(buses[0], qos1_count)
    finally:
        for b in buses:
            await b.__aexit__(None, None, None)
    dropped = sum(b.stats.dropped.total() + b.stats.publish_dropped.total() for b in buses)
    r = _result(n, nodelay, rate_hz, duration_s, latencies, rtts, dropped, "one process")
    r["cpu_us_per_delivery"] = 1e6 * cpu_s / max(1, sum(b.stats.delivered for b in buses))
    return r


async def _run_raw(port: int, n: int, duration_s: float, rate_hz: float, nodelay: bool,
                   qos1_count: int) -> dict:
    """The floor: bare aiomqtt clients, same pattern, an 8-byte timestamp, no codec."""
    import socket
    import struct

    import aiomqtt

    opts = [(socket.IPPROTO_TCP, socket.TCP_NODELAY, int(nodelay))]
    clients = [aiomqtt.Client("127.0.0.1", port, socket_options=opts) for _ in range(n)]
    latencies: list[float] = []
    clock = time.perf_counter
    t_start = clock()

    async def receive(i: int, c: aiomqtt.Client) -> None:
        async for m in c.messages:
            now = clock()
            received[0] += m.topic.value != f"raw/{i}"
            sent = struct.unpack("d", m.payload)[0]
            if m.topic.value != f"raw/{i}" and sent - t_start > WARMUP_S:
                latencies.append(now - sent)

    async def publish(i: int, c: aiomqtt.Client) -> None:
        period, k = 1.0 / rate_hz, 0
        next_t = t_start + period * i / n
        while next_t < t_start + duration_s:
            await asyncio.sleep(max(0.0, next_t - clock()))
            await c.publish(f"raw/{i}", struct.pack("d", clock()))
            k += 1
            next_t += period

    for c in clients:
        await c.__aenter__()
        await c.subscribe("raw/+")
    received = [0]
    try:
        t_start = clock() + 0.1
        rx = [asyncio.create_task(receive(i, c)) for i, c in enumerate(clients)]
        cpu0 = time.process_time()
        await asyncio.gather(*(publish(i, c) for i, c in enumerate(clients)))
        cpu_s = time.process_time() - cpu0
        await asyncio.sleep(0.3)  # let the last messages arrive (not a pass/fail wait)
        for t in rx:
            t.cancel()
    finally:
        for c in clients:
            await c.__aexit__(None, None, None)
    r = _result(n, nodelay, rate_hz, duration_s, latencies, [], 0, "bare aiomqtt floor")
    r["cpu_us_per_delivery"] = 1e6 * cpu_s / max(1, received[0])
    return r


async def _child(port: int, n: int, i: int, t_start: float, duration_s: float,
                 rate_hz: float, nodelay: bool, qos1_count: int) -> None:
    latencies: list[float] = []
    async with _bus(port, i, nodelay) as bus:
        with frozen_heap():  # as the runtime flies (companion.runtime.heap)
            await _node(bus, i, n, t_start, duration_s, rate_hz, latencies)
        rtts = await _qos1_round_trips(bus, qos1_count) if i == 0 else []
        dropped = bus.stats.dropped.total() + bus.stats.publish_dropped.total()
    print(json.dumps({"lat": latencies, "rtt": rtts, "dropped": dropped}), flush=True)


def _run_processes(port: int, n: int, duration_s: float, rate_hz: float, nodelay: bool,
                   qos1_count: int) -> dict:
    """One process per vehicle (as in a distributed run); perf_counter is system-wide."""
    t_start = time.perf_counter() + 2.0 + 0.3 * n  # time for every child to connect
    procs = [subprocess.Popen(
        [sys.executable, __file__, "--child", str(port), str(n), str(i), repr(t_start),
         str(duration_s), str(rate_hz), str(int(nodelay)), str(qos1_count)],
        stdout=subprocess.PIPE, text=True) for i in range(n)]
    latencies: list[float] = []
    rtts: list[float] = []
    dropped = 0
    for p in procs:
        out, _ = p.communicate(timeout=duration_s + 60.0)
        if p.returncode != 0:
            raise RuntimeError(f"bench child failed with {p.returncode}")
        r = json.loads(out.strip().splitlines()[-1])
        latencies += r["lat"]
        rtts += r["rtt"]
        dropped += r["dropped"]
    return _result(n, nodelay, rate_hz, duration_s, latencies, rtts, dropped,
                   "one process per vehicle")


def _result(n, nodelay, rate_hz, duration_s, latencies, rtts, dropped, mode) -> dict:
    expected = int(round((duration_s - WARMUP_S) * rate_hz)) * n * (n - 1)
    return {"vehicles": n, "tcp_nodelay": nodelay, "rate_hz": rate_hz, "mode": mode,
            "duration_s": duration_s, "fanout": _pcts(latencies),
            "nominal_deliveries": expected, "qos1_round_trip": _pcts(rtts),
            "dropped": dropped, "loadavg_1min": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[3, 10])
    ap.add_argument("--duration", type=float, default=5.0, help="seconds per run")
    ap.add_argument("--rate", type=float, default=20.0, help="state rate per vehicle, Hz")
    ap.add_argument("--qos1", type=int, default=100, help="QoS 1 round trips per run")
    ap.add_argument("--nodelay", choices=["both", "on", "off"], default="both")
    ap.add_argument("--json", type=Path, help="also write the results here")
    ap.add_argument("--processes", action="store_true",
                    help="one process per vehicle instead of all in one event loop")
    ap.add_argument("--floor", action="store_true",
                    help="bare aiomqtt clients (no codec, no bus): the machine's floor")
    ap.add_argument("--cpu-latency-us", type=int, default=None,
                    help="hold a PM QoS CPU latency request (µs, 0 = no idle sleep) during "
                         "the runs, as `[companion] cpu_latency_us` does in flight")
    ap.add_argument("--child", nargs=8, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        port, n, i, t0, dur, rate, nodelay, q = args.child
        asyncio.run(_child(int(port), int(n), int(i), float(t0), float(dur), float(rate),
                           bool(int(nodelay)), int(q)))
        return 0
    brokers = _load_brokers()
    settings = {"both": [True, False], "on": [True], "off": [False]}[args.nodelay]
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-bus-") as tmp, \
            cpu_latency_request(args.cpu_latency_us) as pm_qos:
        tag = f", PM QoS {args.cpu_latency_us} µs" if pm_qos else ""
        for nodelay in settings:
            for n in args.vehicles:
                port, stop = brokers.start_mosquitto(Path(tmp) / f"{n}-{nodelay}",
                                                     tcp_nodelay=nodelay)
                try:
                    if args.floor:
                        r = asyncio.run(_run_raw(port, n, args.duration, args.rate, nodelay,
                                                 args.qos1))
                    elif args.processes:
                        r = _run_processes(port, n, args.duration, args.rate, nodelay,
                                           args.qos1)
                    else:
                        r = asyncio.run(_run(port, n, args.duration, args.rate, nodelay,
                                             args.qos1))
                finally:
                    stop()
                results.append(r)
                f, q = r["fanout"], r["qos1_round_trip"]
                r["cpu_latency_us"] = args.cpu_latency_us if pm_qos else None
                nd = "on " if nodelay else "off"
                print(f"[{r['mode']}{tag}] N={n:2d} TCP_NODELAY={nd} fan-out "
                      f"p50 {f.get('p50_ms', float('nan')):7.3f} ms  p99 "
                      f"{f.get('p99_ms', float('nan')):7.3f} ms  max "
                      f"{f.get('max_ms', float('nan')):7.2f} ms  ({f['n']}/"
                      f"~{r['nominal_deliveries']} msgs) | QoS1 RTT p50 "
                      f"{q.get('p50_ms', float('nan')):7.3f} ms p99 "
                      f"{q.get('p99_ms', float('nan')):7.3f} ms | drops {r['dropped']} | "
                      f"load {r['loadavg_1min']:.2f}"
                      + (f" | CPU {r['cpu_us_per_delivery']:.1f} µs/delivery"
                         if "cpu_us_per_delivery" in r else ""),
                      flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
