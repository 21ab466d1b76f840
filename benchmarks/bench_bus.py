"""Bus latency on loopback through a real mosquitto, with and without TCP_NODELAY.

    .venv/bin/python benchmarks/bench_bus.py                 # 3 and 10 vehicles, 5 s each
    .venv/bin/python benchmarks/bench_bus.py --vehicles 10 --duration 10 --json out.json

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
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.bus import CommandMsg, MqttBus, MqttSettings, StateMsg, Topics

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


async def _run(port: int, n: int, duration_s: float, rate_hz: float, nodelay: bool,
               qos1_count: int) -> dict:
    topics = Topics("bench")
    settings = MqttSettings(port=port, tcp_nodelay=nodelay, keepalive_s=10)
    clock = time.perf_counter
    buses = [MqttBus(f"uav{i + 1}", topics, settings, clock=clock, kinds=("state", "command"),
                     rng=np.random.default_rng(i)) for i in range(n)]
    latencies: list[float] = []
    t_start = clock()

    async def receive(bus: MqttBus) -> None:
        async for msg in bus.messages():
            now = clock()
            if msg.kind == "state" and msg.t_s - t_start > WARMUP_S:
                latencies.append(now - msg.t_s)

    async def publish(i: int, bus: MqttBus, t_end: float) -> None:
        period = 1.0 / rate_hz
        k = 0
        next_t = t_start + period * i / n
        while next_t < t_end:
            await asyncio.sleep(max(0.0, next_t - clock()))
            await bus.publish(StateMsg(bus.node_id, 0, clock(), (float(k), 0.0, 100.0),
                                       (20.0, 0.0, 0.0), 0.0, 0.0, "offboard", True, True,
                                       0.0))
            k += 1
            next_t += period

    for b in buses:
        await b.__aenter__()
    try:
        t_start = clock()
        t_end = t_start + duration_s
        receivers = [asyncio.create_task(receive(b)) for b in buses]
        await asyncio.gather(*(publish(i, b, t_end) for i, b in enumerate(buses)))
        await asyncio.sleep(0.2)  # let the last messages arrive (not a pass/fail wait)
        rtts: list[float] = []
        for j in range(qos1_count):
            t0 = clock()
            await buses[0].publish(CommandMsg(buses[0].node_id, 0, t0, f"c{j}", "hold",
                                              t0 + 60.0))
            rtts.append(clock() - t0)
            await asyncio.sleep(0.005)
    finally:
        for b in buses:
            await b.__aexit__(None, None, None)
    for r in receivers:
        r.cancel()
    expected = int((duration_s - WARMUP_S) * rate_hz) * n * (n - 1)
    dropped = sum(b.stats.dropped.total() + b.stats.publish_dropped.total() for b in buses)
    return {"vehicles": n, "tcp_nodelay": nodelay, "rate_hz": rate_hz,
            "duration_s": duration_s, "fanout": _pcts(latencies),
            "expected_deliveries": expected, "qos1_round_trip": _pcts(rtts),
            "dropped": dropped}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[3, 10])
    ap.add_argument("--duration", type=float, default=5.0, help="seconds per run")
    ap.add_argument("--rate", type=float, default=20.0, help="state rate per vehicle, Hz")
    ap.add_argument("--qos1", type=int, default=100, help="QoS 1 round trips per run")
    ap.add_argument("--nodelay", choices=["both", "on", "off"], default="both")
    ap.add_argument("--json", type=Path, help="also write the results here")
    args = ap.parse_args(argv)
    brokers = _load_brokers()
    settings = {"both": [True, False], "on": [True], "off": [False]}[args.nodelay]
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-bus-") as tmp:
        for nodelay in settings:
            for n in args.vehicles:
                port, stop = brokers.start_mosquitto(Path(tmp) / f"{n}-{nodelay}",
                                                     tcp_nodelay=nodelay)
                try:
                    r = asyncio.run(_run(port, n, args.duration, args.rate, nodelay, args.qos1))
                finally:
                    stop()
                results.append(r)
                f, q = r["fanout"], r["qos1_round_trip"]
                print(f"N={n:2d} TCP_NODELAY={'on ' if nodelay else 'off'} fan-out "
                      f"p50 {f.get('p50_ms', float('nan')):7.3f} ms  p99 "
                      f"{f.get('p99_ms', float('nan')):7.3f} ms  max "
                      f"{f.get('max_ms', float('nan')):7.2f} ms  ({f['n']}/"
                      f"{r['expected_deliveries']} msgs) | QoS1 RTT p50 "
                      f"{q.get('p50_ms', float('nan')):7.3f} ms p99 "
                      f"{q.get('p99_ms', float('nan')):7.3f} ms | drops {r['dropped']}",
                      flush=True)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
