"""Seeded planner inputs for the live path's tests and benchmarks: a team placed beside
a scenario's obstacles, flying at them, with the live escape guard's vehicle model and
commands in flight (tests/runtime/test_plan_worker.py, benchmarks/bench_plan_worker.py)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.planner.escape_lagged import VehicleResponse
from companion.planner.planner import TeamSnapshot
from companion.sim import _obstacle_states, guidance_obstacles

#: the guard's vehicle model for these cases (a vehicle 0.3 s late)
RESP = VehicleResponse(latency_s=0.3)


def beside_obstacles(sc: Any, rng: np.random.Generator, n: int, n_uavs: int | None = None,
                     spread_m: float = 400.0) -> list[tuple[tuple, dict]]:
    """n (args, kwargs) of `Planner.step` for sc's team (or n_uavs UAVs): each UAV
    0–spread_m outside a random obstacle's buffer at 400–1200 m, flying at it at
    30–70 m/s, with two commands in flight (its own velocity)."""
    states, _ = _obstacle_states(sc, 0.0, {}, None)
    target = np.asarray(sc.target.motion.position_m(0.0), dtype=float).reshape(3)
    out = []
    for _ in range(n):
        pos, vel, flying = [], [], []
        for _u in range(len(sc.uavs) if n_uavs is None else n_uavs):
            ob = states[rng.integers(len(states))]
            a = rng.uniform(0.0, 2.0 * math.pi)
            r = (getattr(ob, "radius_m", 200.0) + sc.avoidance.buffer_m
                 + rng.uniform(0.0, spread_m))
            p = np.asarray(ob.reference_m, dtype=float) + [r * math.cos(a), r * math.sin(a), 0]
            p[2] = rng.uniform(400.0, 1200.0)
            v = -rng.uniform(30.0, 70.0) * np.array([math.cos(a), math.sin(a), 0.0])
            pos.append(p)
            vel.append(v)
            flying.append(np.array([[0.25, *v], [0.1, *v]]))
        snap = TeamSnapshot(t_s=0.0, positions_m=np.array(pos), velocities_mps=np.array(vel),
                            target_position_m=target, target_velocity_mps=np.zeros(3),
                            obstacles=guidance_obstacles(sc, states, None))
        out.append(((snap, float(sc.dt_s), None),
                    {"guard_obstacles": tuple(states), "in_flight": flying,
                     "guard_response": RESP}))
    return out
