"""companion.metrics on hand-built trajectories whose figures are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion import metrics as M
from companion.scenario import scenario_from_dict

R, H, V0 = 500.0, 500.0, 50.0


def _scenario(n_uavs: int = 3, obstacles: list | None = None, target=(0, 0, 0)):
    data = {
        "scenario": {"name": "unit", "duration_s": 100, "dt_s": 1.0},
        "uav": [{"id": f"uav{i + 1}", "start": [R, 0, H]} for i in range(n_uavs)],
        "target": {"position": list(target)},
    }
    if obstacles:
        data["obstacle"] = obstacles
    return scenario_from_dict(data, source="unit.toml")


def _circle(t, phase0, speed=V0, radius=R, z=H, center=(0.0, 0.0)):
    """A counter-clockwise circle flown at `speed`: positions and velocities (S, 3)."""
    w = speed / radius
    a = phase0 + w * t
    p = np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a),
                  np.full_like(t, z)], axis=1)
    v = np.stack([-speed * np.sin(a), speed * np.cos(a), np.zeros_like(t)], axis=1)
    return p, v


def _team(t, n=3, **kw):
    uavs = {}
    for i in range(n):
        p, v = _circle(t, 2 * math.pi * i / n, **kw)
        uavs[f"uav{i + 1}"] = M.UavTrack(t, p, v, np.full(len(t), 0.5))
    return uavs


def _target(t, xyz=(0.0, 0.0, 0.0)):
    true = np.tile(np.asarray(xyz, dtype=float), (len(t), 1))
    return M.TargetTrack(t, true, true.copy())


T = np.arange(0.0, 101.0)


def test_circle_at_cruise_is_feasible_with_known_figures():
    sc = _scenario()
    m = M.compute_metrics(sc, _team(T), _target(T), {})
    step_deg = math.degrees(V0 / R)  # 5.73° of heading per 1 s sample
    for u in m["uav"].values():
        assert u["feasible"] and u["violations"] == []
        assert u["speed_h_mps"] == pytest.approx([V0, V0], abs=1e-6)
        assert u["turn_rate_dps"] == pytest.approx([step_deg, step_deg], rel=1e-6)
        assert u["gamma_deg"] == pytest.approx([0.0, 0.0], abs=1e-9)
        assert u["local_smoothness_deg"] == pytest.approx(step_deg, rel=1e-6)
        assert u["global_smoothness_deg"] == pytest.approx(step_deg, rel=1e-6)
        assert u["min_clearance_m"] is None  # no obstacle
    tr = m["tracking"]
    assert tr["settle_time_s"] == 0.0
    assert tr["radius_error_rms_m"] == pytest.approx(0.0, abs=1e-6)
    assert tr["height_error_rms_m"] == pytest.approx(0.0, abs=1e-6)
    assert tr["phase_error_rms_rad"] == pytest.approx(0.0, abs=1e-9)
    chord = 2 * R * math.sin(math.pi / 3)
    for rng in m["spacing_m"].values():
        assert rng == pytest.approx([chord, chord], rel=1e-9)
    assert m["planning_ms"] == {"p50": 0.5, "p99": 0.5, "max": 0.5}
    assert m["samples"] == len(T) and m["feasible"]


def test_flying_exactly_on_a_limit_is_not_a_violation():
    sc = _scenario(n_uavs=1)
    m = M.compute_metrics(sc, _team(T, n=1, speed=sc.limits.v_max_mps), _target(T), {})
    assert m["uav"]["uav1"]["feasible"]


@pytest.mark.parametrize("what, doctor, by", [
    ("speed_h > v_max", lambda p, v: v.__setitem__((40, slice(0, 2)), v[40, :2] * 1.5), 5.0),
    ("z < h_min", lambda p, v: p.__setitem__((55, 2), 150.0), 50.0),
    ("gamma > gamma_max", lambda p, v: v.__setitem__((60, 2), V0 * math.tan(math.radians(40))),
     10.0),
])
def test_a_breach_is_reported_with_time_and_excess(what, doctor, by):
    sc = _scenario(n_uavs=1)
    uavs = _team(T, n=1)
    p, v = uavs["uav1"].position_m, uavs["uav1"].velocity_mps
    doctor(p, v)
    m = M.compute_metrics(sc, uavs, _target(T), {})
    u = m["uav"]["uav1"]
    assert not u["feasible"] and not m["feasible"]
    hits = [x for x in u["violations"] if x["what"] == what]
    assert len(hits) == 1
    assert hits[0]["by"] == pytest.approx(by, rel=1e-6)
    assert hits[0]["t_start_s"] == hits[0]["t_worst_s"] == hits[0]["t_end_s"]


def test_turn_beyond_omega_max_is_a_violation_spanning_its_samples():
    sc = _scenario(n_uavs=1)
    t = T
    psi = np.zeros_like(t)
    psi[30:] = math.radians(45.0)  # 45° in one 1 s sample: 15°/s over ω_max = 30°/s
    v = np.stack([V0 * np.cos(psi), V0 * np.sin(psi), np.zeros_like(t)], axis=1)
    p = np.cumsum(v, axis=0) + [0, 0, H]
    m = M.compute_metrics(sc, {"uav1": M.UavTrack(t, p, v, np.full(len(t), np.nan))},
                          _target(t), {})
    (hit,) = m["uav"]["uav1"]["violations"]
    assert hit["what"] == "|turn_rate| > omega_max"
    assert hit["t_start_s"] == 30.0 and hit["by"] == pytest.approx(15.0)
    assert m["planning_ms"] == {"p50": None, "p99": None, "max": None}


def test_spacing_outside_dsafe_dinf_is_reported():
    sc = _scenario(n_uavs=2)
    p1, v1 = _circle(T, 0.0)
    p2 = p1 + [50.0, 0.0, 0.0]  # 50 m < d_safe = 100 m
    uavs = {"uav1": M.UavTrack(T, p1, v1, np.full(len(T), np.nan)),
            "uav2": M.UavTrack(T, p2, v1.copy(), np.full(len(T), np.nan))}
    m = M.compute_metrics(sc, uavs, _target(T), {})
    assert m["spacing_m"]["uav1-uav2"] == pytest.approx([50.0, 50.0])
    (hit,) = m["spacing_violations"]
    assert hit["what"] == "spacing(uav1-uav2) < d_safe" and hit["samples"] == len(T)
    assert not m["feasible"]
    assert all(u["feasible"] for u in m["uav"].values())  # per-UAV feasible is eq. 3 + buffer


def test_settle_time_is_first_time_every_uav_stays_within_ten_percent():
    sc = _scenario(n_uavs=1)
    p, v = _circle(T, 0.0)
    p[:20, 2] = H + 100.0          # 20 % high until t = 19
    p[35, 2] = H - 60.0            # one excursion past 10 % at t = 35
    m = M.compute_metrics(sc, {"uav1": M.UavTrack(T, p, v, np.full(len(T), np.nan))},
                          _target(T), {})
    assert m["tracking"]["settle_time_s"] == 36.0
    assert m["tracking"]["height_error_rms_m"] == pytest.approx(0.0, abs=1e-9)


def test_never_settled_gives_none():
    sc = _scenario(n_uavs=1)
    p, v = _circle(T, 0.0, radius=800.0)
    m = M.compute_metrics(sc, {"uav1": M.UavTrack(T, p, v, np.full(len(T), np.nan))},
                          _target(T), {})
    assert m["tracking"]["settle_time_s"] is None
    assert m["tracking"]["radius_error_rms_m"] is None


def test_unequal_time_grids_are_interpolated():
    """A live run: UAVs sampled at different telemetry times still give spacing."""
    t1 = np.arange(0.0, 50.0, 0.1)
    t2 = np.arange(0.05, 50.0, 0.1)
    p1 = np.stack([50.0 * t1, np.zeros_like(t1), np.full_like(t1, H)], axis=1)
    p2 = np.stack([50.0 * t2, np.full_like(t2, 300.0), np.full_like(t2, H)], axis=1)
    v = lambda t: np.tile([50.0, 0.0, 0.0], (len(t), 1))  # noqa: E731
    uavs = {"uav1": M.UavTrack(t1, p1, v(t1), np.full(len(t1), np.nan)),
            "uav2": M.UavTrack(t2, p2, v(t2), np.full(len(t2), np.nan))}
    sp = M.spacing(uavs)["uav1-uav2"]
    finite = sp[np.isfinite(sp)]
    assert len(finite) >= len(t1) - 2
    assert finite == pytest.approx(np.full(len(finite), 300.0))


def test_smoothness_of_a_straight_line_and_a_right_angle():
    line = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], axis=1)
    assert M.smoothness_deg(line) == pytest.approx((0.0, 0.0), abs=1e-6)
    corner = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0]], dtype=float)
    gs, ls = M.smoothness_deg(corner)
    assert gs == pytest.approx(90.0) and ls == pytest.approx(45.0)


def test_phase_error_of_a_bunched_team():
    sc = _scenario(n_uavs=3)
    uavs = {}
    for i, ph in enumerate((0.0, 0.5, 1.0)):  # 0.5 rad apart instead of 2π/3
        p, v = _circle(T, ph)
        uavs[f"uav{i + 1}"] = M.UavTrack(T, p, v, np.full(len(T), np.nan))
    m = M.compute_metrics(sc, uavs, _target(T), {})
    assert m["tracking"]["phase_error_rms_rad"] == pytest.approx(2 * math.pi / 3 - 0.5)


def test_clearance_to_true_surface_and_buffer_breach():
    # sphere of radius 200 centred 1000 m east of the target at z = H: the circle
    # (R = 500, z = H) comes within 1000 − 500 = 500 m of its centre, 300 m of its surface
    sphere = {"id": "ball", "shape": "sphere", "center": [1000, 0, 500], "radius_m": 200}
    sc = _scenario(n_uavs=1, obstacles=[sphere])
    m = M.compute_metrics(sc, _team(T, n=1), _target(T), {})
    u = m["uav"]["uav1"]
    assert u["min_clearance_by_obstacle_m"]["ball"] == pytest.approx(300.0, abs=0.5)
    assert u["feasible"]  # 300 m ≥ buffer 100 m
    big = dict(sphere, radius_m=450)  # clearance 50 m < buffer
    m = M.compute_metrics(_scenario(n_uavs=1, obstacles=[big]), _team(T, n=1), _target(T), {})
    u = m["uav"]["uav1"]
    assert not u["feasible"]
    assert {v["what"] for v in u["violations"]} == {"clearance(ball) < buffer"}
    assert max(v["by"] for v in u["violations"]) == pytest.approx(50.0, abs=0.5)


def test_inactive_obstacle_does_not_count_and_moving_reference_is_followed():
    # a sphere sitting on the circle, present only after the run ends: no clearance at all
    ghost = {"id": "ghost", "shape": "sphere", "center": [R, 0, H], "radius_m": 50,
             "start_s": 500}
    # a sphere that rides along 300 m above UAV1 (moving with it): clearance 300 − 100
    t = T
    p, v = _circle(t, 0.0)
    ride = {"id": "ride", "shape": "sphere", "radius_m": 100,
            "center": [f"{R}*cos({V0 / R}*t)", f"{R}*sin({V0 / R}*t)", f"{H + 300}"]}
    sc = _scenario(n_uavs=1, obstacles=[ghost, ride])
    m = M.compute_metrics(sc, {"uav1": M.UavTrack(t, p, v, np.full(len(t), np.nan))},
                          _target(t), {})
    by = m["uav"]["uav1"]["min_clearance_by_obstacle_m"]
    assert by["ghost"] is None
    assert by["ride"] == pytest.approx(200.0, abs=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-5, 5, allow_nan=False), min_size=1, max_size=60))
def test_violation_spans_cover_exactly_the_bad_samples(excess):
    e = np.asarray(excess)
    t = np.arange(len(e)) * 0.5
    spans = M.violation_spans(t, e, 1e-6, "x")
    covered = np.zeros(len(e), dtype=bool)
    for sp in spans:
        k0, k1 = int(sp["t_start_s"] / 0.5), int(sp["t_end_s"] / 0.5)
        assert sp["samples"] == k1 - k0 + 1
        assert not covered[k0:k1 + 1].any()
        covered[k0:k1 + 1] = True
        assert sp["by"] == pytest.approx(e[k0:k1 + 1].max(), abs=1e-6)
    assert np.array_equal(covered, e > 1e-6)
    # spans are maximal: neighbours of a span are within the limit
    for sp in spans:
        k0, k1 = int(sp["t_start_s"] / 0.5), int(sp["t_end_s"] / 0.5)
        assert k0 == 0 or e[k0 - 1] <= 1e-6
        assert k1 == len(e) - 1 or e[k1 + 1] <= 1e-6


def test_smoothness_of_a_telemetry_rate_track_is_taken_per_dt():
    """A circle sampled at 10 Hz gives the same GS/LS as at ΔT = 1 s (5.73° per ΔT)."""
    sc = _scenario(n_uavs=1)
    t = np.arange(0.0, 100.0001, 0.1)
    p, v = _circle(t, 0.0)
    u = M.compute_metrics(sc, {"uav1": M.UavTrack(t, p, v, np.full(len(t), np.nan))},
                          _target(t), {})["uav"]["uav1"]
    assert u["local_smoothness_deg"] == pytest.approx(math.degrees(V0 / R), rel=1e-3)
    assert u["turn_rate_dps"] == pytest.approx([math.degrees(V0 / R)] * 2, rel=1e-6)


def test_eq3_agrees_with_the_planners_check_sample():
    """Same definitions as companion.planner.limits: checking the recorded velocities is
    check_sample on the path those velocities fly (d_k = v_k ΔT)."""
    from companion.planner.limits import FlightLimits, check_sample

    sc = _scenario(n_uavs=1)
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 200.0)
    psi = np.cumsum(rng.normal(0, math.radians(20), size=len(t)))
    speed = rng.uniform(25, 75, size=len(t))
    vz = speed * np.tan(np.radians(rng.uniform(-35, 35, size=len(t))))
    v = np.stack([speed * np.cos(psi), speed * np.sin(psi), vz], axis=1)
    p = np.cumsum(v, axis=0) + [0, 0, 1000]
    ex = M.eq3_excess(M.UavTrack(t, p, v, np.full(len(t), np.nan)), sc.limits)
    ck = check_sample(np.vstack([[0, 0, 0], np.cumsum(v, axis=0)]), 1.0,
                      FlightLimits.from_scenario_limits(sc.limits))
    tol = 1e-6
    speed_bad = (ex["speed_h < v_min"] > tol) | (ex["speed_h > v_max"] > tol)
    gamma_bad = (ex["gamma < gamma_min"] > tol) | (ex["gamma > gamma_max"] > tol)
    turn_bad = ex["|turn_rate| > omega_max"][1:] > tol
    assert speed_bad.any() and gamma_bad.any() and turn_bad.any()
    assert np.array_equal(speed_bad, ck.speed_excess_mps > tol)
    assert np.array_equal(gamma_bad, ck.gamma_excess_rad > tol)
    assert np.array_equal(turn_bad, ck.turn_excess_rad > math.radians(tol))


def test_the_target_estimate_error_is_reported_where_truth_and_estimate_are_known():
    t = np.arange(5.0)
    true = np.stack([10.0 * t, np.zeros(5), np.zeros(5)], axis=1)
    est = true.copy()
    est[:, 0] = 0.0                                  # a stale estimate: error 10 m/s × t
    est[0] = np.nan                                  # no estimate yet
    got = M.estimate_error(M.TargetTrack(t, true, est))
    assert got == {"final": 40.0, "max": 40.0}
    est[-1, 0] = true[-1, 0]                         # found again at the end
    assert M.estimate_error(M.TargetTrack(t, true, est)) == {"final": 0.0, "max": 30.0}
    live = M.TargetTrack(t, np.full((5, 3), np.nan), est)   # a live run: no truth
    assert M.estimate_error(live) is None
