"""companion.sim.simulate: sampling, kinematics under eq. (3), determinism and the hooks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import metrics as M
from companion import sim
from companion.planner.planner import AvoidanceSettings
from companion.scenario import scenario_from_dict


def _scenario(duration_s=60, dt_s=1.0, target=(1000, 0, 0), known=None, obstacles=None,
              **sections):
    data = {
        "scenario": {"name": "unit-sim", "duration_s": duration_s, "dt_s": dt_s},
        "uav": [{"id": "uav1", "start": [0, 0, 1000], "heading_deg": 90},
                {"id": "uav2", "start": [300, 200, 1500]},
                {"id": "uav3", "start": [0, 500, 2000]}],
        "target": {"position": list(target)},
    }
    if known is not None:
        data["target"]["known"] = known
    if obstacles:
        data["obstacle"] = obstacles
    data["rolling"] = {"enabled": False}  # fixed ρ, σ, θ unless a test turns it on
    data.update(sections)
    return scenario_from_dict(data, source="unit-sim.toml")


def test_one_sample_per_dt_from_the_start_state():
    sc = _scenario(duration_s=30, dt_s=0.5)
    run = sim.simulate(sc)
    u1 = run.uavs["uav1"]
    assert u1.t_s == pytest.approx(np.arange(61) * 0.5)
    assert u1.position_m[0] == pytest.approx([0, 0, 1000])
    assert u1.velocity_mps[0] == pytest.approx([0, sc.limits.v0_mps, 0], abs=1e-9)  # 90° = north
    assert math.isnan(u1.planning_ms[0]) and np.all(u1.planning_ms[1:] > 0)
    assert run.target.true_m[10] == pytest.approx([1000, 0, 0])
    assert list(run.uavs) == ["uav1", "uav2", "uav3"]


def test_substeps_bound_the_distance_flown_per_substep():
    sc = _scenario()
    k = sim.substeps(sc)
    assert k == math.ceil(sc.limits.v_max_mps * sc.dt_s / sim.SUBSTEP_M)
    assert sc.limits.v_max_mps * sc.dt_s / k <= sim.SUBSTEP_M + 1e-9


def test_flight_satisfies_eq3_and_moves_no_faster_than_vmax():
    sc = _scenario(duration_s=120)
    run = sim.simulate(sc)
    for uid, tr in run.uavs.items():
        excess = M.eq3_excess(tr, sc.limits)
        for what, e in excess.items():
            assert np.all(e <= 1e-6 * 70), (uid, what, float(e.max()))
        step = np.linalg.norm(np.diff(tr.position_m[:, :2], axis=0), axis=1)
        assert np.all(step <= sc.limits.v_max_mps * sc.dt_s * (1 + 1e-9))


def test_runs_are_deterministic():
    sc = _scenario(duration_s=40, obstacles=[{"id": "ball", "shape": "sphere",
                                                "center": [2000, 0, 800], "radius_m": 300}])
    a, b = sim.simulate(sc), sim.simulate(sc)
    for uid in a.uavs:
        assert np.array_equal(a.uavs[uid].position_m, b.uavs[uid].position_m)


def test_target_estimator_hook_is_called_once_per_sample_and_recorded():
    sc = _scenario(duration_s=20)
    calls = []

    def offset_estimator(t_s, true_p, true_v, uav_p):
        calls.append((t_s, uav_p.shape))
        return np.asarray(true_p) + [0.0, 400.0, 0.0], np.zeros(3)

    run = sim.simulate(sc, target_estimator=offset_estimator)
    assert [c[0] for c in calls] == pytest.approx(np.arange(21.0))
    assert all(c[1] == (3, 3) for c in calls)
    assert run.target.estimate_m == pytest.approx(run.target.true_m + [0, 400, 0])


def test_settings_fn_is_called_once_per_dt_with_the_snapshot_and_used():
    ball = {"id": "ball", "shape": "sphere", "center": [1500, -600, 1000], "radius_m": 300}
    sc = _scenario(duration_s=40, obstacles=[ball])
    seen = []

    def settings(snap):
        seen.append(snap.t_s)
        return AvoidanceSettings.uniform(snap.n_uavs, len(snap.obstacles), 0.2, 0.2, 1.0)

    tuned = sim.simulate(sc, settings_fn=settings)
    plain = sim.simulate(sc)
    assert seen == pytest.approx(np.arange(40.0))
    moved = [not np.allclose(tuned.uavs[u].position_m, plain.uavs[u].position_m)
             for u in tuned.uavs]
    assert any(moved)  # the settings reached the planner


def test_sensed_truth_extrapolates_while_unseen():
    est = sim.SensedTruth(detect_radius_m=2000)
    far = np.array([[0.0, 0.0, 1000.0]])
    p, v = est(0.0, [100, 0, 0], [10, 0, 0], far)   # seen
    assert p == pytest.approx([100, 0, 0])
    p, v = est(5.0, [9000, 0, 0], [0, 30, 0], far)  # unseen: last seen, extrapolated
    assert p == pytest.approx([150, 0, 0]) and v == pytest.approx([10, 0, 0])
    p, v = est(6.0, [1500, 0, 0], [0, 30, 0], far)  # seen again
    assert p == pytest.approx([1500, 0, 0]) and v == pytest.approx([0, 30, 0])


def test_default_estimator_follows_the_scenario():
    assert isinstance(sim.default_target_estimator(_scenario(known=True), None),
                      sim.KnownTarget)
    rng = np.random.default_rng(0)
    assert isinstance(sim.default_target_estimator(_scenario(), rng), sim.EkfTarget)
    off = _scenario(estimation={"enabled": False})
    assert isinstance(sim.default_target_estimator(off, rng), sim.SensedTruth)


def test_horizon_override_is_recorded_in_the_scenario_as_run():
    run = sim.simulate(_scenario(duration_s=5), horizon=2)
    assert run.scenario.rolling.horizon == 2
    assert M.run_metrics(run)["horizon"] == 2


def test_progress_reports_every_sample():
    seen = []
    sim.simulate(_scenario(duration_s=10), progress=lambda d, n: seen.append((d, n)))
    assert seen == [(k, 11) for k in range(1, 12)]


def test_rolling_optimiser_is_used_when_the_scenario_enables_it():
    ball = {"id": "ball", "shape": "sphere", "center": [1500, -600, 1000], "radius_m": 300}
    off = _scenario(duration_s=30, obstacles=[ball])
    on = _scenario(duration_s=30, obstacles=[ball], rolling={"enabled": True, "horizon": 3})
    assert sim.default_settings_fn(off, sim.KnownTarget()) is None
    fn = sim.default_settings_fn(on, sim.KnownTarget())
    assert callable(fn)
    a, b = sim.simulate(off), sim.simulate(on)
    assert any(not np.allclose(a.uavs[u].position_m, b.uavs[u].position_m) for u in a.uavs)


def test_obstacle_appearing_inside_a_dt_gets_settings_of_the_right_shape():
    pop = {"id": "pop", "shape": "sphere", "center": [1500, -600, 1000], "radius_m": 300,
           "start_s": 10.5, "end_s": 20.25}
    sc = _scenario(duration_s=25, dt_s=1.0, obstacles=[pop])
    shapes = []

    def settings(snap):
        shapes.append((snap.t_s, len(snap.obstacles)))
        return AvoidanceSettings.uniform(snap.n_uavs, len(snap.obstacles), 1.0, 1.0, 0.0)

    run = sim.simulate(sc, settings_fn=settings)
    assert len(run.uavs["uav1"].t_s) == 26
    ts = [t for t, _ in shapes]
    assert any(10.5 <= t < 11 for t in ts) and any(20.25 <= t < 21 for t in ts)
    assert all(w == (1 if 10.5 <= t < 20.25 else 0) for t, w in shapes)
