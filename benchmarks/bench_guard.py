"""Benchmark of the live escape guard (issue 2): the cost of one guarded UAV's plan in a
dense static field, the compiled lagged scoring against the numpy one it replaced.

`python benchmarks/bench_guard.py` flies the bundled emulator's fixed wing at 70 m/s
through seeded dense fields of cylinders (tests/guarded_flight.py: 8 cylinders with gaps
narrower than the turn circle, the kind of field generated world 12 flew into), with a
guidance blind to them, eq. (3) over ΔT = 1 s and the guard with the live vehicle model
(`VehicleResponse(latency_s=0.25)`) on every 0.1 s tick, each command taking effect 0.24 s after the
state it answers and the guard told the commands in flight (as the runtime tells it).
Every guard call is recorded, then replayed twice, interleaved call by call (which
path goes first alternates): the compiled path (`kernels_distance.escape_best`, what
runs) and the previous one (escape_guard packing no field: the turns scored in numpy,
`escape_lagged._turn_scores`, over compiled distances — the reference the compiled scores
are tested against). Prints, per path, mean / p50 / p90 / p99 / max ms per call over all
calls and over the heavy ones (a call that replaced the command), their ratio, the
number of calls whose outputs differ in any bit (must be 0), and the least true-surface
clearance flown per field (buffer 60 m). `--quick`: 3 fields.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import time
from pathlib import Path

import numpy as np

from companion.planner import escape_guard, kernels_distance
from companion.planner.escape_guard import guard_commands
from companion.planner.escape_lagged import VehicleResponse

ROOT = Path(__file__).resolve().parents[1]
RESP = VehicleResponse(latency_s=0.25)    # the model of the flights' 0.24 s
LATENCY_S = 0.24          # the flights' real latency (a multiple of the emulator's step)


def _load_flights():
    spec = importlib.util.spec_from_file_location("guarded_flight",
                                                  ROOT / "tests" / "guarded_flight.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


class _NoPack:
    """kernels_distance as escape_guard sees it, but packing no field: the numpy turns."""

    def __getattr__(self, name: str):
        return getattr(kernels_distance, name)

    @staticmethod
    def pack(_obstacles):
        return None


def timed(gf, obs, call, numpy_path: bool) -> tuple[float, np.ndarray, np.ndarray]:
    p, v, c, rows = call
    if numpy_path:
        escape_guard.kernels_distance = _NoPack()
    try:
        t0 = time.perf_counter()
        out, changed = guard_commands(p, v, c, gf.DT_S, obs, gf.LIM, gf.BUF_M,
                                      response=RESP, in_flight=rows)
        return (time.perf_counter() - t0) * 1e3, out, changed
    finally:
        escape_guard.kernels_distance = kernels_distance


def stats(ms: list[float]) -> str:
    a = np.asarray(ms)
    if a.size == 0:
        return "no calls"
    return (f"mean {a.mean():6.2f}  p50 {np.percentile(a, 50):6.2f}  p90 "
            f"{np.percentile(a, 90):6.2f}  p99 {np.percentile(a, 99):6.2f}  max {a.max():6.2f}")


def load() -> str:
    return "{:.2f}, {:.2f}, {:.2f}".format(*os.getloadavg())


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 fields instead of 8")
    ap.add_argument("--secs", type=float, default=60.0, help="mission seconds per field")
    args = ap.parse_args(argv)
    gf = _load_flights()
    print(f"load average (1, 5, 15 min) before: {load()}")
    seeds = range(3 if args.quick else 8)
    recorded, flown = [], []
    warm = gf.dense_field(0)[0]                       # compile (or load) the kernels once
    guard_commands(np.array([[1200.0, 0.0, 1000.0]]), np.array([[70.0, 0.0, 0.0]]),
                   np.array([[70.0, 0.0, 0.0]]), gf.DT_S, warm, gf.LIM, gf.BUF_M,
                   response=RESP)
    for seed in seeds:
        obs, p0, psi0, goal = gf.dense_field(seed)
        calls: list = []
        flown.append(gf.fly_guarded(obs, p0, psi0, goal, args.secs, RESP,
                                    latency_s=LATENCY_S, in_flight=True, calls=calls))
        recorded += [(obs, c) for c in calls]
    ms: dict[bool, list[float]] = {False: [], True: []}
    heavy: dict[bool, list[float]] = {False: [], True: []}
    differ = 0
    for k, (obs, call) in enumerate(recorded):
        got = {}
        for numpy_path in ((False, True) if k % 2 == 0 else (True, False)):
            t, out, changed = timed(gf, obs, call, numpy_path)
            got[numpy_path] = (out, changed)
            ms[numpy_path].append(t)
        if not (np.array_equal(got[False][0], got[True][0])
                and np.array_equal(got[False][1], got[True][1])):
            differ += 1
        if got[False][1].any():
            for path in (False, True):
                heavy[path].append(ms[path][-1])
    print(f"{len(recorded)} guard calls from {len(seeds)} fields x {args.secs:g} s "
          f"({len(heavy[False])} replaced the command)")
    print(f"least clearance flown per field (buffer {gf.BUF_M:g} m): "
          + ", ".join(f"{m:.1f}" for m in flown) + f"; least {min(flown):.1f} m")
    for label, data in (("all calls", ms), ("heavy calls", heavy)):
        print(f"{label}:")
        print(f"  compiled    ms  {stats(data[False])}")
        print(f"  numpy turns ms  {stats(data[True])}")
        if data[False]:
            mean = np.mean(data[False]) / np.mean(data[True])
            p99 = np.percentile(data[False], 99) / np.percentile(data[True], 99)
            print(f"  ratio compiled / numpy turns: mean {mean:.2f}, p99 {p99:.2f}")
    print(f"calls whose outputs differ between the paths: {differ}")
    print(f"load average (1, 5, 15 min) after: {load()}")


if __name__ == "__main__":
    main()
