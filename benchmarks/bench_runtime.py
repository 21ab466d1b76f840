"""Live-run latency: telemetry sample → the setpoint planned from it, per vehicle.

    .venv/bin/python benchmarks/bench_runtime.py                 # 3 and 10 vehicles, 1×, 20 s each
    .venv/bin/python benchmarks/bench_runtime.py --vehicles 3 --speed-factor 10 --duration 60

Flies paper-6.3 (extended to N UAVs on the same start pattern for N > 3) with
`sim-vehicle` as its own process over real UDP and the companion's `TeamRuntime` in this
process (in-process bus), then prints per vehicle the wall time from the arrival of the
GLOBAL_POSITION_INT a plan used to the first send of that plan (p50 / p99 / max), the
planner step T_p, and the event-loop lag. Target (issue 5): p99 ≤ T_p p99 + 5 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "runtime"))

from livetools import free_udp_block  # noqa: E402

from companion.runtime.launch import demo_config, start_emulator, stop_process  # noqa: E402
from companion.runtime.team import TeamRuntime  # noqa: E402
from companion.scenario import load_scenario, scenario_to_toml  # noqa: E402


def team_scenario(n: int, duration_s: float):
    sc = load_scenario(ROOT / "configs" / "scenarios" / "paper-6.3.toml")
    uavs = list(sc.uavs)
    for i in range(len(uavs), n):  # more UAVs on the paper's pattern, 300 m apart
        base = uavs[i % 3]
        x, y, z = base.start_m
        uavs.append(dataclasses.replace(base, id=f"uav{i + 1}",
                                        start_m=(x - 300.0 * (i // 3), y + 150.0 * (i // 3), z)))
    gains = tuple(sc.tracking.phase_gains) + (sc.tracking.phase_gains[-1],) * max(0, n - 3)
    return dataclasses.replace(
        sc, duration_s=duration_s, uavs=tuple(uavs[:n]),
        tracking=dataclasses.replace(sc.tracking, phase_gains=gains[: n - 1]))


def run(n: int, speed: float, duration_s: float) -> dict:
    sc = team_scenario(n, duration_s)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scenario.toml"
        path.write_text(scenario_to_toml(sc))
        sc = load_scenario(path)
        base, api = free_udp_block(n), free_udp_block(n)
        cfg = demo_config(path, n, autopilot="px4", airframe="fixed-wing", api_port=api,
                          speed_factor=speed)
        proc = start_emulator(path, n, autopilot="px4", airframe="fixed-wing",
                              speed_factor=speed, base_port=base, api_port=api, gcs_port=0,
                              duration_s=duration_s + 300)
        try:
            rt = TeamRuntime(cfg, sc, out_dir=None)
            asyncio.run(rt.run())
        finally:
            stop_process(proc)
    lat = {vid: np.asarray(v) for vid, v in rt.latency_ms.items()}
    return {"lat": lat, "plan": np.asarray(rt.planning_ms), "lag": np.asarray(rt.loop_lag_ms)}


def pct(a: np.ndarray) -> str:
    return (f"p50 {np.percentile(a, 50):6.2f}  p99 {np.percentile(a, 99):6.2f}  "
            f"max {a.max():6.2f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[3, 10])
    ap.add_argument("--speed-factor", type=float, default=1.0)
    ap.add_argument("--duration", type=float, default=20.0, help="mission seconds per run")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} (2-core machine); speed factor "
          f"{args.speed_factor:g}; {args.duration:g} mission s per run")
    for n in args.vehicles:
        r = run(n, args.speed_factor, args.duration)
        every = np.concatenate(list(r["lat"].values()))
        target = np.percentile(r["plan"], 99) + 5.0
        print(f"\n{n} vehicles: planner T_p {pct(r['plan'])}; loop lag {pct(r['lag'])}")
        for vid, a in r["lat"].items():
            print(f"  {vid:>6} telemetry→setpoint {pct(a)}  ({a.size} plans)")
        ok = np.percentile(every, 99) <= target
        print(f"  all    telemetry→setpoint {pct(every)}; target p99 ≤ T_p p99 + 5 ms = "
              f"{target:.2f} ms: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
