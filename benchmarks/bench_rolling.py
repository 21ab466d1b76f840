"""Benchmark of the rolling optimisation (issue 3): T_p per planning step.

`python benchmarks/bench_rolling.py` replays the 6.4 scenario (3 UAVs) without
rolling to record the team snapshots, then times one `settings_fn` call (prediction +
batched rollout + search) on every recorded ΔT snapshot at N = 1, 3, 5, 7, printing
median / p99 / max over the steps where the search ran (and over all steps), each step
timed as the best of 3 calls (the machine is shared: the minimum filters other load). Then the
growth of T_p at N = 5 with the UAV count (2, 3, 5) and the obstacle count (the random
field's count 4, 8, 16), and on the 6.2 trap (1 UAV, the probe on). Timing is
`time.perf_counter`; figures depend on the machine's load (this one is shared).

`python benchmarks/bench_rolling.py --against REV [--horizon N]` instead times the
settings hook of companion/planner as of git revision REV (extracted as in
bench_planner.py) interleaved with the working tree's on the same 6.4 snapshots (one
call each per step, alternating which goes first), checks that both return the same
ρ, σ, θ bit for bit, and prints the medians and p99 of the searching steps and their
ratio: the figure to trust on a shared machine. `--check` replays the same steps (and the
trap) with every rollout run twice, on the shared-geometry path and on the reference path
(`rolling_rollout._SHARED_GEOMETRY = False`: `iifds.modulate` per UAV), and counts the
rollouts whose arrays differ in any bit (after a merge that touches `iifds`, run it).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.planner.planner import TeamSnapshot
from companion.planner.rolling import make_settings_fn, scenario_config
from companion.scenario import load_scenario, scenario_from_dict
from companion.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs" / "scenarios" / "paper-6.4.toml"
TRAP = ROOT / "configs" / "scenarios" / "paper-6.2-trap.toml"


def record_snapshots(sc) -> list[TeamSnapshot]:
    """The snapshot at the start of every ΔT of a run (the settings hook sees these)."""
    snaps: list[TeamSnapshot] = []

    def grab(snap):
        snaps.append(snap)
        return None

    simulate(sc, horizon=1, settings_fn=grab)
    return snaps


def record_rolling_snapshots(sc) -> list[TeamSnapshot]:
    """As record_snapshots, on a run flown with the rolling search (the trap: without
    it the UAV goes somewhere else entirely)."""
    snaps: list[TeamSnapshot] = []
    inner = make_settings_fn(sc)

    def grab(snap):
        snaps.append(snap)
        return inner(snap)

    simulate(sc, settings_fn=grab)
    return snaps


def time_horizon(sc, snaps, n: int, repeat: int = 3) -> tuple[np.ndarray, np.ndarray]:
    fn = make_settings_fn(sc, horizon=n, config=scenario_config(sc, n))
    all_ms, hit = [], []
    for snap in snaps:
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn(snap)
            best = min(best, time.perf_counter() - t0)
        all_ms.append(best * 1e3)
        hit.append(bool(fn.optimizer.last_info["searched"]))
    a = np.array(all_ms)
    return a, a[np.array(hit)]


def stats(x: np.ndarray) -> str:
    if not x.size:
        return "      –        –        –"
    return "{:8.2f} {:8.2f} {:8.2f}".format(*np.percentile(x, [50, 99, 100]))


def with_team(sc, n_uavs: int):
    base = sc.uavs
    uavs = [base[k % len(base)] for k in range(n_uavs)]
    uavs = [replace(u, id=f"uav{k + 1}", start_m=(u.start_m[0], u.start_m[1] + 250.0 * (k // 3),
                                                   u.start_m[2])) for k, u in enumerate(uavs)]
    gains = tuple(sc.tracking.phase_gains) + (sc.tracking.phase_gains[-1],) * n_uavs
    return replace(sc, uavs=tuple(uavs),
                   tracking=replace(sc.tracking, phase_gains=gains[: n_uavs - 1]))


def with_obstacles(count: int):
    import tomllib

    data = tomllib.loads(SCENARIO.read_text())
    data["obstacles_random"]["count"] = count
    return scenario_from_dict(data, f"{SCENARIO.name} (count={count})")


def against(rev: str, n: int) -> int:
    """Interleaved A/B of the settings hook, REV against the working tree (see module doc)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_planner import _old_planner

    sc = load_scenario(SCENARIO)
    snaps = record_snapshots(sc)
    with tempfile.TemporaryDirectory() as tmp:
        _old_planner(rev, Path(tmp))
        import importlib

        old_rolling = importlib.import_module("bench_old.planner.rolling")
        fns = (old_rolling.make_settings_fn(sc, horizon=n, config=scenario_config(sc, n)),
               make_settings_fn(sc, horizon=n, config=scenario_config(sc, n)))
        t = np.zeros((2, len(snaps)))
        hit = np.zeros(len(snaps), dtype=bool)
        same = 0
        for k, snap in enumerate(snaps):
            outs = [None, None]
            for which in ((0, 1) if k % 2 == 0 else (1, 0)):
                t0 = time.perf_counter()
                outs[which] = fns[which](snap)
                t[which, k] = time.perf_counter() - t0
            hit[k] = bool(fns[1].optimizer.last_info["searched"])
            same += all(np.array_equal(getattr(outs[0], f), getattr(outs[1], f))
                        for f in ("rho", "sigma", "theta_rad"))
    t_old, t_new = t[0, hit] * 1e3, t[1, hit] * 1e3
    print(f"6.4, N = {n}, {hit.sum()} searching of {len(snaps)} steps; identical ρ, σ, θ "
          f"on {same} of {len(snaps)}")
    print(f"  {rev}: p50 {np.median(t_old):.2f} p99 {np.percentile(t_old, 99):.2f} ms | "
          f"working tree: p50 {np.median(t_new):.2f} p99 {np.percentile(t_new, 99):.2f} ms | "
          f"ratio of medians {np.median(t_new) / np.median(t_old):.3f}, of sums "
          f"{t_new.sum() / t_old.sum():.3f}")
    return 0 if same == len(snaps) else 1


