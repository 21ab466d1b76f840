"""The escape guard (companion/planner/escape_guard.py, `avoidance.escape_guard`):
what it sends is flyable, it leaves a command alone where there is room, and a UAV that
starts with room to turn never goes below the buffer of a static field, whatever the
guidance asks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.geometry import signed_distance_m
from companion.planner.escape_candidates import N_HEADINGS, candidates
from companion.planner.escape_guard import MARGIN_M, guard_commands
from companion.planner.escape_paths import BENDS, STRAIGHT_M, _escapes, _scores
from companion.planner.limits import FlightLimits, limit_velocity
from companion.planner.obstacles import ObstacleState
from companion.planner.params import PlannerParams
from companion.planner.planner import Planner, TeamSnapshot

LIM = FlightLimits()
BUF = 60.0
DT = 0.125


def _cyl(i: str, x: float, y: float, r: float = 300.0, h: float = 2000.0,
         v: tuple = (0.0, 0.0, 0.0)) -> ObstacleState:
    return ObstacleState(id=i, shape="cylinder", reference_m=[x, y, 0.0], velocity_mps=v,
                         radius_m=r, height_m=h)


def _clearance(obstacles, p: np.ndarray) -> float:
    return min(float(signed_distance_m(o, o.reference_m, p)) for o in obstacles)


def _fly(obstacles, p0, psi0_rad, goal, steps: int, guard: bool = True):
    """A UAV whose guidance is 'straight at the goal at 50 m/s' (blind to obstacles),
    through the eq. (3) filter and (optionally) the guard; returns positions, velocities."""
    p = np.array(p0, dtype=float)
    v = 50.0 * np.array([math.cos(psi0_rad), math.sin(psi0_rad), 0.0])
    ps, vs = [p.copy()], [v.copy()]
    for _ in range(steps):
        want = np.asarray(goal, float) - p
        want = 50.0 * want / max(np.linalg.norm(want), 1e-9)
        c = limit_velocity(v[None], want[None], DT, LIM, p[None, 2])
        if guard:
            c = guard_commands(p[None], v[None], c, DT, obstacles, LIM, BUF)[0]
        v = c[0]
        p = p + v * DT
        ps.append(p.copy())
        vs.append(v.copy())
    return np.array(ps), np.array(vs)


def test_the_escapes_are_what_the_vehicle_would_fly() -> None:
    """j straight chords at v_min (climbing at the candidate's flight-path angle),
    then the extreme heading at v_min every step, level: the straight vertices are the
    line samples, and every turn vertex lies on the circle whose samples are checked
    (within the lip of one)."""
    p = np.array([10.0, -20.0, 900.0])
    cand = np.array([[40.0, 25.0, 3.0]])
    line, t_line, circ, t_circ, lip = _escapes(p, cand, DT, LIM.v_min_mps,
                                                LIM.omega_max_rad_s)
    chord = LIM.v_min_mps * DT
    psi0 = math.atan2(cand[0, 1], cand[0, 0])
    tan_g = cand[0, 2] / math.hypot(cand[0, 0], cand[0, 1])
    for j in (0, 1, 7, line.shape[1] - 1):
        q = p + cand[0] * DT
        for _ in range(j):
            q = q + chord * np.array([math.cos(psi0), math.sin(psi0), tan_g])
        np.testing.assert_allclose(line[0, j], q, atol=1e-6)
        assert np.all(circ[0, j, :, :, 2] == line[0, j, 2])       # the turn is level
        assert t_line[j] == pytest.approx((j + 1) * DT)
        for s, sign in enumerate((1.0, -1.0)):
            cen = circ[0, j, s, :, :2].mean(axis=0)
            r_p = np.linalg.norm(circ[0, j, s, 0, :2] - cen)
            v, psi = q.copy(), psi0
            for _ in range(200):
                psi += sign * LIM.omega_max_rad_s * DT
                v = v + chord * np.array([math.cos(psi), math.sin(psi), 0.0])
                assert np.linalg.norm(v[:2] - cen) == pytest.approx(r_p, abs=1e-6)
                assert np.linalg.norm(circ[0, j, s, :, :2] - v[:2], axis=1).min() <= lip + 1e-6
    assert line.shape[1] - 1 == math.ceil(STRAIGHT_M / chord - 1e-9)


@pytest.mark.parametrize("frac", BENDS)
def test_a_bent_escape_is_what_the_vehicle_flies_and_its_continuation_is_a_candidate(
        frac: float) -> None:
    """A bent escape: after the candidate, chords of v_min·dt each turned frac·ω_max·dt
    further, level, then the full turn. Flying its first chord is the guard's candidate
    at that heading (v_min, level) from the next state, and that candidate's bent escape
    one chord shorter is the same path with the same circle samples, so a sent bent
    escape stays viable (the static invariant)."""
    p = np.array([10.0, -20.0, 900.0])
    cand = np.array([[40.0, 25.0, 3.0]])
    bend = frac * LIM.omega_max_rad_s * DT
    line, t_line, circ, t_circ, _ = _escapes(p, cand, DT, LIM.v_min_mps,
                                             LIM.omega_max_rad_s, bend=bend)
    chord = LIM.v_min_mps * DT
    q, psi = p + cand[0] * DT, math.atan2(cand[0, 1], cand[0, 0])
    for j in range(line.shape[1]):
        np.testing.assert_allclose(line[0, j], q, atol=1e-6)
        psi += bend
        q = q + chord * np.array([math.cos(psi), math.sin(psi), 0.0])
    p1 = p + cand[0] * DT
    heads = candidates(p1, cand[0], cand[0], DT, LIM, False)[2 * N_HEADINGS + 1:-1]
    nxt = heads[np.argmin(np.abs(np.arctan2(heads[:, 1], heads[:, 0])
                                 - (math.atan2(cand[0, 1], cand[0, 0]) + bend)))]
    assert np.linalg.norm(nxt[:2]) == pytest.approx(LIM.v_min_mps) and nxt[2] == 0.0
    line2, t2, circ2, tc2, _ = _escapes(p1, nxt[None], DT, LIM.v_min_mps,
                                        LIM.omega_max_rad_s, bend=bend)
    np.testing.assert_allclose(line2[0, :-1], line[0, 1:], atol=1e-6)
    np.testing.assert_allclose(circ2[0, :-1], circ[0, 1:], atol=1e-6)
    np.testing.assert_allclose(t2[:-1] + DT, t_line[1:], atol=1e-9)


def test_a_passage_the_straight_escapes_refuse_is_flown_on_a_bent_one(monkeypatch) -> None:
    """Three cylinders round a UAV flying east at 50 m/s (a layout found by a seeded
    search for the case): every straight escape and both turns at once come within the
    buffer, a bent one keeps it, so the command is sent unchanged; without the bent
    escapes the guard would turn the UAV from a passage it can fly (generated world 164:
    held circling at v_min in front of a gap the flow crosses, until a threat arrived)."""
    obs = (_cyl("a", 9.0, 306.0, r=183.0), _cyl("b", 309.0, -383.0, r=344.0),
           _cyl("c", 560.0, 123.0, r=155.0))
    p = np.array([0.0, 0.0, 900.0])
    v = np.array([[50.0, 0.0, 0.0]])
    thr = BUF + MARGIN_M
    bent = _scores(p, v, DT, LIM.v_min_mps, LIM.omega_max_rad_s, obs, thr)[0]
    out, changed = guard_commands(p[None], v, v.copy(), DT, obs, LIM, BUF)
    assert bent >= 0.0 and not changed[0] and np.array_equal(out, v)
    import companion.planner.escape_paths as eg
    monkeypatch.setattr(eg, "BENDS", ())
    assert _scores(p, v, DT, LIM.v_min_mps, LIM.omega_max_rad_s, obs, thr)[0] < 0.0
    assert guard_commands(p[None], v, v.copy(), DT, obs, LIM, BUF)[1][0]


def test_nothing_near_leaves_the_commands_unchanged() -> None:
    obs = (_cyl("far", 5000.0, 0.0),)
    p = np.array([[0.0, 0.0, 800.0], [0.0, 300.0, 900.0]])
    v = np.array([[50.0, 0.0, 0.0], [0.0, 50.0, 0.0]])
    c = np.array([[49.0, 5.0, 1.0], [3.0, 60.0, -2.0]])
    out, changed = guard_commands(p, v, c, DT, obs, LIM, BUF)
    assert not changed.any()
    assert np.array_equal(out, c)


def test_moving_threats_are_left_to_the_iifds_flow_unless_asked() -> None:
    """A threat 200 m ahead coming at the UAV: the default guard leaves the command alone
    (moving obstacles are the IIFDS moving-obstacle flow's); moving=True guards it."""
    obs = (_cyl("threat", 500.0, 0.0, r=300.0, v=(-15.0, 0.0, 0.0)),)
    p = np.array([[0.0, 0.0, 800.0]])
    v = np.array([[50.0, 0.0, 0.0]])
    out, changed = guard_commands(p, v, v.copy(), DT, obs, LIM, BUF)
    assert not changed.any() and np.array_equal(out, v)
    _, changed = guard_commands(p, v, v.copy(), DT, obs, LIM, BUF, moving=True)
    assert changed.all()


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_a_command_left_alone_is_viable_on_every_obstacle(seed: int) -> None:
    """The shortcuts (obstacles too far to matter skipped, the turn-at-once bound) never
    pass a command that the full escape scoring over every obstacle would refuse."""
    rng = np.random.default_rng(seed)
    obs = [_cyl(f"c{k}", *rng.uniform(-1500.0, 1500.0, 2), r=rng.uniform(50.0, 500.0))
           for k in range(int(rng.integers(1, 6)))]
    p = np.array([[*rng.uniform(-1500.0, 1500.0, 2), 900.0]])
    psi = rng.uniform(-math.pi, math.pi)
    v = rng.uniform(LIM.v_min_mps, LIM.v_max_mps) * np.array([[math.cos(psi), math.sin(psi), 0.0]])
    c = limit_velocity(v, rng.normal(0.0, 50.0, (1, 3)), DT, LIM, p[:, 2])
    out, changed = guard_commands(p, v, c, DT, obs, LIM, BUF)
    if not changed[0]:
        assert np.array_equal(out, c)
        assert _scores(p[0], c, DT, LIM.v_min_mps, LIM.omega_max_rad_s, obs,
                       BUF + MARGIN_M)[0] >= 0.0


def test_a_wall_ahead_turns_the_uav_before_it_and_the_buffer_holds() -> None:
    """Guidance straight through a cylinder: without the guard the UAV flies in; with it
    every sample keeps the buffer, and every step obeys eq. (3)."""
    obs = (_cyl("wall", 1500.0, 0.0, r=400.0),)
    blind, _ = _fly(obs, [0.0, 0.0, 800.0], 0.0, [3000.0, 0.0, 800.0], 400, guard=False)
    assert min(_clearance(obs, q) for q in blind) < 0.0
    ps, vs = _fly(obs, [0.0, 0.0, 800.0], 0.0, [3000.0, 0.0, 800.0], 400)
    assert min(_clearance(obs, q) for q in ps) >= BUF
    psi = np.arctan2(vs[:, 1], vs[:, 0])
    turn = np.abs(np.mod(np.diff(psi) + math.pi, 2 * math.pi) - math.pi)
    assert turn.max() <= LIM.omega_max_rad_s * DT + 1e-9
    sp = np.hypot(vs[:, 0], vs[:, 1])
    assert sp.min() >= LIM.v_min_mps - 1e-9 and sp.max() <= LIM.v_max_mps + 1e-9


def test_a_crease_between_two_overlapping_cylinders_is_not_entered() -> None:
    """The generated worlds' failure: guidance into the concave seam of two cylinders."""
    obs = (_cyl("a", 1200.0, 350.0, r=300.0), _cyl("b", 1200.0, -350.0, r=300.0))
    ps, _ = _fly(obs, [0.0, 0.0, 800.0], 0.0, [1200.0, 0.0, 800.0], 600)
    assert min(_clearance(obs, q) for q in ps) >= BUF


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), climbing=st.booleans())
def test_a_uav_that_starts_with_room_to_turn_never_goes_below_the_buffer(
        seed: int, climbing: bool) -> None:
    """Random static fields (cylinders, spheres, boxes), random starts with room to turn,
    guidance blind to the obstacles (level, or climbing / sinking at up to γ_max to a
    goal 300–2500 m up): the buffer holds at every step."""
    rng = np.random.default_rng(seed)
    obs = []
    for k in range(int(rng.integers(1, 7))):
        x, y = rng.uniform(300.0, 2500.0), rng.uniform(-1200.0, 1200.0)
        kind = rng.choice(["cylinder", "sphere", "box"])
        if kind == "cylinder":
            obs.append(_cyl(f"c{k}", x, y, r=rng.uniform(100.0, 400.0)))
        elif kind == "sphere":
            obs.append(ObstacleState(id=f"s{k}", shape="sphere", reference_m=[x, y, 900.0],
                                     velocity_mps=[0, 0, 0], radius_m=rng.uniform(100, 400)))
        else:
            obs.append(ObstacleState(id=f"b{k}", shape="box", reference_m=[x, y, 900.0],
                                     velocity_mps=[0, 0, 0],
                                     size_m=tuple(rng.uniform(80.0, 400.0, 3))))
    p0 = [0.0, rng.uniform(-300.0, 300.0), 900.0]
    if _clearance(obs, np.array(p0)) < BUF + 2.5 * LIM.v_min_mps / LIM.omega_max_rad_s:
        return                                      # no room to turn at the start
    goal = [rng.uniform(2000.0, 3500.0), rng.uniform(-1500.0, 1500.0),
            rng.uniform(300.0, 2500.0) if climbing else 900.0]
    ps, _ = _fly(obs, p0, rng.uniform(-0.5, 0.5), goal, 500)
    assert min(_clearance(obs, q) for q in ps) >= BUF


