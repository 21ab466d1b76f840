"""Benchmark of the live escape guard (issue 2): the cost of one guarded UAV's plan in a
dense static field, the compiled lagged scoring against the numpy one it replaced.

`python benchmarks/bench_guard.py` flies the bundled emulator's fixed wing at 70 m/s
through seeded dense fields of cylinders (tests/guarded_flight.py: 8 cylinders with gaps
narrower than the turn circle, the kind of field generated world 12 flew into), with a
guidance blind to them, eq. (3) over ΔT = 1 s and the guard with the live vehicle model
(`VehicleResponse(latency_s=0.25)`) on every 0.1 s tick, each command taking effect 0.24 s after the
state it answers and the guard told the commands in flight (as the runtime tells it).
Every guard call is recorded, then replayed three times, interleaved call by call (which
path goes first rotates): the compiled path with the bent escapes
(escape_lagged_bent.py, `escape_guard.LIVE_BENDS`, off by default), the compiled path
with the straight escapes alone (what runs), and the numpy one the compiled scoring replaced
(escape_guard packing no field: the turns scored in numpy, `escape_lagged._turn_scores`,
over compiled distances, straight escapes only — the reference the compiled scores are
tested against). Prints, per path, mean / p50 / p90 / p99 / max ms per call over all
calls and over the heavy ones (a call that replaced the command on any path), the
ratios, the number of calls whose outputs differ in any bit between the compiled and
numpy straight paths (must be 0), how many commands the bent escapes change, and the
least true-surface clearance flown per field (buffer 60 m). `--quick`: 3 fields.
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


PATHS = ("bent", "straight", "numpy")


def timed(gf, obs, call, path: str) -> tuple[float, np.ndarray, np.ndarray]:
    """One guard call on `path`: "bent" (compiled, with the bent escapes:
    `escape_guard.LIVE_BENDS`), "straight" (compiled, what runs by default) or "numpy"
    (no field packed: the turns in numpy, straight escapes only)."""
    p, v, c, rows = call
    if path == "numpy":
        escape_guard.kernels_distance = _NoPack()
    escape_guard.LIVE_BENDS = path == "bent"
    try:
        t0 = time.perf_counter()
        out, changed = guard_commands(p, v, c, gf.DT_S, obs, gf.LIM, gf.BUF_M,
                                      response=RESP, in_flight=rows)
        return (time.perf_counter() - t0) * 1e3, out, changed
    finally:
        escape_guard.kernels_distance = kernels_distance
        escape_guard.LIVE_BENDS = False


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
    ms: dict[str, list[float]] = {k: [] for k in PATHS}
    heavy: dict[str, list[float]] = {k: [] for k in PATHS}
    differ = bent_changed = 0
    for k, (obs, call) in enumerate(recorded):
        got = {}
        order = PATHS[k % 3:] + PATHS[:k % 3]          # which path goes first rotates
        for path in order:
            t, out, changed = timed(gf, obs, call, path)
            got[path] = (out, changed)
            ms[path].append(t)
        if not (np.array_equal(got["straight"][0], got["numpy"][0])
                and np.array_equal(got["straight"][1], got["numpy"][1])):
            differ += 1
        if not np.array_equal(got["bent"][0], got["straight"][0]):
            bent_changed += 1
        if got["bent"][1].any() or got["straight"][1].any():
            for path in PATHS:
                heavy[path].append(ms[path][-1])
    print(f"{len(recorded)} guard calls from {len(seeds)} fields x {args.secs:g} s "
          f"({len(heavy['bent'])} replaced the command on a path)")
    print(f"least clearance flown per field (buffer {gf.BUF_M:g} m, the default guard): "
          + ", ".join(f"{m:.1f}" for m in flown) + f"; least {min(flown):.1f} m")
    for label, data in (("all calls", ms), ("heavy calls", heavy)):
        print(f"{label}:")
        print(f"  compiled, bent escapes ms  {stats(data['bent'])}")
        print(f"  compiled, straight     ms  {stats(data['straight'])}")
        print(f"  numpy turns, straight  ms  {stats(data['numpy'])}")
        if data["bent"]:
            for a, b in (("bent", "straight"), ("straight", "numpy")):
                mean = np.mean(data[a]) / np.mean(data[b])
                p99 = np.percentile(data[a], 99) / np.percentile(data[b], 99)
                print(f"  ratio {a} / {b}: mean {mean:.2f}, p99 {p99:.2f}")
    print(f"calls whose outputs differ between compiled and numpy (straight; must be 0): "
          f"{differ}")
    print(f"calls whose command the bent escapes change: {bent_changed}")
    print(f"load average (1, 5, 15 min) after: {load()}")


if __name__ == "__main__":
    main()