def check() -> int:
    """Every rollout of the 6.4 replay (N = 5) and of the trap on both paths, compared."""
    import companion.planner.rolling as rolling
    import companion.planner.rolling_probe as rp
    import companion.planner.rolling_rollout as rr

    fast = rolling.rollout
    count = {"calls": 0, "differ": 0}

    def both(*args, **kw):
        rr._SHARED_GEOMETRY = rp._INLINE_MODULATE = False
        try:
            ref = fast(*args, **kw)
        finally:
            rr._SHARED_GEOMETRY = rp._INLINE_MODULATE = True
        out = fast(*args, **kw)
        count["calls"] += 1
        for name in ("positions_m", "speeds_cmd_mps", "gamma_real", "probe_m", "gamma_probe",
                     "speeds_law_mps"):
            a, b = getattr(ref, name), getattr(out, name)
            if (a is None) != (b is None) or (a is not None and not np.array_equal(a, b)):
                count["differ"] += 1
                break
        return out

    fast_probe = rolling.probe

    def both_probe(*args, **kw):
        rp._INLINE_MODULATE = False
        try:
            ref = fast_probe(*args, **kw)
        finally:
            rp._INLINE_MODULATE = True
        out = fast_probe(*args, **kw)
        count["calls"] += 1
        count["differ"] += not all(np.array_equal(a, b) for a, b in zip(ref, out, strict=True))
        return out

    rolling.rollout, rolling.probe = both, both_probe
    try:
        sc = load_scenario(SCENARIO)
        fn = make_settings_fn(sc, horizon=5, config=scenario_config(sc, 5))
        for snap in record_snapshots(sc):
            fn(snap)
        trap = load_scenario(TRAP)
        snaps = record_rolling_snapshots(trap)
        fn = make_settings_fn(trap)
        for snap in snaps:
            fn(snap)
    finally:
        rolling.rollout, rolling.probe = fast, fast_probe
    print(f"{count['calls']} rollouts and probes (6.4 N = 5 and the trap) on both paths: "
          f"{count['differ']} differ")
    return 0 if count["differ"] == 0 else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", metavar="REV", help="interleaved A/B against git revision "
                    "REV's companion/planner on the 6.4 snapshots (only that)")
    ap.add_argument("--horizon", type=int, default=5, help="N for --against (default 5)")
    ap.add_argument("--check", action="store_true", help="compare the rollout's shared-"
                    "geometry path with the reference path bit for bit (only that)")
    args = ap.parse_args(argv)
    if args.check:
        return check()
    if args.against:
        return against(args.against, args.horizon)
    sc = load_scenario(SCENARIO)
    snaps = record_snapshots(sc)
    print(f"6.4, 3 UAVs, {len(sc.obstacles)} obstacles, {len(snaps)} ΔT steps")
    print("   N | searching: p50      p99      max  (ms) | all steps: p50      p99      max")
    for n in (1, 3, 5, 7):
        a, h = time_horizon(sc, snaps, n)
        print(f"{n:4d} | {stats(h)}        | {stats(a)}   ({h.size} searched)")
    print("\nN = 5, growth with the UAV count (searching steps, ms)")
    for k in (2, 3, 5):
        s2 = with_team(sc, k)
        a, h = time_horizon(s2, record_snapshots(s2), 5)
        print(f"  {k} UAVs | {stats(h)}")
    print("\nN = 5, growth with the random obstacle count (searching steps, ms)")
    for c in (4, 8, 16):
        s3 = with_obstacles(c)
        a, h = time_horizon(s3, record_snapshots(s3), 5)
        print(f"  {len(s3.obstacles):2d} obstacles | {stats(h)}")
    trap = load_scenario(TRAP)
    a, h = time_horizon(trap, record_rolling_snapshots(trap), 5)
    print(f"\n6.2 trap, 1 UAV, goal guidance with the cost-to-go probe, N = 5 (ms)\n"
          f"  searching | {stats(h)}   all | {stats(a)}   ({h.size} searched)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
