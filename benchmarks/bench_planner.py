"""Benchmark one `Planner.step` (LGVF + phase + cooperation + IIFDS + eq. (3) filter).

    .venv/bin/python benchmarks/bench_planner.py [--quick] [--against REV]

Prints the median / p99 of one step for the paper's team (3 UAVs × 3 obstacles; the
target is ≤ 0.3 ms median) and a table for 3 / 10 / 30 UAVs × 1 / 10 / 50 obstacles with
the growth ratio in obstacles (time with W obstacles / time with 1). States are random
but seeded (numpy Generator, seed 7): UAVs around a target at 500–2500 m height and
cruise speed, obstacles (spheres, cylinders, cones) scattered over 8 km, half of them
moving at up to 15 m/s. Each timing is one step on a fresh snapshot; the first steps are
discarded as warm-up. A second line times a moving world: the same obstacles rebuilt
every step at new positions (as `companion sim` hands them over), so the models'
memo on their dimensions hits. `--against REV` also times companion/planner as of git
revision REV (extracted with `git show` into a temporary package) interleaved with the
working tree on the same snapshots and prints the ratio, which is what to trust on a
shared, noisy machine (`--repeat K`: each snapshot's best of K interleaved passes).
The load average is printed before and after. Only this script reads the clock.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from companion.planner.obstacles import ObstacleState
from companion.planner.params import PlannerParams
from companion.planner.planner import Planner, TeamSnapshot

SUBSTEP_S = 1.0 / 7.0  # the simulation's sub-step at ΔT = 1 s, v_max = 70 m/s


def random_obstacles(rng: np.random.Generator, w: int) -> tuple[ObstacleState, ...]:
    out = []
    for i in range(w):
        shape = ("sphere", "cylinder", "cone")[i % 3]
        xy = rng.uniform(-4000, 4000, size=2)
        vel = np.r_[rng.uniform(-15, 15, size=2), 0.0] if rng.random() < 0.5 else np.zeros(3)
        if shape == "sphere":
            out.append(ObstacleState(f"o{i}", shape, np.r_[xy, rng.uniform(300, 1500)], vel,
                                     radius_m=float(rng.uniform(150, 600))))
        else:
            out.append(ObstacleState(f"o{i}", shape, np.r_[xy, 0.0], vel,
                                     radius_m=float(rng.uniform(150, 600)),
                                     height_m=float(rng.uniform(800, 3000))))
    return tuple(out)


def random_snapshot(rng: np.random.Generator, n: int, w: int) -> TeamSnapshot:
    r = rng.uniform(300, 2500, size=n)
    phi = rng.uniform(-math.pi, math.pi, size=n)
    pos = np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(500, 2500, size=n)], axis=1)
    psi = rng.uniform(-math.pi, math.pi, size=n)
    vel = np.stack([50 * np.cos(psi), 50 * np.sin(psi), rng.uniform(-5, 5, size=n)], axis=1)
    return TeamSnapshot(t_s=float(rng.uniform(0, 300)), positions_m=pos, velocities_mps=vel,
                        target_position_m=np.zeros(3),
                        target_velocity_mps=np.r_[rng.uniform(-20, 20, size=2), 0.0],
                        obstacles=random_obstacles(rng, w))


def moved_snapshot(rng: np.random.Generator, snap: TeamSnapshot, dt_s: float) -> TeamSnapshot:
    """A new random team with snap's obstacles moved on by dt_s (new states, same dims)."""
    fresh = random_snapshot(rng, snap.n_uavs, 0)
    obst = tuple(ObstacleState(o.id, o.shape, o.reference_m + o.velocity_mps * dt_s,
                               o.velocity_mps, o.radius_m, o.height_m, o.size_m, o.exponents)
                 for o in snap.obstacles)
    return TeamSnapshot(fresh.t_s, fresh.positions_m, fresh.velocities_mps,
                        fresh.target_position_m, fresh.target_velocity_mps, obst)


