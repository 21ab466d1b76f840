"""Generated worlds (tests/worlds.py): does every run keep every constraint?

    .venv/bin/python scripts/sweep_worlds.py        # worlds 0-39, rolling on and off (≈ 2 min)
    .venv/bin/python scripts/sweep_worlds.py --worlds 20-59 --rolling on
    .venv/bin/python scripts/sweep_worlds.py --set avoidance.approach_floor=0.1
    .venv/bin/python scripts/sweep_worlds.py --set avoidance.escape_guard=false  # paper's planner

Per run: feasible (companion.metrics), min clearance − buffer over the team (m), the
same for the static obstacles alone, the worst spacing margin min(min spacing − d_safe,
d_inf − max spacing) (m), the first violation, and the final radius error (the worst
UAV's |r − R| at the last sample).
Two worker processes.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from companion import metrics
from companion.scenario.overrides import parse_override
from companion.sim import simulate

ROOT = Path(__file__).resolve().parents[1]


def _worlds():
    spec = importlib.util.spec_from_file_location("worlds", ROOT / "tests" / "worlds.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def one(job):
    seed, rolling, sets = job
    sc, draws, data = _worlds().generated_world(seed, rolling=rolling, overrides=sets)
    t0 = time.perf_counter()
    run = simulate(sc)
    wall = time.perf_counter() - t0
    m = metrics.run_metrics(run)
    clear = min(u["min_clearance_m"] for u in m["uav"].values()) - sc.avoidance.buffer_m
    static = [o.id for o in sc.obstacles if o.is_static]
    clear_static = min((u["min_clearance_by_obstacle_m"][oid] for u in m["uav"].values()
                        for oid in static), default=float("inf")) - sc.avoidance.buffer_m
    c = sc.cooperation
    margin = min(min(lo - c.d_safe_m, c.d_inf_m - hi) for lo, hi in m["spacing_m"].values())
    first = ""
    for uid, u in m["uav"].items():
        if u["violations"]:
            v = u["violations"][0]
            first = f"{uid}: {v['what']} by {v['by']:.1f} at t = {v['t_start_s']:.0f} s"
            break
    if not first and m["spacing_violations"]:
        v = m["spacing_violations"][0]
        first = f"{v['what']} by {v['by']:.1f} at t = {v['t_start_s']:.0f} s"
    s = metrics.tracking_series(sc, run.uavs, run.target)
    r_err = float(np.abs(s["radius_m"][-1] - sc.tracking.standoff_radius_m).max())
    ov = len(_worlds().overlapping_models(sc))
    desc = (f"N {len(sc.uavs)}  {len(sc.obstacles):>2} obst  {ov} overlaps  "
            f"target {data['target']['position'][0][:6]!s:>6}")
    return (seed, rolling, draws, desc, m["feasible"], clear, clear_static, margin, r_err, wall,
            first)


def _range(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b) + 1)) if b else [int(a)]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", default="0-39", help="e.g. 0-19 or 3,7,10-12")
    ap.add_argument("--rolling", choices=["on", "off", "both"], default="both")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="set a scenario key on every world (TOML value), e.g. "
                         "avoidance.approach_floor=0.1")
    args = ap.parse_args(argv)
    sets = dict(parse_override(s) for s in args.set)
    modes = {"on": [True], "off": [False], "both": [True, False]}[args.rolling]
    jobs = [(w, r, sets) for w in _range(args.worlds) for r in modes]
    with ProcessPoolExecutor(args.workers) as ex:
        results = list(ex.map(one, jobs))
    for seed, rolling, draws, desc, ok, clear, c_st, margin, r_err, wall, first in results:
        print(f"world {seed:>3}  rolling {'on ' if rolling else 'off'}  {desc}  draws {draws}  "
              f"feasible {'yes' if ok else 'NO '}  clear−buf {clear:7.1f}  static {c_st:7.1f}  "
              f"spacing margin {margin:7.1f}  final |r−R| {r_err:7.1f} m  {wall:5.1f} s  {first}")
    print(f"feasible: {sum(r[4] for r in results)} of {len(results)}; static obstacles' "
          f"buffer kept: {sum(r[6] >= 0 for r in results)} of {len(results)}; "
          f"{sum(r[9] for r in results):.0f} s simulated wall time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
