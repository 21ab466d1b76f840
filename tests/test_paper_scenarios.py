"""The paper's section 6.1 and 6.3 results, reproduced through simulate() on the shipped
scenario files (configs/scenarios/paper-6.1.toml, paper-6.3.toml)."""

from __future__ import annotations

import math
import tomllib
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from companion import metrics as M
from companion.scenario import load_scenario, scenario_from_dict, scenario_to_toml
from companion.sim import simulate

SCENARIOS = Path(__file__).resolve().parents[1] / "configs" / "scenarios"

pytestmark = pytest.mark.slow


def _edit(sc, **changes):
    """The scenario as a dict (every default filled in), edited, loaded again."""
    data = tomllib.loads(scenario_to_toml(sc))
    for key, value in changes.items():
        section, _, field = key.partition("__")
        if field:
            data[section][field] = value
        else:
            data[section] = value
    return scenario_from_dict(data, source=f"{sc.name} (edited)")


# Durations. The files run 300 s; the paper does not say how long its runs were. The
# LGVF height loop near H has the time constant R²/(λ v0 H) = 1000 s with Table 2's
# λ = 0.01 (u_z = −λ v0 (h² − H²)/(r² + R²)), and the phase loop's slowest one is
# 1/k_1 = 200 s, so the tests fly long enough for these to finish (and say so).
HEIGHT_RUN_S = 3600
PHASE_RUN_S = 1200


@cache
def _run_61(name: str, duration_s: float):
    sc = _edit(load_scenario(SCENARIOS / f"{name}.toml"), scenario__duration_s=duration_s)
    return sc, simulate(sc)


def _settled(sc, run, radius_only: bool = False):
    """(series, index) from which every UAV stays within 10 % of R (and of H)."""
    s = M.tracking_series(sc, run.uavs, run.target)
    R, H = sc.tracking.standoff_radius_m, sc.tracking.height_m
    if radius_only:  # the phase loop does not depend on height (|u_xy| = v_i)
        ok = np.all(np.abs(s["radius_m"] - R) <= 0.1 * R, axis=1)
        k = None if not ok[-1] else int(np.flatnonzero(~ok)[-1] + 1) if (~ok).any() else 0
    else:
        k = M.settle_index(s, R, H)
    assert k is not None, "the team never settled within 10 % of R" + ("" if radius_only
                                                                      else " and H")
    assert s["t_s"][k] < 0.8 * s["t_s"][-1], f"settled only at {s['t_s'][k]} s"
    return s, k


def test_61_heights_and_radius_converge():
    sc, run = _run_61("paper-6.1", HEIGHT_RUN_S)
    s, k = _settled(sc, run)
    R, H = sc.tracking.standoff_radius_m, sc.tracking.height_m
    assert np.abs(s["radius_m"][k:] - R).max() <= 0.05 * R
    assert np.abs(s["height_m"][-1] - H).max() <= 0.05 * H
    # heights approach H from above without overshoot once settled
    assert np.all(np.diff(s["height_m"][k:], axis=0) <= 1e-6)
    assert np.all(s["height_m"][k:] >= H - 0.05 * H)
    assert M.run_metrics(run)["feasible"]


def test_61_static_target_phase_errors_vanish_and_speeds_return_to_v0():
    sc, run = _run_61("paper-6.1-vt0", PHASE_RUN_S)
    s, _ = _settled(sc, run, radius_only=True)
    tail = slice(int(0.8 * len(s["t_s"])), None)
    worst = np.abs(s["phase_error_rad"][tail]).max(axis=0)
    assert np.all(worst < 0.03), f"phase errors over the last 20 %: {worst} rad"
    for uid, tr in run.uavs.items():
        speed = np.hypot(tr.velocity_mps[tail, 0], tr.velocity_mps[tail, 1])
        assert np.abs(speed - sc.limits.v0_mps).max() <= 1.0, uid