def time_moving(n: int, w: int, reps: int, seed: int = 7) -> np.ndarray:
    """Seconds of `reps` single steps on a moving world (same obstacles, new states)."""
    rng = np.random.default_rng(seed)
    planner = Planner(PlannerParams(n_uavs=n))
    snaps = [random_snapshot(rng, n, w)]
    for _ in range(reps + 4):
        snaps.append(moved_snapshot(rng, snaps[-1], SUBSTEP_S))
    out = np.empty(reps)
    for k, snap in enumerate(snaps):
        t0 = time.perf_counter()
        planner.step(snap, SUBSTEP_S)
        dt = time.perf_counter() - t0
        if k >= 5:
            out[k - 5] = dt
    return out


def _old_planner(rev: str, tmp: Path) -> tuple:
    """companion/planner as of git revision `rev`, importable as `bench_old.planner`."""
    root = Path(__file__).resolve().parent.parent
    names = subprocess.run(["git", "ls-tree", "--name-only", f"{rev}:companion/planner"],
                           cwd=root, check=True, capture_output=True, text=True).stdout.split()
    pkg = tmp / "bench_old" / "planner"
    pkg.mkdir(parents=True)
    (tmp / "bench_old" / "__init__.py").write_text("")
    for name in names:
        if name.endswith(".py"):
            src = subprocess.run(["git", "show", f"{rev}:companion/planner/{name}"], cwd=root,
                                 check=True, capture_output=True, text=True).stdout
            (pkg / name).write_text(src.replace("companion.planner", "bench_old.planner"))
    sys.path.insert(0, str(tmp))
    return importlib.import_module("bench_old.planner.planner"), importlib.import_module(
        "bench_old.planner.obstacles"), importlib.import_module("bench_old.planner.params")


