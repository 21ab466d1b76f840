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
import importlib.util
import time
from pathlib import Path

import numpy as np

from companion.planner.params import PlannerParams
from companion.planner.planner import Planner
from companion.runtime.plan_worker import PlanWorker
from companion.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs" / "scenarios" / "paper-6.4.toml"


def _load_cases():
    spec = importlib.util.spec_from_file_location("plan_cases", ROOT / "tests" / "plan_cases.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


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
    pc = _load_cases()
    params = dataclasses.replace(PlannerParams.from_scenario(sc), guard_response=pc.RESP)
    planner = Planner(params)
    work = pc.beside_obstacles(sc, np.random.default_rng(seed), steps, spread_m=300.0)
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
              f"(latency {pc.RESP.latency_s} s), {steps} steps each, interleaved")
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
