"""Benchmark of the live escape guard's flees from moving threats (issue 2): the cost of
one guarded UAV's plan with a threat coming for it, with the flees and on the threat's
snapshot alone.

`python benchmarks/bench_flee.py` flies the bundled emulator's fixed wing, steered *at*
a cylinder threat coming for it (tests/guarded_flight.py, `fly_chased`: the live guard
with the vehicle's response on every 0.1 s tick, eq. (3) over ΔT = 1 s), over seeded
chases (threat radius 150–450 m, speed 3–25 m/s, any heading and direction). Every guard
call of the flight with the flees is recorded, then replayed with the flees and without
(`escape_guard.FLEE`), interleaved call by call (which goes first alternates). Prints,
per variant, mean / p50 / p90 / p99 / max ms per call over all calls and over the calls
a threat is near enough to be fled (the ones the flees add work to), their ratio, and
the least true-surface clearance flown per chase with each (buffer 60 m). `--quick`:
3 chases.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from companion.planner import escape_guard
from companion.planner.escape_guard import guard_commands
from companion.planner.escape_lagged import VehicleResponse

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_guard import _load_flights, load, stats  # noqa: E402

RESP = VehicleResponse()


def timed(gf, call, flee: bool) -> float:
    p, v, c, threat = call
    escape_guard.FLEE = flee
    t0 = time.perf_counter()
    guard_commands(p, v, c, gf.DT_S, [threat], gf.LIM, gf.BUF_M, response=RESP,
                   frozen_movers=True)
    return (time.perf_counter() - t0) * 1e3


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 chases instead of 8")
    args = ap.parse_args(argv)
    gf = _load_flights()
    print(f"load average (1, 5, 15 min) before: {load()}")
    rng = np.random.default_rng(11)
    chases = [(float(rng.uniform(-180, 180)), float(rng.uniform(150, 450)),
               float(rng.uniform(3, 25)), float(rng.uniform(-180, 180)))
              for _ in range(3 if args.quick else 8)]
    recorded, flown = [], []
    try:
        for chase in chases:
            calls: list = []
            escape_guard.FLEE = True
            with_flee = gf.fly_chased(*chase, RESP, calls=calls)
            escape_guard.FLEE = False
            flown.append((with_flee, gf.fly_chased(*chase, RESP)))
            recorded += calls
        ms: dict[bool, list[float]] = {True: [], False: []}
        near: list[int] = []
        for k, call in enumerate(recorded):
            for flee in ((True, False) if k % 2 == 0 else (False, True)):
                ms[flee].append(timed(gf, call, flee))
            p, threat = call[0][0], call[3]
            d = float(np.hypot(*(p[:2] - np.asarray(threat.reference_m)[:2]))) - threat.radius_m
            if d < 1000.0:
                near.append(k)
    finally:
        escape_guard.FLEE = True
    print(f"{len(recorded)} guard calls from {len(chases)} chases x 60 s "
          f"({len(near)} with the threat within 1 km)")
    for label, idx in (("all calls", range(len(recorded))), ("threat within 1 km", near)):
        on = [ms[True][k] for k in idx]
        off = [ms[False][k] for k in idx]
        print(f"{label}:")
        print(f"  flees         ms  {stats(on)}")
        print(f"  snapshot only ms  {stats(off)}")
        if on:
            print(f"  ratio flees / snapshot: mean {np.mean(on) / np.mean(off):.2f}, "
                  f"p99 {np.percentile(on, 99) / np.percentile(off, 99):.2f}")
    print("least clearance flown per chase (m; buffer 60), flees / snapshot only: "
          + ", ".join(f"{a:.1f} / {b:.1f}" for a, b in flown))
    print(f"load average (1, 5, 15 min) after: {load()}")


if __name__ == "__main__":
    main()