def test_a_climb_that_clears_a_sphere_is_left_alone() -> None:
    """uav1 of a 6.3 team (N = 3, generated starts 1) climbing at 29° over the static
    sphere, 134 m from it (buffer 100 m): flown straight on, the command keeps 108 m, so
    it is viable and sent unchanged. (The level escapes of the first version ran into the
    cap and refused it, 76 times over 11 s, and the team later broke d_inf.)"""
    sphere = ObstacleState(id="sphere", shape="sphere", reference_m=[2500.0, 1000.0, 600.0],
                           velocity_mps=[0, 0, 0], radius_m=1000.0)
    p = np.array([3242.3, 1163.7, 1441.7])
    v_prev = np.array([-29.79, 3.547, 16.438])
    cmd = np.array([-29.97, 1.311, 16.498])
    ahead = p + np.arange(0.0, 60.0, 0.1)[:, None] * cmd
    assert float(signed_distance_m(sphere, sphere.reference_m, ahead).min()) >= 100.0 + MARGIN_M
    out, changed = guard_commands(p[None], v_prev[None], cmd[None], 1.0 / 7.0, (sphere,),
                                  LIM, 100.0)
    assert not changed[0]
    np.testing.assert_array_equal(out[0], cmd)


def test_the_planner_applies_it_only_when_asked() -> None:
    obs = (_cyl("wall", 600.0, 0.0, r=400.0),)
    snap = TeamSnapshot(t_s=0.0, positions_m=np.array([[0.0, 0.0, 800.0]]),
                        velocities_mps=np.array([[50.0, 0.0, 0.0]]),
                        target_position_m=np.array([5000.0, 0.0, 0.0]),
                        target_velocity_mps=np.zeros(3), obstacles=obs)
    off = Planner(PlannerParams(n_uavs=1, buffer_m=BUF)).step(snap, DT)
    on = Planner(PlannerParams(n_uavs=1, buffer_m=BUF, escape_guard=True)).step(snap, DT)
    assert "escape_guard" not in off.info
    assert on.info["escape_guard"].shape == (1,)
    if on.info["escape_guard"][0]:
        assert not np.array_equal(on.velocity_mps, off.velocity_mps)
    else:
        assert np.array_equal(on.velocity_mps, off.velocity_mps)


