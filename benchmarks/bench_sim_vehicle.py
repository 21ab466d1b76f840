"""Benchmark of the emulator: vehicles per core in real time, CPU per vehicle, max speed factor.

    .venv/bin/python benchmarks/bench_sim_vehicle.py [--vehicles 50 100] [--seconds 10]
        [--factors 10 20 50 100 200] [--json out.json]

1. Real time: N PX4 multirotors hovering airborne, 50 Hz physics, the default telemetry
   rates (about 47 messages/s per vehicle) streamed over loopback UDP to a sink socket.
   Reported: CPU seconds per wall second (process time), CPU per vehicle, whether the
   simulated mission time kept within 1 % of the mission clock (K x wall since start)
   over the whole run, and vehicles per core = 1 / CPU-per-vehicle.
2. Speed factor: 3 vehicles at speed factor K for `--seconds`; the largest K whose mission
   time stays within 1 % of K x wall time.
Everything runs in one process and one event loop, as `sim-vehicle` does.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import time

from sim_vehicle.config import StartState, VehicleConfig
from sim_vehicle.fleet import VehicleSet


def _configs(n: int, sink_port: int) -> list[VehicleConfig]:
    return [VehicleConfig(index=i, bind_host="127.0.0.1", bind_port=0,
                          remotes=(("127.0.0.1", sink_port),),
                          start=StartState((10.0 * i, 0.0, 20.0), airborne=True))
            for i in range(n)]


def _frames(fleet: VehicleSet) -> int:
    return sum(v.counters.frames_out for v in fleet.vehicles)


async def _run(n: int, speed_factor: float, seconds: float, sink_port: int) -> dict:
    fleet = VehicleSet(_configs(n, sink_port), speed_factor=speed_factor)
    async with fleet:
        await asyncio.sleep(0.5)  # warm up
        t0_wall, t0_cpu, f0 = time.monotonic(), time.process_time(), _frames(fleet)
        await asyncio.sleep(seconds)
        wall = time.monotonic() - t0_wall
        cpu = time.process_time() - t0_cpu
        frames = _frames(fleet) - f0
        clock_s, mission_s = fleet.mission_clock_s(), fleet.now_s
    # mission time simulated vs mission time the clock says, over the whole run
    ratio = mission_s / clock_s
    return {"vehicles": n, "speed_factor": speed_factor, "wall_s": round(wall, 3),
            "mission_s": round(mission_s, 3), "clock_mission_s": round(clock_s, 3),
            "mission_over_clock": round(ratio, 4),
            "within_1pct": ratio >= 0.99, "cpu_per_wall": round(cpu / wall, 4),
            "cpu_per_vehicle": round(cpu / wall / n, 5),
            "frames_out_per_s": round(frames / wall, 1)}


async def main_async(args) -> dict:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink_port = sink.getsockname()[1]
    results: dict = {"realtime": [], "speed_factor": []}
    try:
        for n in args.vehicles:
            r = await _run(n, 1.0, args.seconds, sink_port)
            r["vehicles_per_core"] = round(1.0 / r["cpu_per_vehicle"], 1)
            results["realtime"].append(r)
            print(json.dumps(r))
        best = None
        for k in args.factors:
            r = await _run(3, k, args.seconds / 2, sink_port)
            results["speed_factor"].append(r)
            print(json.dumps(r))
            if r["within_1pct"]:
                best = k
            else:
                break
        results["max_speed_factor_3_vehicles"] = best
    finally:
        sink.close()
    return results


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, nargs="+", default=[10, 50])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--factors", type=float, nargs="+", default=[10, 20, 30, 50, 70, 100, 150, 200])
    p.add_argument("--json", help="write the results here")
    args = p.parse_args()
    results = asyncio.run(main_async(args))
    print(json.dumps({"max_speed_factor_3_vehicles": results["max_speed_factor_3_vehicles"]}))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