def _phase_amplitude(speed_mps: int) -> float:
    """Half peak-to-peak of φ3 − φ2 − 2π/3 after settling, second half of the run
    (the quantity of Fig. 12)."""
    sc, run = _run_61(f"paper-6.1-vt{speed_mps}", PHASE_RUN_S)
    s, k = _settled(sc, run, radius_only=True)
    e = s["phase_error_rad"][max(k, len(s["t_s"]) // 2):, 1]
    return 0.5 * float(e.max() - e.min())


@pytest.mark.parametrize("slower, faster", [(0, 5), (5, 10), (10, 20)])
def test_61_phase_oscillation_grows_with_target_speed(slower, faster):
    a_slow, a_fast = _phase_amplitude(slower), _phase_amplitude(faster)
    assert a_slow < a_fast, (slower, a_slow, faster, a_fast)


def _assert_63_constraints(sc, run):
    """Clearance ≥ buffer to every active threat at every sample, spacing in
    [d_safe, d_inf], eq. (3) at every sample; failures say which, by how much, when."""
    m = M.run_metrics(run)
    problems = [(uid, v) for uid, u in m["uav"].items() for v in u["violations"]]
    problems += [("team", v) for v in m["spacing_violations"]]
    assert not problems, "\n".join(
        f"{uid}: {v['what']} by {v['by']} (t {v['t_start_s']}–{v['t_end_s']} s)"
        for uid, v in problems)
    return m


def _assert_back_on_the_circle(sc, run):
    s = M.tracking_series(sc, run.uavs, run.target)
    R = sc.tracking.standoff_radius_m
    tail = slice(int(0.9 * len(s["t_s"])), None)
    worst = float(np.abs(s["radius_m"][tail] - R).max())
    assert worst <= 0.1 * R, f"radius error {worst:.0f} m over the last 10 % of the run"


# paper-6.3.toml runs 300 s, which ends just after the cone threat sweeps past the
# target (the team is still going round it at t ≈ 280 s): the run is extended to 400 s so
# the return to the standoff circle can be seen; the constraints hold over all of it.
RUN_63_S = 400


@cache
def _run_63():
    sc = _edit(load_scenario(SCENARIOS / "paper-6.3.toml"), scenario__duration_s=RUN_63_S)
    return sc, simulate(sc)


def test_63_keeps_buffer_spacing_and_eq3_everywhere():
    sc, run = _run_63()
    m = _assert_63_constraints(sc, run)
    for u in m["uav"].values():
        assert set(u["min_clearance_by_obstacle_m"]) == {o.id for o in sc.obstacles}


def test_63_uavs_return_to_the_standoff_circle():
    sc, run = _run_63()
    _assert_back_on_the_circle(sc, run)


EXTRA_STARTS = [[300, 700, 1200], [0, 900, 1700], [300, 1100, 2200]]

# Generated team starts (tests below, scripts/sweep_team_sizes.py --starts K): the starts
# above (the file's three UAVs, then EXTRA_STARTS) each moved by a uniform offset of
# ±OFFSET_XY_M east/north and ±OFFSET_Z_M up, from numpy's default_rng(k).
OFFSET_XY_M, OFFSET_Z_M = 300.0, 200.0
MAX_DRAWS = 100


def start_feasible(sc, starts_m) -> str:
    """Why the starts (N, 3) break a constraint of the run at t = 0 ("" if none): a
    pair outside [d_safe, d_inf], an altitude outside [h_min, h_max], a UAV nearer than
    buffer_m to an obstacle's true surface. (A run could not pass from such a start.)"""
    from companion.geometry import signed_distance_m

    p = np.asarray(starts_m, dtype=np.float64)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(len(p), 1)]
    c = sc.cooperation
    if d.size and (d.min() < c.d_safe_m or d.max() > c.d_inf_m):
        return f"spacing {d.min():.0f}–{d.max():.0f} m outside [{c.d_safe_m}, {c.d_inf_m}]"
    if (p[:, 2] < sc.limits.h_min_m).any() or (p[:, 2] > sc.limits.h_max_m).any():
        return "altitude outside [h_min, h_max]"
    for o in sc.obstacles:
        clear = signed_distance_m(o, np.asarray(o.motion.position_m(0.0)), p)
        if clear.min() < sc.avoidance.buffer_m:
            return f"{clear.min():.0f} m from {o.id}"
    return ""


def generated_starts(sc, n_uavs: int, k: int) -> tuple[np.ndarray, int]:
    """Start set k for n_uavs UAVs of paper-6.3 and the draws it took: offsets are drawn
    from default_rng(k) until `start_feasible` accepts them (the rule that rejects a
    start infeasible at t = 0; outcomes are never looked at)."""
    base = [list(u.start_m) for u in sc.uavs] + EXTRA_STARTS
    base_m = np.asarray(base[:n_uavs], dtype=np.float64)
    rng = np.random.default_rng(k)
    scale = np.array([OFFSET_XY_M, OFFSET_XY_M, OFFSET_Z_M])
    for draw in range(1, MAX_DRAWS + 1):
        starts = base_m + rng.uniform(-1.0, 1.0, (n_uavs, 3)) * scale
        if not start_feasible(sc, starts):
            return starts, draw
    raise RuntimeError(f"no feasible start set for N = {n_uavs}, k = {k} in {MAX_DRAWS} draws")


def team_scenario(n_uavs: int, rolling: bool = True, start_set: int | None = None,
                  duration_s: float | None = None):
    """paper-6.3 with n_uavs UAVs: the file's UAVs then EXTRA_STARTS (heading 0), or
    generated start set `start_set`; rolling on (the file) or off."""
    base = load_scenario(SCENARIOS / "paper-6.3.toml")
    uavs = tomllib.loads(scenario_to_toml(base))["uav"]
    uavs = (uavs + [{"id": f"uav{len(uavs) + i + 1}", "start": s, "heading_deg": 0.0}
                    for i, s in enumerate(EXTRA_STARTS)])[:n_uavs]
    if start_set is not None:
        starts, _ = generated_starts(base, n_uavs, start_set)
        uavs = [dict(u, start=[float(x) for x in s]) for u, s in zip(uavs, starts, strict=True)]
    changes = {"uav": uavs, "rolling__enabled": rolling}
    if duration_s is not None:
        changes["scenario__duration_s"] = duration_s
    return _edit(base, **changes)


@pytest.mark.parametrize("n_uavs", [2, 4, 6])
def test_63_with_other_team_sizes(n_uavs):
    base = load_scenario(SCENARIOS / "paper-6.3.toml")
    uavs = tomllib.loads(scenario_to_toml(base))["uav"]
    uavs = (uavs + [{"id": f"uav{len(uavs) + i + 1}", "start": s, "heading_deg": 0.0}
                    for i, s in enumerate(EXTRA_STARTS)])[:n_uavs]
    sc = _edit(base, uav=uavs)
    assert len(sc.uavs) == n_uavs and len(sc.tracking.phase_gains) == n_uavs - 1
    run = simulate(sc)
    assert list(run.uavs) == [u["id"] for u in uavs]
    assert all(math.isfinite(x) for tr in run.uavs.values() for x in tr.position_m.ravel())
    _assert_63_constraints(sc, run)


@pytest.mark.parametrize("n_uavs", [2, 3, 4, 6])
def test_63_team_sizes_with_rolling_disabled(n_uavs):
    """`--set rolling.enabled=false`: the fixed ρ = σ = 1, θ = 0 alone keeps every
    constraint for every team size (no search, so no seed: the lean rule of
    iifds._terms_pre is what keeps a UAV from being carried along by the cone)."""
    base = load_scenario(SCENARIOS / "paper-6.3.toml")
    uavs = tomllib.loads(scenario_to_toml(base))["uav"]
    uavs = (uavs + [{"id": f"uav{len(uavs) + i + 1}", "start": s, "heading_deg": 0.0}
                    for i, s in enumerate(EXTRA_STARTS)])[:n_uavs]
    sc = _edit(base, uav=uavs, rolling__enabled=False)
    assert not sc.rolling.enabled and len(sc.uavs) == n_uavs
    _assert_63_constraints(sc, simulate(sc))


# Generated team starts, rolling off (the planner alone: no search seed to pick), every
# size 2 … 6 × start sets 0 … 5 (not chosen: all of them). The ones that fail today are
# listed with what fails and are strict xfails, so a fix shows up as XPASS (docs/planner.md,
# "Team sizes"); none of them starts infeasible (the generator's rule, checked below).
GENERATED_SIZES, GENERATED_SETS = (2, 3, 4, 5, 6), range(6)
GENERATED_FAILING: dict[tuple[int, int], str] = {}


def _generated_cases():
    for n in GENERATED_SIZES:
        for k in GENERATED_SETS:
            why = GENERATED_FAILING.get((n, k))
            marks = [pytest.mark.xfail(strict=True, reason=why)] if why else []
            yield pytest.param(n, k, marks=marks, id=f"N{n}-starts{k}")


def test_generated_starts_follow_the_stated_rule():
    """Deterministic per (N, k); every set passes `start_feasible`; the rule rejects a
    start beyond d_inf and one inside a buffer."""
    sc = load_scenario(SCENARIOS / "paper-6.3.toml")
    for n in GENERATED_SIZES:
        for k in GENERATED_SETS:
            starts, draws = generated_starts(sc, n, k)
            again, _ = generated_starts(sc, n, k)
            assert np.array_equal(starts, again) and 1 <= draws <= MAX_DRAWS
            assert start_feasible(sc, starts) == "", (n, k)
    far = np.array([[0.0, 0.0, 1000.0], [sc.cooperation.d_inf_m + 1.0, 0.0, 1000.0]])
    assert "spacing" in start_feasible(sc, far)
    sphere = next(o for o in sc.obstacles if o.id == "sphere")
    c = np.asarray(sphere.motion.position_m(0.0))
    inside = (c + [0.0, 0.0, sphere.radius_m + 50.0])[None]      # one UAV, 50 m above it
    assert "sphere" in start_feasible(sc, inside)


@pytest.mark.parametrize("n_uavs, start_set", list(_generated_cases()))
def test_63_generated_team_starts_keep_every_constraint(n_uavs, start_set):
    """paper-6.3 (rolling off, 400 s) from generated start set `start_set`: buffer from
    every true surface at every sample, spacing in [d_safe, d_inf], eq. (3), and, at every
    team size (as test_63_uavs_return_to_the_standoff_circle), back on the circle: every
    UAV within 10 % of R over the last 10 % of the run (docs/planner.md, "Back on the
    circle at every team size": followers overtaking an earlier UAV pass over or under
    its virtual sphere instead of being pushed off the circle for the whole pass)."""
    sc = team_scenario(n_uavs, rolling=False, start_set=start_set, duration_s=RUN_63_S)
    run = simulate(sc)
    _assert_63_constraints(sc, run)
    _assert_back_on_the_circle(sc, run)
