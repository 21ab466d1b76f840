"""Benchmark one `Planner.step` (LGVF + phase + cooperation + IIFDS + eq. (3) filter).

    .venv/bin/python benchmarks/bench_planner.py [--quick]

Prints the median / p99 of one step for the paper's team (3 UAVs × 3 obstacles; the
target is ≤ 0.3 ms median) and a table for 3 / 10 / 30 UAVs × 1 / 10 / 50 obstacles with
the growth ratio in obstacles (time with W obstacles / time with 1). States are random
but seeded (numpy Generator, seed 7): UAVs around a target at 500–2500 m height and
cruise speed, obstacles (spheres, cylinders, cones) scattered over 8 km, half of them
moving at up to 15 m/s. Each timing is one step on a fresh snapshot; the first steps are
discarded as warm-up. Only this script reads the clock.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke run)")
    args = ap.parse_args(argv)
    scale = 0.1 if args.quick else 1.0

    t = time_step(3, 3, int(2000 * scale)) * 1e3
    med = float(np.median(t))
    print(f"Planner.step, 3 UAVs x 3 obstacles: median {med:.3f} ms, "
          f"p99 {np.percentile(t, 99):.3f} ms over {len(t)} steps "
          f"(target <= 0.3 ms median: {'met' if med <= 0.3 else 'NOT met'})")
    print()
    ws = (1, 10, 50)
    print(f"{'UAVs':>5} | " + " | ".join(f"W={w:<3} median ms" for w in ws)
          + " | growth W=10/W=1 | growth W=50/W=1")
    for n in (3, 10, 30):
        reps = max(20, int((600 if n < 30 else 150) * scale))
        meds = [float(np.median(time_step(n, w, reps))) * 1e3 for w in ws]
        print(f"{n:>5} | " + " | ".join(f"{m:>15.3f}" for m in meds)
              + f" | {meds[1] / meds[0]:>15.2f} | {meds[2] / meds[0]:>15.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
