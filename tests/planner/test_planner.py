"""The Planner object: wiring of LGVF, phase, cooperation, IIFDS and the eq. (3) filter."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.planner.lgvf import lgvf_velocity
from companion.planner.obstacles import ObstacleState
from companion.planner.params import PlannerParams
from companion.planner.planner import AvoidanceSettings, Planner, TeamSnapshot

ROOT = Path(__file__).resolve().parents[2]
STARTS_61 = np.array([[0.0, 0.0, 1000.0], [300.0, 200.0, 1500.0], [0.0, 500.0, 2000.0]])
PP = PlannerParams()


def _snap(pos, vel=None, target=(1000.0, 0.0, 0.0), target_vel=(0.0, 0.0, 0.0), obstacles=()):
    pos = np.asarray(pos, dtype=float)
    vel = np.tile([50.0, 0.0, 0.0], (len(pos), 1)) if vel is None else vel
    return TeamSnapshot(0.0, pos, np.asarray(vel, dtype=float), np.asarray(target, float),
                        np.asarray(target_vel, float), tuple(obstacles))


def _sphere(center, radius=300.0, vel=(0.0, 0.0, 0.0), id_="s"):
    return ObstacleState(id_, "sphere", np.asarray(center, float), np.asarray(vel, float),
                         radius_m=radius)


# -- params -----------------------------------------------------------------------

def test_params_defaults_are_table_2_and_validated():
    assert PP.v0_mps == 50 and PP.standoff_radius_m == 500 and PP.phase_gains == (0.005, 0.008)
    assert PP.limits.omega_max_rad_s == pytest.approx(math.radians(30))
    assert PlannerParams(n_uavs=4).phase_gains == (0.005, 0.008, 0.008)  # extended
    assert PlannerParams(n_uavs=1).phase_gains == ()
    assert PlannerParams(n_uavs=2).phase_gains == (0.005,)
    assert PlannerParams(delta_d_m=0.0).delta_d_m == pytest.approx(200.0)
    for bad, match in [({"v0_mps": 80.0}, "v0_mps"), ({"n_uavs": 0}, "n_uavs"),
                       ({"phase_gains": (0.1, -0.1)}, "phase_gains"),
                       ({"guidance": "pid"}, "guidance"), ({"method": "apf"}, "method"),
                       ({"rho": -1.0}, "rho")]:
        with pytest.raises(ValueError, match=match):
            PlannerParams(**bad)


def test_params_from_scenario():
    from companion.scenario import load_scenario

    sc = load_scenario(ROOT / "configs" / "scenarios" / "paper-6.3.toml",
                       {"tracking.standoff_radius_m": "600", "avoidance.method": "ifds"})
    pp = PlannerParams.from_scenario(sc)
    assert pp.n_uavs == len(sc.uavs)
    assert pp.standoff_radius_m == 600.0 and pp.method == "ifds"
    assert pp.v_max_mps == sc.limits.v_max_mps and pp.d_safe_m == sc.cooperation.d_safe_m
    assert pp.buffer_m == sc.avoidance.buffer_m and len(pp.phase_gains) == pp.n_uavs - 1
    assert all(isinstance(v, float) for v in (pp.v0_mps, pp.rho, pp.theta_rad, pp.d_inf_m))


# -- guidance wiring ------------------------------------------------------------------

def test_free_space_leader_flies_the_lgvf_at_v0():
    snap = _snap(STARTS_61)
    d = Planner(PP).desired_velocities(snap)
    u1 = lgvf_velocity(STARTS_61[0] - snap.target_position_m, 50.0, 500.0, 500.0, 0.01)
    np.testing.assert_allclose(d[0], u1, atol=1e-9)
    assert np.hypot(*d[1, :2]) != pytest.approx(50.0)  # followers at their phase speeds


def test_leader_ignores_the_followers():
    pl = Planner(PP)
    a = pl.desired_velocities(_snap(STARTS_61))
    moved = STARTS_61.copy()
    moved[1:] = STARTS_61[0] + [[60.0, 0, 0], [0, 70.0, 0]]  # followers right next to it
    b = pl.desired_velocities(_snap(moved))
    np.testing.assert_allclose(a[0], b[0])


def test_follower_does_not_close_on_the_leader_on_its_virtual_sphere():
    """A follower on the leader's virtual sphere (radius d_safe), catching up from behind
    (same phase: its phase speed is higher): relative to the leader it does not close."""
    pp = PlannerParams(n_uavs=2, phase_gains=(0.005,))
    leader = np.array([2000.0, 0.0, 500.0])
    follower = leader + [-pp.d_safe_m * 1.0001, 0.0, 0.0]
    # a far target to the east: both LGVF fields point +x
    snap = _snap([leader, follower], target=(2000.0 + 1e6, 0.0, 500.0))
    step = Planner(pp).step(snap, 1.0)
    d, speeds = step.desired_mps, step.info["speeds_mps"]
    assert speeds[1] > speeds[0] + 5.0
    n_hat = (follower - leader) / np.linalg.norm(follower - leader)
    free = lgvf_velocity(follower - snap.target_position_m, speeds[1], 500.0, 500.0, 0.01)
    assert np.dot(free - d[0], n_hat) < -5.0     # unmodulated it would close at > 5 m/s
    assert np.dot(d[1] - d[0], n_hat) > -0.01    # modulated: no closing on the surface
    assert step.info["obstacle_ids"] == ("uav[0]",)
    assert step.info["avoided"].tolist() == [[False], [True]]
    assert step.info["dominant"] == [None, "uav[0]"]


def test_moving_target_speed_and_no_root():
    pl = Planner(PP)
    slow = pl.step(_snap(STARTS_61, target_vel=(10.0, 5.0, 0.0)), 1.0)
    np.testing.assert_allclose(np.hypot(slow.desired_mps[:, 0], slow.desired_mps[:, 1]),
                               slow.info["speeds_mps"], rtol=1e-9)
    assert not slow.info["target_no_root"].any()
    base = pl.step(_snap(STARTS_61), 1.0).info["speeds_mps"]
    fast = pl.step(_snap(STARTS_61, target_vel=(0.0, 60.0, 0.0)), 1.0)
    # at 60 m/s the target outruns the phase speeds ≤ 60: those are raised to v_max
    assert (base <= 60.0).sum() == 2
    np.testing.assert_allclose(fast.info["speeds_mps"],
                               np.where(base <= 60.0, PP.v_max_mps, base))
    assert not fast.info["target_no_root"].any()
    faster = pl.step(_snap(STARTS_61, target_vel=(0.0, 90.0, 0.0)), 1.0)
    assert faster.info["target_no_root"].all()
    assert np.isfinite(faster.desired_mps).all()
    assert (faster.desired_mps[:, 1] > 0.9 * PP.v_max_mps).all()  # chases north


def test_goal_guidance_is_the_sink_fluid():
    pp = PlannerParams(n_uavs=1, phase_gains=(), guidance="goal")
    snap = _snap([[0.0, 0.0, 500.0]], target=(4000.0, 4000.0, 500.0))
    d = Planner(pp).desired_velocities(snap)
    np.testing.assert_allclose(d[0], [50 / math.sqrt(2), 50 / math.sqrt(2), 0.0])


def test_info_names_the_dominant_obstacle_and_weights_sum_to_one():
    obs = [_sphere([2500.0, 0.0, 1000.0], 300.0, id_="near"),
           _sphere([-9000.0, 0.0, 1000.0], 300.0, id_="far")]
    snap = _snap(STARTS_61 + [1900.0, 0, 0], obstacles=obs)
    info = Planner(PP).step(snap, 1.0).info
    assert info["dominant"][0] == "near"
    assert info["obstacle_ids"] == ("near", "far", "uav[0]", "uav[1]")
    assert info["weights"].shape == info["gamma"].shape == info["avoided"].shape == (3, 4)
    np.testing.assert_allclose(info["weights"].sum(axis=1), 1.0)
    assert (info["weights"][~info["avoided"]] == 0).all()
    assert info["phase_errors_rad"].shape == (2,) and info["nonfinite"] == 0


def test_info_reads_as_a_full_dict_whichever_way_it_is_read_first():
    """PlanStep.info computes its obstacle entries on first use (snapshot.LazyInfo):
    `in`, iteration, len, get, items and [] all see the same complete dict."""
    obs = [_sphere([2500.0, 0.0, 1000.0], 300.0, id_="near", vel=(-10.0, 0.0, 0.0))]
    snap = _snap(STARTS_61 + [1900.0, 0, 0], obstacles=obs)
    full = {"phase_errors_rad", "speeds_mps", "alpha", "target_no_root", "nonfinite",
            "batched", "obstacle_ids", "avoided", "gamma", "weights", "dominant",
            "virtual_active"}
    planner = Planner(PP)
    reads = [lambda i: "gamma" in i, lambda i: list(i), len, lambda i: i.get("dominant"),
             lambda i: dict(i.items()), lambda i: i["weights"], repr]
    ref = planner.step(snap, 1.0).info
    ref_keys = set(ref.keys())
    assert full <= ref_keys
    for read in reads:
        info = planner.step(snap, 1.0).info
        read(info)
        assert set(info) == ref_keys and len(info) == len(ref_keys)
        assert info["dominant"] == ref["dominant"] == ["near"] * 3
        np.testing.assert_array_equal(info.get("gamma"), ref["gamma"])
    assert "gamma" in planner.step(snap, 1.0).info                 # each on a fresh info
    assert len(planner.step(snap, 1.0).info) == len(ref_keys)
    assert planner.step(snap, 1.0).info.get("weights") is not None
    assert set(planner.step(snap, 1.0).info.copy()) == ref_keys
    with pytest.raises(KeyError):
        planner.step(snap, 1.0).info["no-such-entry"]


def test_settings_per_uav_change_the_modulation_and_bad_shapes_are_errors():
    obs = [_sphere([1500.0, 0.0, 1000.0], 400.0)]
    snap = _snap(STARTS_61 + [500.0, -100, 0], obstacles=obs)
    pl = Planner(PP)
    base = pl.desired_velocities(snap)
    np.testing.assert_allclose(
        pl.desired_velocities(snap, AvoidanceSettings.uniform(3, 1, PP.rho, PP.sigma,
                                                              PP.theta_rad)), base)
    s = AvoidanceSettings.uniform(3, 1, PP.rho, PP.sigma, PP.theta_rad)
    tuned = AvoidanceSettings(s.rho * [[5.0], [1.0], [1.0]], s.sigma, s.theta_rad)
    other = pl.desired_velocities(snap, tuned)
    assert not np.allclose(other[0], base[0])
    with pytest.raises(ValueError, match=r"\(N, W\)"):
        pl.desired_velocities(snap, AvoidanceSettings.uniform(3, 2, 1.0, 1.0, 0.0))
    with pytest.raises(ValueError, match="built for"):
        pl.desired_velocities(_snap(STARTS_61[:2]))
    with pytest.raises(ValueError, match="positions_m"):
        _snap([[0.0, 0.0, np.nan]] * 3)


# -- robustness -------------------------------------------------------------------------

coord = st.floats(-3000, 3000)
point = st.tuples(coord, coord, st.floats(0, 3500))
velocity = st.tuples(st.floats(-80, 80), st.floats(-80, 80), st.floats(-30, 30))


@st.composite
def snapshots(draw):
    target = np.array(draw(point)) * [1, 1, 0]
    pos = np.array([draw(point) for _ in range(3)])
    obstacles = []
    for k in range(draw(st.integers(0, 3))):
        shape = draw(st.sampled_from(["sphere", "cylinder", "cone"]))
        ref = np.array(draw(point))
        vel = np.array(draw(velocity)) * [1, 1, 0]
        extra = {"radius_m": draw(st.floats(50, 1000))}
        if shape != "sphere":
            extra["height_m"] = draw(st.floats(100, 3000))
        obstacles.append(ObstacleState(f"o{k}", shape, ref, vel, **extra))
    special = draw(st.sampled_from(["none", "colocated", "over_target", "in_obstacle"]))
    if special == "colocated":
        pos[1] = pos[0]
        pos[2] = pos[0] + draw(st.sampled_from([0.0, 1e-9, 1.0]))
    elif special == "over_target":
        pos[draw(st.integers(0, 2)), :2] = target[:2]
    elif special == "in_obstacle" and obstacles:
        pos[draw(st.integers(0, 2))] = obstacles[0].reference_m
    vel = np.array([draw(st.one_of(st.just((0.0, 0.0, 0.0)), velocity)) for _ in range(3)])
    tv = np.array(draw(st.one_of(st.just((0.0, 0.0, 0.0)), velocity)))
    return TeamSnapshot(0.0, pos, vel, target, tv, tuple(obstacles))


@settings(max_examples=100, deadline=None)
@given(snapshots(), st.floats(0.05, 1.0))
def test_never_nan_or_inf_and_commands_are_flyable(snap, dt):
    step = Planner(PP).step(snap, dt)
    assert np.isfinite(step.desired_mps).all() and np.isfinite(step.velocity_mps).all()
    assert (np.linalg.norm(step.desired_mps, axis=1) <= PP.v_max_mps + 1e-9).all()
    vh = np.hypot(step.velocity_mps[:, 0], step.velocity_mps[:, 1])
    assert (vh >= PP.v_min_mps - 1e-9).all() and (vh <= PP.v_max_mps + 1e-9).all()
    assert step.info["nonfinite"] == 0
    assert np.isfinite(step.info["gamma"]).all() and np.isfinite(step.info["weights"]).all()


# -- closed loop --------------------------------------------------------------------------

def test_closed_loop_from_the_6_1_starts_reaches_the_standoff_circle_and_height():
    """3 UAVs from the section 6.1 starts, static target; Euler steps of the flyable
    commands (dt 0.5 s). Heights converge slowly (λ = 0.01: time constant ~1000 s)."""
    pl = Planner(PP)
    target = np.array([1000.0, 0.0, 0.0])
    pos = STARTS_61.copy()
    vel = np.tile([50.0, 0.0, 0.0], (3, 1))
    dt = 0.5
    min_sep = np.inf
    for k in range(11000):
        step = pl.step(TeamSnapshot(k * dt, pos, vel, target, np.zeros(3)), dt)
        vel = step.velocity_mps
        pos = pos + vel * dt
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)[np.triu_indices(3, 1)]
        min_sep = min(min_sep, d.min())
    rel = pos - target
    r = np.hypot(rel[:, 0], rel[:, 1])
    np.testing.assert_allclose(r, PP.standoff_radius_m, rtol=0.05)
    np.testing.assert_allclose(rel[:, 2], PP.height_m, rtol=0.05)
    # phase spacing 2π/3 (static target, Fig. 12)
    np.testing.assert_allclose(step.info["phase_errors_rad"], 0.0, atol=math.radians(3.0))
    assert min_sep > PP.d_safe_m


def test_a_receding_leader_is_not_an_obstacle():
    """Follower just ahead of the leader and pulling away: no modulation by the leader's
    virtual sphere (the lock the closing-only rule prevents), and it is reported so."""
    pp = PlannerParams(n_uavs=2, phase_gains=(0.005,))
    leader = np.array([2000.0, 0.0, 500.0])
    follower = leader + [pp.d_safe_m * 1.2, 0.0, 0.0]
    snap = _snap([leader, follower], target=(2000.0 + 1e6, 0.0, 500.0))
    step = Planner(pp).step(snap, 1.0)
    free = lgvf_velocity(follower - snap.target_position_m, step.info["speeds_mps"][1],
                         500.0, 500.0, 0.01)
    np.testing.assert_allclose(step.desired_mps[1], free, atol=1e-9)
    assert not step.info["virtual_active"][1].any()
    assert not step.info["avoided"][1].any() and step.info["dominant"][1] is None


def test_a_follower_passing_wide_of_the_leader_is_not_deflected():
    """Follower behind the leader and 230 m above it, closing on it (the leader's sphere
    in play for the spacing guard) but its straight relative motion passing outside the
    near zone (√2 r): eq. (20) does not bend its flow (the 3-D lock of docs/planner.md,
    "Deflect only a motion that comes near"); aimed at the leader instead, it is deflected."""
    pp = PlannerParams(n_uavs=2, phase_gains=(0.005,))
    leader = np.array([2000.0, 0.0, 500.0])
    target = (2000.0 + 1e6, 0.0, 500.0)
    for lift, enters in ((230.0, False), (0.0, True)):
        follower = leader + [-pp.d_safe_m * 2.0, 0.0, lift]
        snap = _snap([leader, follower], target=target,
                     vel=[[pp.v0_mps * 0.6, 0.0, 0.0], [pp.v0_mps, 0.0, 0.0]])
        step = Planner(pp).step(snap, 1.0)
        free = lgvf_velocity(follower - snap.target_position_m, step.info["speeds_mps"][1],
                             500.0, 500.0, 0.01)
        closing = (free - step.desired_mps[0]) @ (follower - leader) < 0.0
        assert closing
        assert bool(step.info["virtual_active"][1, 0]) == enters
        if not enters:
            np.testing.assert_allclose(step.desired_mps[1], free, atol=1e-9)
        else:
            assert np.abs(step.desired_mps[1] - free).max() > 1.0


def test_uavs_no_earlier_uav_can_affect_are_batched_with_the_same_result():
    from companion.planner.iifds import modulate
    from companion.planner.lgvf import moving_target_velocity
    from companion.planner.obstacles import build_field

    obs = [_sphere([1500.0, 300.0, 1200.0], 400.0, vel=(5.0, 0.0, 0.0))]
    pos = np.array([[0.0, 0.0, 1000.0], [60.0, 40.0, 1000.0], [-700.0, 600.0, 1400.0]])
    snap = _snap(pos, obstacles=obs, target_vel=(8.0, 3.0, 0.0))
    step = Planner(PP).step(snap, 1.0)
    assert step.info["batched"].tolist() == [True, False, True]
    field = build_field(snap.obstacles, PP.expansion, PP.buffer_m)
    for i in (0, 2):  # exactly the single-UAV computation: modulated own field, saturated
        u = lgvf_velocity(pos[i] - snap.target_position_m, step.info["speeds_mps"][i],
                          500.0, 500.0, 0.01)
        u = moving_target_velocity(u, snap.target_velocity_mps, step.info["speeds_mps"][i])
        one = modulate(pos[i], u, field, PP.rho, PP.sigma, PP.theta_rad, PP.method,
                       PP.moving_decay)
        one = one * min(1.0, PP.v_max_mps / np.linalg.norm(one))
        np.testing.assert_allclose(step.desired_mps[i], one, rtol=1e-12, atol=1e-12)


def test_closed_loop_moving_target_keeps_the_standoff_radius_in_the_target_frame():
    """Target at 15 m/s (eqs. 9/10 in the loop): the UAVs circle it at R in its frame;
    the phase errors keep oscillating (Fig. 12), so only the radius is asserted."""
    pl = Planner(PP)
    tv = np.array([15.0, 0.0, 0.0])
    pos = STARTS_61.copy()
    vel = np.tile([50.0, 0.0, 0.0], (3, 1))
    dt = 0.5
    radii = []
    for k in range(3000):
        target = np.array([1000.0, 0.0, 0.0]) + tv * k * dt
        step = pl.step(TeamSnapshot(k * dt, pos, vel, target, tv), dt)
        vel = step.velocity_mps
        pos = pos + vel * dt
        if k >= 2000:
            rel = pos - (target + tv * dt)
            radii.append(np.hypot(rel[:, 0], rel[:, 1]))
    np.testing.assert_allclose(np.array(radii), PP.standoff_radius_m, rtol=0.05)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_any_team_size(n):
    rng = np.random.default_rng(n)
    pp = PlannerParams(n_uavs=n)
    pl = Planner(pp)
    obs = [_sphere([800.0, 0.0, 900.0], 300.0, vel=(3.0, 0.0, 0.0))]
    for _ in range(20):
        pos = np.column_stack([rng.uniform(-1500, 1500, (n, 2)), rng.uniform(300, 2500, n)])
        step = pl.step(_snap(pos, obstacles=obs, target=(0.0, 0.0, 0.0)), 0.5)
        assert step.velocity_mps.shape == (n, 3) and np.isfinite(step.velocity_mps).all()
        assert step.info["gamma"].shape == (n, 1 + n - 1) == step.info["weights"].shape
        assert step.info["phase_errors_rad"].shape == (n - 1,)
        assert len(step.info["dominant"]) == n and step.info["dominant"][0] == "s"


def test_parked_virtual_spheres_change_nothing():
    """UAV2 closing on UAV1 (its sphere active) in a 3-UAV team, where UAV2's field also
    holds a parked sphere in UAV3's slot: ū_2 equals IIFDS over the real obstacle plus
    UAV1's sphere alone (passed over: θ = +π/2, the pass rule for the scenario's settings,
    UAV2 at UAV1's height)."""
    from companion.planner.cooperation import (
        PASS_THETA_RAD,
        cluster_velocity,
        pass_sides,
        saturate,
    )
    from companion.planner.iifds import modulate
    from companion.planner.obstacles import build_field, virtual_spheres

    obs = [_sphere([1500.0, -900.0, 1000.0], 300.0)]
    leader = np.array([0.0, 0.0, 1000.0])
    pos = np.array([leader, leader + [-130.0, 10.0, 0.0], [-1200.0, 1500.0, 900.0]])
    snap = _snap(pos, obstacles=obs, target=(1e5, 0.0, 0.0))
    step = Planner(PP).step(snap, 1.0)
    assert step.info["virtual_active"][1, 0] and not step.info["batched"][1]
    d = step.desired_mps
    u_b = lgvf_velocity(pos[1] - snap.target_position_m, step.info["speeds_mps"][1],
                        500.0, 500.0, 0.01)
    u = cluster_velocity(1, pos, d, u_b, PP.d_inf_m, PP.delta_d_m, PP.v0_mps, PP.v_max_mps)
    field = build_field(snap.obstacles, PP.expansion, PP.buffer_m).concat(
        virtual_spheres(pos[:1], d[:1], PP.virtual_radius_m, ["uav[0]"]))
    theta = np.array([PP.theta_rad, PASS_THETA_RAD * pass_sides(pos[:, 2])[1, 0]])
    one = saturate(modulate(pos[1], u, field, PP.rho, PP.sigma, theta, PP.method,
                            PP.moving_decay), PP.v_max_mps)
    np.testing.assert_allclose(d[1], one, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_a_real_threat_wins_over_a_virtual_sphere_on_its_surface(seed):
    """A follower on the (buffered) surface of a real threat and inside an earlier UAV's
    virtual sphere: the real threat's surface is not entered (n̂·(ū − v) ≥ 0), whatever
    the sphere asks for. In one combined weighted sum the sphere (Γ < 1, ω̃ = 1) would
    take all the weight and the follower fly into the threat."""
    from companion.planner.iifds import modulate
    from companion.planner.obstacles import build_field, gamma_normal, virtual_spheres

    rng = np.random.default_rng(seed)
    threat = _sphere([0.0, 0.0, 1000.0], 400.0, vel=tuple(rng.uniform(-10, 10, 3)))
    real = build_field([threat], PP.expansion, PP.buffer_m)
    radius = float(real.axes_m[0, 0])
    n_out = rng.normal(size=3)
    n_out /= np.linalg.norm(n_out)
    p = real.center_m[0] + radius * n_out               # on the model surface, Γ = 1
    # the earlier UAV 60 m away on the threat's side, so its sphere pushes inward
    other = p - 60.0 * n_out
    u = rng.uniform(-50, 50, 3)
    field = real.concat(virtual_spheres(other[None], rng.uniform(-50, 50, (1, 3)),
                                        PP.d_safe_m, ["uav[0]"]))
    assert field.virtual.tolist() == [False, True]
    ubar = modulate(p, u, field, 1.0, 1.0, 0.0)
    gam, n_hat = gamma_normal(real, p)
    assert gam[0] == pytest.approx(1.0, abs=1e-9)
    assert float(n_hat[0] @ (ubar - real.velocity_mps[0])) >= -1e-9