def time_against(rev: str, n: int, w: int, reps: int, seed: int = 7, repeat: int = 1
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(old, new) seconds per step, interleaved on the same snapshots; repeat > 1: each
    snapshot's best of `repeat` passes (alternating which planner goes first), which
    filters the other jobs' load out of both (the later passes find the obstacle models
    memoised: the ratio is then that of the memo-hit path)."""
    with tempfile.TemporaryDirectory() as tmp:
        old_pl, old_obs, old_par = _old_planner(rev, Path(tmp))
        rng = np.random.default_rng(seed)
        snaps = [random_snapshot(rng, n, w) for _ in range(reps + 5)]
        olds = [old_pl.TeamSnapshot(s.t_s, s.positions_m, s.velocities_mps,
                                    s.target_position_m, s.target_velocity_mps,
                                    tuple(old_obs.ObstacleState(o.id, o.shape, o.reference_m,
                                                                o.velocity_mps, o.radius_m,
                                                                o.height_m, o.size_m,
                                                                o.exponents)
                                          for o in s.obstacles)) for s in snaps]
        old = old_pl.Planner(old_par.PlannerParams(n_uavs=n))
        new = Planner(PlannerParams(n_uavs=n))
        t_old, t_new = np.full(reps, np.inf), np.full(reps, np.inf)
        for r in range(repeat):
            for k, (snap, osnap) in enumerate(zip(snaps, olds, strict=True)):
                first_old = (k + r) % 2 == 0      # alternate: the second runs warmer
                t0 = time.perf_counter()
                if first_old:
                    old.step(osnap, SUBSTEP_S)
                else:
                    new.step(snap, SUBSTEP_S)
                t1 = time.perf_counter()
                if first_old:
                    new.step(snap, SUBSTEP_S)
                else:
                    old.step(osnap, SUBSTEP_S)
                t2 = time.perf_counter()
                if k >= 5:
                    a, b = (t1 - t0, t2 - t1) if first_old else (t2 - t1, t1 - t0)
                    t_old[k - 5], t_new[k - 5] = min(t_old[k - 5], a), min(t_new[k - 5], b)
        return t_old, t_new


def time_step(n: int, w: int, reps: int, seed: int = 7) -> np.ndarray:
    """Seconds of `reps` single steps (n UAVs, w obstacles), after 5 warm-up steps."""
    rng = np.random.default_rng(seed)
    planner = Planner(PlannerParams(n_uavs=n))
    snaps = [random_snapshot(rng, n, w) for _ in range(reps + 5)]
    out = np.empty(reps)
    for k, snap in enumerate(snaps):
        t0 = time.perf_counter()
        planner.step(snap, SUBSTEP_S)
        dt = time.perf_counter() - t0
        if k >= 5:
            out[k - 5] = dt
    return out


def time_guard(n: int, w: int, reps: int, seed: int = 7
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(off, on, static) seconds per step of the paper's planner, of the same planner with
    the escape guard (`avoidance.escape_guard`, a scenario's default, moving threats
    judged where they are: `guard_movers`) and with the guard on static obstacles alone,
    interleaved on the same snapshots, rotating which goes first."""
    rng = np.random.default_rng(seed)
    planners = {"off": Planner(PlannerParams(n_uavs=n)),
                "on": Planner(PlannerParams(n_uavs=n, escape_guard=True)),
                "static": Planner(PlannerParams(n_uavs=n, escape_guard=True,
                                                guard_movers=False))}
    names = list(planners)
    snaps = [random_snapshot(rng, n, w) for _ in range(reps + 5)]
    out = {name: np.empty(reps) for name in names}
    for k, snap in enumerate(snaps):
        for j in range(len(names)):
            name = names[(k + j) % len(names)]
            t0 = time.perf_counter()
            planners[name].step(snap, SUBSTEP_S)
            if k >= 5:
                out[name][k - 5] = time.perf_counter() - t0
    return out["off"], out["on"], out["static"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    ap.add_argument("--against", metavar="REV", help="also time companion/planner at git "
                    "revision REV, interleaved, and print the ratio")
    ap.add_argument("--repeat", type=int, default=1, metavar="K", help="with --against: "
                    "each snapshot's best of K interleaved passes (default 1)")
    args = ap.parse_args(argv)
    scale = 0.1 if args.quick else 1.0
    print("load average (1, 5, 15 min) before: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))

    t = time_step(3, 3, int(2000 * scale)) * 1e3
    med = float(np.median(t))
    print(f"Planner.step, 3 UAVs x 3 obstacles: median {med:.3f} ms, "
          f"p99 {np.percentile(t, 99):.3f} ms over {len(t)} steps "
          f"(target <= 0.3 ms median: {'met' if med <= 0.3 else 'NOT met'})")
    tm = time_moving(3, 3, int(2000 * scale)) * 1e3
    print(f"Planner.step, 3 UAVs x 3 moving obstacles (same obstacles, new states each step): "
          f"median {float(np.median(tm)):.3f} ms, p99 {np.percentile(tm, 99):.3f} ms")
    g_off, g_on, g_st = (x * 1e3 for x in time_guard(3, 3, int(2000 * scale)))
    print(f"with the escape guard (the scenario default), interleaved on the same snapshots: "
          f"median {float(np.median(g_on)):.3f} ms, p99 {np.percentile(g_on, 99):.3f} ms; "
          f"guard off {float(np.median(g_off)):.3f} ms; ratio "
          f"{float(np.median(g_on)) / float(np.median(g_off)):.2f}; the guard on static "
          f"obstacles alone (guard_movers = false) {float(np.median(g_st)):.3f} ms")
    if args.against:
        t_old, t_new = time_against(args.against, 3, 3, int(2000 * scale),
                                    repeat=args.repeat)
        mo, mn = float(np.median(t_old)) * 1e3, float(np.median(t_new)) * 1e3
        best = f", best of {args.repeat} per snapshot" if args.repeat > 1 else ""
        print(f"interleaved on the same snapshots{best}: {args.against} median {mo:.3f} ms, "
              f"working tree {mn:.3f} ms, ratio {mn / mo:.3f}")
    print()
    ws = (1, 10, 50)
    print(f"{'UAVs':>5} | " + " | ".join(f"W={w:<3} median ms" for w in ws)
          + " | growth W=10/W=1 | growth W=50/W=1")
    for n in (3, 10, 30):
        reps = max(20, int((600 if n < 30 else 150) * scale))
        meds = [float(np.median(time_step(n, w, reps))) * 1e3 for w in ws]
        print(f"{n:>5} | " + " | ".join(f"{m:>15.3f}" for m in meds)
              + f" | {meds[1] / meds[0]:>15.2f} | {meds[2] / meds[0]:>15.2f}")
    print("load average (1, 5, 15 min) after: " + ", ".join(f"{x:.2f}" for x in os.getloadavg()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
