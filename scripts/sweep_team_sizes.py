"""6.3 over team sizes × rolling-search seeds: does every run keep every constraint?

    .venv/bin/python scripts/sweep_team_sizes.py                  # N 2,3,4,6 × seeds 0-3 + off
    .venv/bin/python scripts/sweep_team_sizes.py --sizes 4 --seeds 0,1,2,3,4,5,6,7

The team is the scenario's UAVs plus the starts of tests/test_paper_scenarios.py
(EXTRA_STARTS), as `test_63_with_other_team_sizes` builds it; "off" is rolling disabled.
Per run: feasible (companion.metrics), min clearance − buffer over the team (m) and the
first violation. Two worker processes; about 80 s for the default sweep on 2 cores.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from companion import metrics
from companion.planner.rolling import RollingConfig, make_settings_fn
from companion.scenario import load_scenario, scenario_from_dict, scenario_to_toml
from companion.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs" / "scenarios" / "paper-6.3.toml"
EXTRA_STARTS = [[300, 700, 1200], [0, 900, 1700], [300, 1100, 2200]]


def team(n: int, rolling: bool):
    data = tomllib.loads(scenario_to_toml(load_scenario(SCENARIO)))
    uavs = data["uav"]
    data["uav"] = (uavs + [{"id": f"uav{len(uavs) + 1 + i}", "start": s, "heading_deg": 0.0}
                           for i, s in enumerate(EXTRA_STARTS)])[:n]
    data["rolling"]["enabled"] = rolling
    return scenario_from_dict(data, source=f"{SCENARIO.name} (N = {n})")


def one(job: tuple[int, int | None]) -> tuple[int, int | None, bool, float, str]:
    n, seed = job
    sc = team(n, seed is not None)
    if seed is None:
        run = simulate(sc)
    else:
        cfg = RollingConfig(horizon=sc.rolling.horizon, seed=seed)
        run = simulate(sc, settings_fn=make_settings_fn(sc, config=cfg))
    m = metrics.run_metrics(run)
    clear = min(u["min_clearance_m"] for u in m["uav"].values()) - sc.avoidance.buffer_m
    bad = [v for u in m["uav"].values() for v in u["violations"]] + list(m["spacing_violations"])
    first = (f"{bad[0]['what']} by {bad[0]['by']:.1f} at t = {bad[0]['t_worst_s']:g} s"
             if bad else "")
    return n, seed, bool(m["feasible"]), clear, first


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="2,3,4,6")
    ap.add_argument("--seeds", default="0,1,2,3")
    ap.add_argument("--no-off", action="store_true", help="skip the rolling-off runs")
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.sizes.split(",")]
    seeds: list[int | None] = [int(x) for x in args.seeds.split(",")]
    if not args.no_off:
        seeds.append(None)
    jobs = [(n, s) for n in sizes for s in seeds]
    with ProcessPoolExecutor(2) as ex:
        results = list(ex.map(one, jobs))
    for n, s, ok, clear, first in results:
        print(f"N = {n}  seed {'off' if s is None else s:>3}  feasible {'yes' if ok else 'NO '}"
              f"  clearance − buffer {clear:7.1f} m  {first}")
    print(f"feasible: {sum(r[2] for r in results)} of {len(results)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
