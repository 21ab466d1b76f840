"""6.3 over team sizes × rolling-search seeds (and generated starts): does every run keep
every constraint?

    .venv/bin/python scripts/sweep_team_sizes.py                  # N 2,3,4,6 × seeds 0-3 + off
    .venv/bin/python scripts/sweep_team_sizes.py --sizes 4 --seeds 0,1,2,3,4,5,6,7
    .venv/bin/python scripts/sweep_team_sizes.py --starts 4 --seeds off   # generated starts
    .venv/bin/python scripts/sweep_team_sizes.py --set avoidance.escape_guard=false  # paper

The team is the scenario's UAVs plus the starts of tests/test_paper_scenarios.py
(EXTRA_STARTS), as `test_63_with_other_team_sizes` builds it; "off" is rolling disabled.
`--starts K`: each run is repeated on the generated start sets 0 … K−1 of that test file
(`generated_starts`: uniform ±300 m / ±200 m offsets from default_rng(k), a set that breaks
a constraint at t = 0 redrawn). Per run: feasible (companion.metrics), min clearance −
buffer over the team (m), worst spacing margin min(min spacing − d_safe, d_inf − max
spacing) (m) and the first violation. Two worker processes; about 80 s for the default
sweep on 2 cores.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from companion import metrics
from companion.planner.rolling import make_settings_fn, scenario_config
from companion.scenario.overrides import parse_override
from companion.sim import simulate

ROOT = Path(__file__).resolve().parents[1]


def _tests():
    spec = importlib.util.spec_from_file_location(
        "paper_scenarios", ROOT / "tests" / "test_paper_scenarios.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def one(job: tuple[int, int | None, int | None, dict]) -> tuple:
    n, seed, start_set, sets = job
    tests = _tests()
    sc = tests.team_scenario(n, seed is not None, start_set)
    if sets:
        sc = tests._edit(sc, **{k.replace(".", "__", 1): v for k, v in sets.items()})
    if seed is None:
        run = simulate(sc)
    else:
        cfg = scenario_config(sc, seed=seed)
        run = simulate(sc, settings_fn=make_settings_fn(sc, config=cfg))
    m = metrics.run_metrics(run)
    clear = min(u["min_clearance_m"] for u in m["uav"].values()) - sc.avoidance.buffer_m
    c = sc.cooperation
    spc = [r for r in m["spacing_m"].values() if r]
    lo = min(r[0] for r in spc) if spc else float("inf")
    hi = max(r[1] for r in spc) if spc else float("-inf")
    margin = min(lo - c.d_safe_m, c.d_inf_m - hi)
    bad = [v for u in m["uav"].values() for v in u["violations"]] + list(m["spacing_violations"])
    first = (f"{bad[0]['what']} by {bad[0]['by']:.1f} at t = {bad[0]['t_worst_s']:g} s"
             if bad else "")
    return n, seed, start_set, bool(m["feasible"]), clear, margin, first


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="2,3,4,6")
    ap.add_argument("--seeds", default="0,1,2,3", help="rolling seeds, 'off' allowed")
    ap.add_argument("--no-off", action="store_true", help="skip the rolling-off runs")
    ap.add_argument("--starts", type=int, default=0,
                    help="K > 0: run on generated start sets 0 … K−1 instead of the test's")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="set a scenario key on every run (TOML value), e.g. "
                         "avoidance.escape_guard=false (the paper's planner)")
    args = ap.parse_args(argv)
    overrides = dict(parse_override(s) for s in args.set)
    sizes = [int(x) for x in args.sizes.split(",")]
    seeds: list[int | None] = [None if x == "off" else int(x) for x in args.seeds.split(",")]
    if not args.no_off and None not in seeds:
        seeds.append(None)
    sets: list[int | None] = list(range(args.starts)) if args.starts else [None]
    jobs = [(n, s, k, overrides) for n in sizes for s in seeds for k in sets]
    with ProcessPoolExecutor(args.workers) as ex:
        results = list(ex.map(one, jobs))
    for n, s, k, ok, clear, margin, first in results:
        where = "" if k is None else f"  starts {k:>2}"
        print(f"N = {n}  seed {'off' if s is None else s:>3}{where}  feasible "
              f"{'yes' if ok else 'NO '}  clearance − buffer {clear:7.1f} m  spacing margin "
              f"{margin:7.1f} m  {first}")
    print(f"feasible: {sum(r[3] for r in results)} of {len(results)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
