"""A guarded flight in closed loop with the bundled emulator's fixed wing, and the dense
fields it is flown through. Shared by tests/planner/test_escape_lagged.py and
benchmarks/bench_guard.py.

`fly_guarded`: sim_vehicle.dynamics at 50 Hz, a guidance blind to the obstacles
("straight at the goal at `speed`"), eq. (3) over ΔT = 1 s, the escape guard with a
vehicle model on every 0.1 s tick, each command taking effect `latency_s` after the
state it answers was measured (a queue of the emulator's sub-steps). With `in_flight`
the guard is told the commands already sent, from a `SentLog`, as the live runtime
tells it.

`fly_chased`: the same fixed wing steered *at* a cylinder threat coming for it
(`chasing_threat`), the live guard with the threat as it stands and its flees
(escape_flee.py). Shared by tests/planner/test_escape_flee.py and benchmarks/bench_flee.py.

`dense_field(seed)`: 8 cylinders (radius 150–400 m) in a 1.6 × 2.4 km box 1.5 km ahead,
centres at least 250 m apart (redrawn otherwise), so the gaps are narrower than the
70 m/s turn circle (the kind of field generated world 12 flew into); the start leaves
room to turn. The rule was written before any outcome was looked at.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.geometry import signed_distance_m
from companion.planner.escape_guard import guard_commands
from companion.planner.escape_lagged import SentLog, VehicleResponse
from companion.planner.limits import FlightLimits, limit_velocity
from companion.planner.obstacles import ObstacleState
from sim_vehicle.dynamics import Command, DynamicsParams, VehicleState, step

LIM = FlightLimits()
EMU = DynamicsParams()
BUF_M = 60.0
DT_S = 1.0          # the planning step ΔT the runtime limits eq. (3) over
TICK_S = 0.1
SUBSTEP_S = 0.02


def cylinder(i: str, x: float, y: float, r: float, height_m: float = 2000.0) -> ObstacleState:
    return ObstacleState(id=i, shape="cylinder", reference_m=[x, y, 0.0],
                         velocity_mps=(0.0, 0.0, 0.0), radius_m=r, height_m=height_m)


def clearance_m(obstacles: list[ObstacleState], p: Any) -> float:
    """The least true-surface distance of p to the obstacles (m)."""
    return min(float(signed_distance_m(o, o.reference_m, np.asarray(p, dtype=float)))
               for o in obstacles)


def dense_field(seed: int) -> tuple[list[ObstacleState], list[float], float, list[float]]:
    """(obstacles, start, heading, goal) of dense field `seed` (module docstring)."""
    rng = np.random.default_rng(seed)
    obs: list[ObstacleState] = []
    while len(obs) < 8:
        x, y = rng.uniform(1500.0, 3100.0), rng.uniform(-1200.0, 1200.0)
        if all(math.hypot(x - o.reference_m[0], y - o.reference_m[1]) >= 250.0 for o in obs):
            obs.append(cylinder(f"c{len(obs)}", x, y, float(rng.uniform(150.0, 400.0)),
                                height_m=2500.0))
    p0 = [0.0, float(rng.uniform(-300.0, 300.0)), 1000.0]
    goal = [5000.0, float(rng.uniform(-800.0, 800.0)), 1000.0]
    return obs, p0, float(rng.uniform(-0.3, 0.3)), goal


def fly_guarded(obstacles: list[ObstacleState], p0: Any, psi0: float, goal: Any,
                secs: float, response: VehicleResponse | None, speed: float = 70.0,
                latency_s: float = 0.0, in_flight: bool = False,
                calls: list | None = None) -> float:
    """The least clearance over the flight (every emulator sub-step); `calls`, if given,
    receives each guard call's arguments (p, v, c, in_flight) in order."""
    s = VehicleState(*p0, v_mps=speed, psi_rad=psi0, on_ground=False)
    worst = math.inf
    per_tick = round(TICK_S / SUBSTEP_S)
    queue = [Command(*s.velocity_enu_mps)] * round(latency_s / SUBSTEP_S)  # oldest first
    sent = SentLog()
    window = (response.latency_s + response.tick_s) if response is not None else 0.0
    goal = np.asarray(goal, dtype=float)
    for k in range(round(secs / TICK_S)):
        t = k * TICK_S
        p, v = np.array(s.position_enu_m), np.array(s.velocity_enu_mps)
        want = goal - p
        want = speed * want / max(float(np.linalg.norm(want)), 1e-9)
        c = limit_velocity(v[None], want[None], DT_S, LIM, p[None, 2])
        rows = [sent.rows("uav", t, window)] if in_flight else None
        if calls is not None:
            calls.append((p[None], v[None], c, rows))
        c, _ = guard_commands(p[None], v[None], c, DT_S, obstacles, LIM, BUF_M,
                              response=response, in_flight=rows)
        sent.note("uav", t, c[0])
        queue += [Command(*c[0])] * per_tick
        for _ in range(per_tick):
            s = step(s, queue.pop(0), SUBSTEP_S, EMU)
            worst = min(worst, clearance_m(obstacles, s.position_enu_m))
    return worst


