"""Generated worlds: whole scenarios drawn from a seed, unlike any paper scenario — the
team size, its starts and headings, the target's motion, a random static field and
moving threats all vary. Shared by tests/test_generated_worlds.py and
scripts/sweep_worlds.py.

The rule (stated before any outcome was looked at, never edited to pass a world):
- `default_rng(seed)`; 2–5 UAVs; the target 4–7 km from the origin at a uniform
  bearing: static, on a straight line at 3–15 m/s heading away from the origin's side
  (the cosine of its heading with the bearing ≥ 0.3), or on a circle round the origin
  at 5–20 m/s;
- the leader at (0, 0, 800–1600 m), the others within ±400 m horizontally, 800–1600 m
  up, every pair within [d_safe + 50, d_inf − 200]; every UAV heading at the target's
  bearing ± 60°;
- a seeded random field (`obstacles_random`: 4–10 cylinders, radius 150–400 m, height
  800–2500 m) in the bounding box of the bearing's corridor from 1.5 km to 2 km short
  of the target's start, ±1.2 km either side — it never covers the target's path;
- 1–2 moving threats (a cylinder of radius 200–500 m and height 3000 m, or a sphere of
  radius 200–500 m at 600–1800 m), each starting 2–4 km to one side of a point 30–70 %
  of the way to the target and crossing the corridor at 5–15 m/s (slower than v_min,
  so escape is always possible; section 4.1's assumption);
- buffer 60 m, 300 s, Table 2 for the rest; rolling on or off as asked.
A draw whose scenario fails validation or the pre-run checks' errors, or puts a UAV
within twice the buffer of an obstacle at t = 0, is redrawn from the same generator;
the number of draws is returned so that a test can show the rule rejected little.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.errors import ScenarioError
from companion.geometry import signed_distance_m
from companion.scenario import scenario_from_dict
from companion.scenario.checks import check_scenario, overlapping_models

__all__ = ["generated_world", "overlapping_models"]

MAX_DRAWS = 50
DURATION_S = 300.0
BUFFER_M = 60.0


def _f(x: float) -> str:
    return f"{x:.3f}"


def _draw(rng: np.random.Generator, seed: int, rolling: bool) -> dict[str, Any]:
    n = int(rng.integers(2, 6))
    bearing = rng.uniform(0.0, 2.0 * math.pi)
    dist = rng.uniform(4000.0, 7000.0)
    e = np.array([math.cos(bearing), math.sin(bearing)])
    side = np.array([-e[1], e[0]])
    t0 = dist * e
    kind = rng.choice(["static", "line", "circle"])
    if kind == "static":
        target = {"position": [_f(t0[0]), _f(t0[1]), 0.0]}
    elif kind == "line":
        speed = rng.uniform(3.0, 15.0)
        while True:
            h = rng.uniform(0.0, 2.0 * math.pi)
            d = np.array([math.cos(h), math.sin(h)])
            if d @ e >= 0.3:
                break
        v = speed * d
        target = {"position": [f"{_f(t0[0])} + {_f(v[0])}*t", f"{_f(t0[1])} + {_f(v[1])}*t",
                               "0"]}
    else:
        speed = rng.uniform(5.0, 20.0)
        w = speed / dist * rng.choice([-1.0, 1.0])
        target = {"position": [f"{_f(dist)}*cos({bearing:.6f} + {w:.6f}*t)",
                               f"{_f(dist)}*sin({bearing:.6f} + {w:.6f}*t)", "0"]}
    while True:   # the team's starts: every pair within [d_safe + 50, d_inf − 200]
        xy = np.vstack([[0.0, 0.0], rng.uniform(-400.0, 400.0, (n - 1, 2))])
        z = rng.uniform(800.0, 1600.0, n)
        p = np.column_stack([xy, z])
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(n, 1)]
        if d.min() >= 150.0 and d.max() <= 1800.0:
            break
    heading = math.degrees(bearing) + rng.uniform(-60.0, 60.0, n)
    uavs = [{"id": f"uav{i + 1}", "start": [float(x) for x in p[i]],
             "heading_deg": float(heading[i] % 360.0)} for i in range(n)]
    corner = [a * e + b * side for a in (1500.0, dist - 2000.0) for b in (-1200.0, 1200.0)]
    lo, hi = np.min(corner, axis=0), np.max(corner, axis=0)
    field = {"count": int(rng.integers(4, 11)), "seed": int(rng.integers(0, 2**31)),
             "region": [[float(lo[0]), float(lo[1])], [float(hi[0]), float(hi[1])]],
             "radius_m": [150.0, 400.0], "height_m": [800.0, 2500.0]}
    threats = []
    for j in range(int(rng.integers(1, 3))):
        cross = rng.uniform(0.3, 0.7) * dist * e
        off = rng.uniform(2000.0, 4000.0) * rng.choice([-1.0, 1.0])
        start = cross + off * side
        v = -np.sign(off) * rng.uniform(5.0, 15.0) * side
        x, y = f"{_f(start[0])} + {_f(v[0])}*t", f"{_f(start[1])} + {_f(v[1])}*t"
        r = rng.uniform(200.0, 500.0)
        if rng.random() < 0.5:
            threats.append({"id": f"threat{j + 1}", "shape": "cylinder", "base": [x, y, "0"],
                            "radius_m": r, "height_m": 3000.0})
        else:
            threats.append({"id": f"threat{j + 1}", "shape": "sphere",
                            "center": [x, y, _f(rng.uniform(600.0, 1800.0))], "radius_m": r})
    return {"scenario": {"name": f"world-{seed}", "duration_s": DURATION_S, "dt_s": 1.0},
            "avoidance": {"buffer_m": BUFFER_M}, "rolling": {"enabled": rolling},
            "uav": uavs, "target": target, "obstacle": threats, "obstacles_random": field}


def _clear_at_start(sc: Any) -> bool:
    p = np.array([u.start_m for u in sc.uavs], dtype=np.float64)
    return all(signed_distance_m(o, np.asarray(o.motion.position_m(0.0)), p).min()
               >= 2.0 * sc.avoidance.buffer_m for o in sc.obstacles)


def generated_world(seed: int, rolling: bool = True,
                    overrides: dict[str, Any] | None = None
                    ) -> tuple[Any, int, dict[str, Any]]:
    """(scenario, draws, the dict it was built from) of world `seed`; `overrides`
    {"section.key": value} are set on the accepted draw (the world stays the same)."""
    rng = np.random.default_rng(seed)
    for draw in range(1, MAX_DRAWS + 1):
        data = _draw(rng, seed, rolling)
        try:
            sc = scenario_from_dict(data, source=f"world {seed}")
        except ScenarioError:
            continue
        if _clear_at_start(sc) and not any(f.level == "error" for f in check_scenario(sc)):
            for key, value in (overrides or {}).items():
                section, _, name = key.partition(".")
                data.setdefault(section, {})[name] = value
            if overrides:
                sc = scenario_from_dict(data, source=f"world {seed} (overridden)")
            return sc, draw, data
    raise RuntimeError(f"world {seed}: no valid draw in {MAX_DRAWS}")

