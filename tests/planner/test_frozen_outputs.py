"""Regression: the planner's numbers are frozen (speed work must not change them).

`tests/planner/data/frozen_outputs.npz` holds the outputs of `Planner.step` (commands,
desired field and every numeric `info` entry) and of the functions the rolling optimiser
calls (`modulate` on batched moved fields, `gamma*`, `build_field`, `limit_velocity`,
LGVF, phase, cooperation) on seeded random inputs, generated from the code as of commit
f1014eb (before the speed-ups). Each case is rebuilt here from its seed and compared at
rtol 1e-12. Regenerate ONLY for an intended change of results:

    .venv/bin/python tests/planner/test_frozen_outputs.py --write
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.planner.cooperation import cluster_velocity, saturate, virtual_centers
from companion.planner.iifds import modulate, tangent_basis, weights
from companion.planner.lgvf import goal_velocity, lgvf_velocity, moving_target_correction
from companion.planner.limits import FlightLimits, limit_velocity
from companion.planner.obstacles import (
    ObstacleState,
    build_field,
    gamma,
    gamma_gradient,
    gamma_normal,
    virtual_spheres,
)
from companion.planner.params import PlannerParams
from companion.planner.phase import phase_errors, phase_speeds
from companion.planner.planner import AvoidanceSettings, Planner, TeamSnapshot

DATA = Path(__file__).parent / "data" / "frozen_outputs.npz"
RTOL = 1e-12

SHAPES = ("sphere", "cylinder", "cone", "box", "superquadric")


def _obstacle(rng: np.random.Generator, i: int, shape: str, spread_m: float) -> ObstacleState:
    xy = rng.uniform(-spread_m, spread_m, size=2)
    vel = np.r_[rng.uniform(-15, 15, size=2), rng.uniform(-2, 2)] if rng.random() < 0.5 \
        else np.zeros(3)
    if shape == "sphere":
        return ObstacleState(f"o{i}", shape, np.r_[xy, rng.uniform(300, 1500)], vel,
                             radius_m=float(rng.uniform(150, 600)))
    if shape in ("cylinder", "cone"):
        return ObstacleState(f"o{i}", shape, np.r_[xy, 0.0], vel,
                             radius_m=float(rng.uniform(150, 600)),
                             height_m=float(rng.uniform(800, 3000)))
    size = tuple(float(x) for x in rng.uniform(100, 500, size=3))
    if shape == "box":
        return ObstacleState(f"o{i}", shape, np.r_[xy, rng.uniform(300, 1500)], vel,
                             size_m=size)
    ex = tuple(float(x) for x in rng.uniform(0.5, 4.0, size=3))
    return ObstacleState(f"o{i}", shape, np.r_[xy, rng.uniform(300, 1500)], vel,
                         size_m=size, exponents=ex)


def _obstacles(rng: np.random.Generator, w: int, spread_m: float = 4000.0,
               all_shapes: bool = False) -> tuple[ObstacleState, ...]:
    shapes = SHAPES if all_shapes else SHAPES[:3]
    return tuple(_obstacle(rng, i, shapes[i % len(shapes)], spread_m) for i in range(w))


def _snapshot(rng: np.random.Generator, n: int, w: int, kind: str) -> TeamSnapshot:
    """kind: 'random' (bench-like), 'close' (UAVs within ~600 m: virtual spheres),
    'circle' (on the standoff cycle), 'edge' (over the target, co-located, fast target)."""
    target_v = np.r_[rng.uniform(-20, 20, size=2), 0.0] if rng.random() < 0.7 else np.zeros(3)
    if kind == "random":
        r = rng.uniform(300, 2500, size=n)
        phi = rng.uniform(-math.pi, math.pi, size=n)
        pos = np.stack([r * np.cos(phi), r * np.sin(phi), rng.uniform(500, 2500, size=n)], 1)
    elif kind == "close":
        c = np.r_[rng.uniform(-1500, 1500, size=2), rng.uniform(600, 1500)]
        pos = c + rng.uniform(-300, 300, size=(n, 3))
    elif kind == "circle":
        phi = rng.uniform(-math.pi, math.pi) + 2 * math.pi * np.arange(n) / n
        pos = np.stack([500 * np.cos(phi), 500 * np.sin(phi), np.full(n, 500.0)], 1)
    else:
        pos = rng.uniform(-800, 800, size=(n, 3))
        pos[:, 2] = rng.uniform(100, 3200, size=n)
        pos[0, :2] = 0.0                                  # straight above the target
        if n > 2:
            pos[2] = pos[1]                               # co-located pair
        target_v = np.r_[rng.uniform(60, 90), rng.uniform(-10, 10), 0.0]  # > v_max
    psi = rng.uniform(-math.pi, math.pi, size=n)
    vel = np.stack([50 * np.cos(psi), 50 * np.sin(psi), rng.uniform(-5, 5, size=n)], 1)
    if kind == "edge":
        vel[0] = 0.0                                      # no heading at all
    obst = _obstacles(rng, w, 4000.0 if kind != "close" else 2500.0, all_shapes=w >= 5)
    return TeamSnapshot(t_s=float(rng.uniform(0, 300)), positions_m=pos, velocities_mps=vel,
                        target_position_m=np.r_[rng.uniform(-50, 50, size=2), 0.0],
                        target_velocity_mps=target_v, obstacles=obst)


PARAM_VARIANTS: dict[str, dict[str, Any]] = {
    "default": {},
    "goal": {"guidance": "goal"},
    "ifds": {"method": "ifds", "rho": 0.5, "sigma": 2.0, "theta_rad": 0.7},
    "unlimited": {"virtual_range_factor": math.inf, "theta_rad": -1.2, "moving_decay": 3.0},
}

# (variant, n_uavs, n_obstacles, snapshot kind, with settings, number of snapshots)
STEP_CASES = [
    ("default", 3, 3, "random", False, 40),
    ("default", 3, 3, "close", False, 30),
    ("default", 3, 3, "circle", False, 6),
    ("default", 3, 3, "edge", False, 10),
    ("default", 3, 3, "random", True, 15),
    ("default", 3, 3, "close", True, 15),
    ("default", 1, 2, "random", False, 8),
    ("default", 2, 0, "close", False, 8),
    ("default", 5, 1, "close", False, 10),
    ("default", 5, 7, "random", True, 10),
    ("default", 4, 5, "close", True, 10),
    ("goal", 3, 3, "close", False, 8),
    ("ifds", 3, 4, "close", True, 8),
    ("unlimited", 4, 3, "random", False, 10),
]
INFO_KEYS = ("phase_errors_rad", "speeds_mps", "alpha", "target_no_root", "gamma",
             "avoided", "weights", "virtual_active", "batched")


def _settings(rng: np.random.Generator, n: int, w: int) -> AvoidanceSettings:
    return AvoidanceSettings(rng.uniform(0.1, 5.0, (n, w)), rng.uniform(0.1, 5.0, (n, w)),
                             rng.uniform(-math.pi, math.pi, (n, w)))


def step_outputs() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for c, (variant, n, w, kind, with_settings, count) in enumerate(STEP_CASES):
        rng = np.random.default_rng(1000 + c)
        planner = Planner(PlannerParams(n_uavs=n, **PARAM_VARIANTS[variant]))
        keep: dict[str, list[Any]] = {}
        for k in range(count):
            snap = _snapshot(rng, n, w, kind)
            st = _settings(rng, n, w) if with_settings else None
            dt = (1.0 / 7.0, 0.5)[k % 2]
            res = planner.step(snap, dt, st)
            if k % 3 == 0:  # the memoised paths: the same states again
                res = planner.step(snap, dt, st)
            keep.setdefault("velocity", []).append(res.velocity_mps)
            keep.setdefault("desired", []).append(res.desired_mps)
            keep.setdefault("nonfinite", []).append(res.info["nonfinite"])
            keep.setdefault("dominant", []).append(
                np.array([d if d is not None else "" for d in res.info["dominant"]]))
            keep.setdefault("obstacle_ids", []).append(np.array(res.info["obstacle_ids"]))
            for key in INFO_KEYS:
                keep.setdefault(key, []).append(np.asarray(res.info[key]))
        for key, vals in keep.items():
            out[f"step{c}_{key}"] = np.stack(vals)
    return out


def function_outputs() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(2024)
    out: dict[str, np.ndarray] = {}
    obst = _obstacles(rng, 10, 3000.0, all_shapes=True)
    for lam, buf in ((1.12, 100.0), (1.0, 0.0), (1.3, 250.0)):
        f = build_field(obst, lam, buf)
        tag = f"build_{lam}_{buf}"
        for name in ("center_m", "axes_m", "exponents", "velocity_mps", "half_space"):
            out[f"{tag}_{name}"] = getattr(f, name)
    fld = build_field(obst, 1.12, 100.0)
    pts = np.concatenate([rng.uniform(-4000, 4000, (60, 3)), fld.center_m,
                          fld.center_m + [0.0, 0.0, 900.0]])
    out["gamma"] = gamma(fld, pts)
    out["gg_gamma"], out["gg_grad"] = gamma_gradient(fld, pts)
    out["gn_gamma"], out["gn_normal"] = gamma_normal(fld, pts)
    u = rng.normal(0, 40, pts.shape)
    u[:3, :2] = 0.0                                          # vertical flows
    for method in ("iifds", "ifds"):
        out[f"mod_{method}_scalar"] = modulate(pts, u, fld, 1.0, 1.0, 0.0, method, 10.0)
        b, w = pts.shape[0], fld.size
        r, s, t = (rng.uniform(0.1, 5, (b, w)), rng.uniform(0.1, 5, (b, w)),
                   rng.uniform(-3, 3, (b, w)))
        out[f"mod_{method}_rows"] = modulate(pts, u, fld, r, s, t, method, 4.0)
        # the rollout's shape: centres (B, W, 3) against points (B, 3)
        cen = fld.center_m + rng.uniform(-200, 200, (b, w, 3))
        vel = np.broadcast_to(fld.velocity_mps, cen.shape)
        out[f"mod_{method}_moved"] = modulate(pts, u, fld.moved(cen, vel), r, s, t, method)
    n_hat = out["gn_normal"]
    out["tb_t1"], out["tb_t2"] = tangent_basis(n_hat, u[:, None, :])
    out["weights"] = weights(out["gamma"])
    vs = virtual_spheres(rng.uniform(-500, 500, (2, 3)), rng.normal(0, 30, (2, 3)), 100.0,
                         ("a", "b"))
    both = fld.concat(vs)
    out["mod_concat"] = modulate(pts, u, both, 1.0, 1.0, 0.3)
    # limits
    lim = FlightLimits()
    vp = rng.normal(0, 40, (200, 3))
    vd = rng.normal(0, 60, (200, 3))
    vp[:5, :2] = 0.0
    vd[5:10, :2] = 0.0
    vd[10:15] = -vp[10:15]
    z = rng.uniform(0, 3500, 200)
    for dt in (1.0 / 7.0, 1.0):
        out[f"limit_{dt}"] = limit_velocity(vp, vd, dt, lim, z)
    # LGVF, phase, cooperation
    rel = rng.uniform(-3000, 3000, (50, 3))
    rel[0, :2] = 0.0
    sp = rng.uniform(30, 70, 50)
    hd = rng.uniform(-3, 3, 50)
    out["lgvf"] = lgvf_velocity(rel, sp, 500.0, 500.0, 0.01, hd)
    for tv in ((10.0, -5.0, 0.0), (80.0, 20.0, 1.0)):
        v, a, h = moving_target_correction(out["lgvf"], np.array(tv), sp)
        out[f"mtc_{tv[0]}_v"], out[f"mtc_{tv[0]}_a"], out[f"mtc_{tv[0]}_h"] = v, a, h
    out["goal"] = goal_velocity(rel, sp)
    phases = rng.uniform(-4, 4, (20, 4))
    out["phase_errors"] = phase_errors(phases)
    out["phase_speeds"] = phase_speeds(phases, np.array([0.005, 0.008, 0.01]), 50.0, 500.0,
                                       30.0, 70.0)
    pos = rng.uniform(-1500, 1500, (8, 4, 3))
    planned = rng.normal(0, 40, (8, 4, 3))
    ub = rng.normal(0, 40, (8, 3))
    for i in range(4):
        out[f"cluster_{i}"] = cluster_velocity(i, pos, planned, ub, 2000.0, 200.0, 50.0, 70.0)
        cen, act = virtual_centers(pos[:, i], ub, pos[:, :i], planned[:, :i], 500.0)
        out[f"virt_{i}_c"], out[f"virt_{i}_a"] = cen, act
    out["saturate"] = saturate(rng.normal(0, 80, (30, 3)), 70.0)
    return out


def all_outputs() -> dict[str, np.ndarray]:
    return {**step_outputs(), **function_outputs()}


@pytest.fixture(scope="module")
def frozen() -> dict[str, np.ndarray]:
    with np.load(DATA) as data:
        return {k: data[k] for k in data.files}


@pytest.fixture(scope="module")
def current() -> dict[str, np.ndarray]:
    return all_outputs()


def test_same_keys(frozen: dict[str, np.ndarray], current: dict[str, np.ndarray]) -> None:
    assert sorted(current) == sorted(frozen)


@pytest.mark.parametrize("prefix", [f"step{c}_" for c in range(len(STEP_CASES))]
                         + ["build", "gamma", "gg_", "gn_", "mod_", "tb_", "weights",
                            "limit", "lgvf", "mtc", "goal", "phase", "cluster", "virt",
                            "saturate"])
def test_outputs_match_the_frozen_reference(prefix: str, frozen: dict[str, np.ndarray],
                                            current: dict[str, np.ndarray]) -> None:
    keys = [k for k in frozen if k.startswith(prefix)]
    assert keys, prefix
    for key in keys:
        ref, now = frozen[key], current[key]
        assert now.shape == ref.shape, key
        if ref.dtype.kind in "fc":
            assert np.array_equal(np.isfinite(now), np.isfinite(ref)), key
            # rtol on each element; a vector's component also within RTOL of its norm
            # (a reordered sum may move a near-zero component by a few ulps of the norm)
            tol = RTOL * np.abs(ref)
            if ref.ndim and ref.shape[-1] == 3:
                tol = np.maximum(tol, RTOL * np.sqrt((ref * ref).sum(-1, keepdims=True)))
            fin = np.isfinite(ref)
            err = np.abs(now - ref)
            assert (err[fin] <= tol[fin]).all(), (
                f"{key}: max |Δ| {err[fin].max():.3g}, worst Δ/tol "
                f"{(err[fin] / np.maximum(tol[fin], 1e-300)).max():.3g}")
        else:
            np.testing.assert_array_equal(now, ref, err_msg=key)


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: test_frozen_outputs.py --write   (regenerates the frozen reference)")
    DATA.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(DATA, **all_outputs())
    print(f"wrote {DATA} ({DATA.stat().st_size} bytes)")