def chasing_threat(r_m: float, speed_mps: float, bearing_deg: float) -> Any:
    """A cylinder threat starting 1800 m away at bearing_deg, coming straight at (0, 0)
    at speed_mps: its `ObstacleState` at t (s)."""
    b = math.radians(bearing_deg)
    c0 = np.array([1800.0 * math.cos(b), 1800.0 * math.sin(b)])
    v_t = -speed_mps * c0 / np.linalg.norm(c0)
    return lambda t: ObstacleState(id="threat", shape="cylinder",
                                   reference_m=[*(c0 + v_t * t), 0.0],
                                   velocity_mps=(v_t[0], v_t[1], 0.0), radius_m=r_m,
                                   height_m=3000.0)


def steered_at(threat: ObstacleState, p: Any, v: Any, dt_s: float) -> Any:
    """The blind guidance of a chase: straight at the threat's axis at 50 m/s, through
    eq. (3) over dt_s."""
    want = np.array([threat.reference_m[0], threat.reference_m[1], 1000.0]) - p
    want = 50.0 * want / np.linalg.norm(want)
    return limit_velocity(v[None], want[None], dt_s, LIM, p[None, 2])


def fly_chased(psi_deg: float, r_m: float, speed_mps: float, bearing_deg: float,
               response: VehicleResponse, secs: float = 60.0,
               calls: list | None = None) -> float:
    """A UAV (the emulator's fixed wing at 50 Hz, 50 m/s at psi_deg from (0, 0, 1000))
    steered *at* a `chasing_threat`, the live guard (threats as they stand, with flees
    when `escape_guard.FLEE`) on every 0.1 s tick with `response`: the least
    true-surface clearance over every sub-step; `calls`, if given, receives each guard
    call's (p, v, c, threat)."""
    threat_at = chasing_threat(r_m, speed_mps, bearing_deg)
    s = VehicleState(0.0, 0.0, 1000.0, v_mps=50.0, psi_rad=math.radians(psi_deg),
                     on_ground=False)
    least = math.inf
    for k in range(round(secs / TICK_S)):
        t = k * TICK_S
        threat = threat_at(t)
        p, v = np.array(s.position_enu_m), np.array(s.velocity_enu_mps)
        c = steered_at(threat, p, v, DT_S)
        if calls is not None:
            calls.append((p[None], v[None], c, threat))
        c, _ = guard_commands(p[None], v[None], c, DT_S, [threat], LIM, BUF_M,
                              response=response, frozen_movers=True)
        for j in range(round(TICK_S / SUBSTEP_S)):
            s = step(s, Command(*c[0]), SUBSTEP_S, EMU)
            moved = threat_at(t + (j + 1) * SUBSTEP_S)
            least = min(least, float(signed_distance_m(moved, moved.reference_m,
                                                       np.array(s.position_enu_m))))
    return least
