"""Benchmark of the live planner step in a worker process (companion/runtime/plan_worker.py).

`python benchmarks/bench_plan_worker.py` places a team (default 5 UAVs) of paper-6.4's
scenario beside its obstacles, flying at them (seeded), with the live escape guard's
vehicle model and commands in flight, and plans the same steps two ways, interleaved
call by call: in the event loop (`Planner.step`, what runs without a worker) and in
the worker (`PlanWorker.step`, awaited). Meanwhile a task of the same loop sleeps 1 ms
over and over, as the links' and streamers' tasks wait for their sockets and timers,
and records how late it wakes. Prints per way: the step's wall time (median, p99), the
loop's lateness (p50, p99, max) while planning, and their ratios. The worker costs a
round trip (pickling, pipes) on each step; it buys a loop that stays on time.
`--quick`: fewer steps.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from companion.planner.escape_lagged import VehicleResponse
from companion.planner.params import PlannerParams
from companion.planner.planner import Planner, TeamSnapshot
from companion.runtime.plan_worker import PlanWorker
from companion.scenario import load_scenario
from companion.sim import _obstacle_states, guidance_obstacles

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs" / "scenarios" / "paper-6.4.toml"
RESP = VehicleResponse(latency_s=0.3)


def cases(sc, n_uavs: int, n: int, seed: int) -> list[tuple[tuple, dict]]:
    """n (args, kwargs) of `Planner.step`: each UAV 0–300 m outside a random obstacle's
    buffer, flying at it."""
    rng = np.random.default_rng(seed)
    states, _ = _obstacle_states(sc, 0.0, {}, None)
    target = np.asarray(sc.target.motion.position_m(0.0), dtype=float).reshape(3)
    out = []
    for _ in range(n):
        pos, vel, flying = [], [], []
        for _u in range(n_uavs):
            ob = states[rng.integers(len(states))]
            a = rng.uniform(0.0, 2.0 * math.pi)
            r = getattr(ob, "radius_m", 200.0) + sc.avoidance.buffer_m + rng.uniform(0, 300)
            p = np.asarray(ob.reference_m, dtype=float) + [r * math.cos(a), r * math.sin(a), 0]
            p[2] = rng.uniform(400.0, 1200.0)
            v = -rng.uniform(30.0, 70.0) * np.array([math.cos(a), math.sin(a), 0.0])
            pos.append(p)
            vel.append(v)
            flying.append(np.array([[0.25, *v], [0.1, *v]]))
        snap = TeamSnapshot(t_s=0.0, positions_m=np.array(pos), velocities_mps=np.array(vel),
                            target_position_m=target, target_velocity_mps=np.zeros(3),
                            obstacles=guidance_obstacles(sc, states, None))
        out.append(((snap, float(sc.dt_s), None),
                    {"guard_obstacles": tuple(states), "in_flight": flying,
                     "guard_response": RESP}))
    return out


async def _lateness(stop: asyncio.Event, into: list[float]) -> None:
    loop = asyncio.get_running_loop()
    while not stop.is_set():
        t0 = loop.time()
        await asyncio.sleep(0.001)
        into.append((loop.time() - t0 - 0.001) * 1e3)


async def main(n_uavs: int, steps: int, seed: int) -> None:
    sc = load_scenario(SCENARIO)
    uavs = tuple(dataclasses.replace(sc.uavs[0], id=f"uav{k + 1}") for k in range(n_uavs))
    sc = dataclasses.replace(sc, uavs=uavs)
    params = dataclasses.replace(PlannerParams.from_scenario(sc), guard_response=RESP)
    planner = Planner(params)
    work = cases(sc, n_uavs, steps, seed)
    worker = PlanWorker(params)
    await worker.start()
    try:
        for args, kwargs in work[:3]:           # warm both (kernels, caches)
            planner.step(*args, **kwargs)
            await worker.step(n_uavs, *args, **kwargs)
        step_ms: dict[str, list[float]] = {"loop": [], "worker": []}
        late_ms: dict[str, list[float]] = {"loop": [], "worker": []}
        for k, (args, kwargs) in enumerate(work):
            for way in (("loop", "worker") if k % 2 == 0 else ("worker", "loop")):
                stop = asyncio.Event()
                probe: list[float] = []
                task = asyncio.create_task(_lateness(stop, probe))
                await asyncio.sleep(0.002)      # the probe is waiting on its timer
                t0 = time.perf_counter()
                if way == "loop":
                    planner.step(*args, **kwargs)
                    await asyncio.sleep(0)
                else:
                    await worker.step(n_uavs, *args, **kwargs)
                step_ms[way].append((time.perf_counter() - t0) * 1e3)
                stop.set()
                await task
                late_ms[way].extend(probe)
        print(f"planner step, {n_uavs} UAVs beside paper-6.4's obstacles, live guard "
              f"(latency {RESP.latency_s} s), {steps} steps each, interleaved")
        print(f"{'':8s} {'step p50':>9s} {'step p99':>9s} {'loop late p50':>14s} "
              f"{'p99':>7s} {'max':>7s}  (ms)")
        for way in ("loop", "worker"):
            s, lt = np.array(step_ms[way]), np.array(late_ms[way])
            print(f"{way:8s} {np.median(s):9.2f} {np.percentile(s, 99):9.2f} "
                  f"{np.median(lt):14.2f} {np.percentile(lt, 99):7.2f} {lt.max():7.2f}")
        ratio = np.median(step_ms["worker"]) / np.median(step_ms["loop"])
        late = np.percentile(late_ms["loop"], 99) / max(np.percentile(late_ms["worker"], 99),
                                                         1e-3)
        print(f"worker / loop step time (median): {ratio:.2f}; loop lateness p99, in the "
              f"loop / with the worker: {late:.1f}")
        print(f"worker round trip (median step difference): "
              f"{np.median(step_ms['worker']) - np.median(step_ms['loop']):.2f} ms")
    finally:
        worker.close()


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    asyncio.run(main(a.uavs, 30 if a.quick else a.steps, a.seed))