def test_a_moving_threat_counts_where_it_is_now_with_guard_movers() -> None:
    """A UAV flying blind straight at a slow moving cylinder (5 m/s, across its path): on
    its own the guard leaves moving threats to the IIFDS flow, and the UAV flies into the
    threat's buffer; with frozen_movers (`avoidance.guard_movers`, the scenario default)
    the threat as it stands each step counts for the escapes, and the UAV stays out of
    its buffer while the threat crosses."""
    def fly(frozen: bool) -> float:
        p = np.array([0.0, 0.0, 1000.0])
        v = np.array([50.0, 0.0, 0.0])
        least = math.inf
        for k in range(int(60.0 / DT)):
            t = k * DT
            threat = _cyl("threat", 1500.0, -200.0 + 5.0 * t, v=(0.0, 5.0, 0.0))
            least = min(least, _clearance([threat], p))
            want = np.array([[50.0, 0.0, 0.0]])
            c = limit_velocity(v[None], want, DT, LIM, p[None, 2])
            c = guard_commands(p[None], v[None], c, DT, [threat], LIM, BUF,
                               frozen_movers=frozen)[0]
            v = c[0]
            p = p + v * DT
        return least

    assert fly(frozen=False) < 0.0                  # straight through the threat
    assert fly(frozen=True) >= BUF - 5.0 * DT       # the buffer, less one step's approach
