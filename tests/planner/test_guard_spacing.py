"""The escape guard and the team's spacing (companion/planner/escape_guard.py, spacing_m;
`avoidance.guard_spacing`): a guarded UAV prefers the escapes that keep d_safe from its
team-mates, a UAV left alone gives way to a guarded one, and neither ever trades the
obstacles' viability for spacing; a leader gives way to a follower that could not."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import companion.planner.planner as planner_mod
from companion.errors import ScenarioError
from companion.planner.escape_candidates import lagged_pick, mover_margins
from companion.planner.escape_guard import MARGIN_M, guard_commands
from companion.planner.escape_lagged import VehicleResponse, lagged_scores, latency_state
from companion.planner.escape_paths import _min_distances, _scores
from companion.planner.guard_team import (
    D_SAFE_FIRST_M,
    FAR_MARGIN_M,
    spacing_horizon_s,
    spacing_scores,
    team_scores,
)
from companion.planner.limits import FlightLimits, limit_velocity
from companion.planner.obstacles import ObstacleState
from companion.planner.params import PlannerParams
from companion.planner.planner import Planner, TeamSnapshot
from companion.scenario import scenario_from_dict

LIM = FlightLimits()
BUF = 60.0
DT = 0.125
D_SAFE = 100.0
H = spacing_horizon_s(DT, LIM.omega_max_rad_s)
WALL = ObstacleState(id="wall", shape="cylinder", reference_m=[0.0, 0.0, 0.0],
                     velocity_mps=(0.0, 0.0, 0.0), radius_m=300.0, height_m=2000.0)


def _viable(p: np.ndarray, c: np.ndarray, obstacles) -> bool:
    return bool(_scores(p, c[None], DT, LIM.v_min_mps, LIM.omega_max_rad_s, obstacles,
                        BUF + MARGIN_M, (LIM.h_min_m, LIM.h_max_m))[0] >= 0.0)


def _heading(deg: float, speed: float) -> np.ndarray:
    return speed * np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg)), 0.0])


@settings(max_examples=200, deadline=None)
@given(r=st.tuples(*[st.floats(-400.0, 400.0)] * 3), a=st.tuples(*[st.floats(-70.0, 70.0)] * 3),
       b=st.tuples(*[st.floats(-70.0, 70.0)] * 3))
def test_the_spacing_score_is_the_closest_approach_over_the_horizon(r, a, b) -> None:
    """Both straight at their velocities: the least distance over [0, H] less d_safe
    (against a dense sampling), None when the mate cannot come within d_safe in H."""
    p = np.array([[0.0, 0.0, 900.0], [0.0, 0.0, 900.0] + np.asarray(r)])
    mates = np.array([[0.0, 0.0, 0.0], b])
    got = spacing_scores(0, np.array([a]), p, mates, D_SAFE, H, LIM.v_max_mps)
    t = np.linspace(0.0, H, 4001)
    d = np.linalg.norm((p[0] - p[1])[None] + np.outer(t, np.subtract(a, b)), axis=1)
    if got is None:
        assert np.linalg.norm(r) >= D_SAFE + 2.0 * LIM.v_max_mps * H
        assert d.min() >= D_SAFE
        return
    step = np.linalg.norm(np.subtract(a, b)) * H / 4000
    assert d.min() - step - 1e-6 <= got[0] + D_SAFE <= d.min() + 1e-6


def test_a_guarded_uav_turns_away_from_its_team_mate_not_into_it() -> None:
    """A UAV at a wall it must turn from, a team-mate below-right coming up at it: blind
    to the team the guard turns it right (toward the mate: its nearest viable escape);
    told d_safe it turns left, keeps d_safe over the horizon, and is still viable."""
    p = np.array([[-420.0, 0.0, 900.0], [-420.0, -110.0, 900.0]])
    v = np.array([_heading(0.0, 50.0), _heading(135.0, 40.0)])
    blind, ch_b = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF)
    told, ch_t = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF, spacing_m=D_SAFE)
    assert ch_b[0] and ch_t[0]
    assert blind[0, 1] < 0.0 < told[0, 1]                         # right, then left
    s_blind = spacing_scores(0, blind[:1], p, v, D_SAFE, H, LIM.v_max_mps)[0]
    s_told = spacing_scores(0, told[:1], p, v, D_SAFE, H, LIM.v_max_mps)[0]
    assert s_blind < 0.0 <= s_told
    assert _viable(p[0], blind[0], (WALL,)) and _viable(p[0], told[0], (WALL,))


def test_with_no_team_mate_within_reach_the_guard_is_as_before() -> None:
    p = np.array([[-420.0, 0.0, 900.0], [-420.0, -2000.0, 900.0]])
    v = np.array([_heading(0.0, 50.0), _heading(90.0, 40.0)])
    a = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF)
    b = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF, spacing_m=D_SAFE)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_a_uav_left_alone_gives_way_to_a_guarded_team_mate() -> None:
    """The leader (row 0), far from the wall, flies at the follower the guard holds at
    the wall: blind it flies on into d_safe; told, it gives way (here: slows to v_min;
    not flagged as guarded), keeps d_safe from the follower's escape, and the follower
    is still guarded."""
    p = np.array([[-500.0, -150.0, 900.0], [-420.0, 0.0, 900.0]])
    v = np.array([_heading(45.0, 50.0), _heading(0.0, 50.0)])
    blind, ch_b = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF)
    told, ch_t = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF, spacing_m=D_SAFE)
    assert not ch_b[0] and not ch_t[0] and ch_b[1] and ch_t[1]
    assert np.array_equal(blind[0], v[0])
    rows = [0, 1]
    assert spacing_scores(0, blind[:1], p[rows], blind, D_SAFE, H, LIM.v_max_mps)[0] < 0.0
    assert not np.array_equal(told[0], v[0])
    assert spacing_scores(0, told[:1], p[rows], told, D_SAFE, H, LIM.v_max_mps)[0] >= 0.0
    assert _viable(p[0], told[0], (WALL,))


def test_a_give_way_does_not_slow_a_uav_into_a_moving_threat() -> None:
    """The give-way above with a moving threat 200 m behind the leader, gaining on it at
    v_min (45 m/s against 30) and not at its command (50): the give-way taken without the
    threat would let the threat within the buffer over a lap; with it, the leader still
    keeps clear of the follower's escape only in ways that keep the threat out (6.3 with
    six UAVs lost two runs to a give-way held at v_min while its cylinder closed in)."""
    p = np.array([[-500.0, -150.0, 900.0], [-420.0, 0.0, 900.0]])
    v = np.array([_heading(45.0, 50.0), _heading(0.0, 50.0)])
    back = p[0] - 300.0 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0])
    threat = ObstacleState(id="threat", shape="cylinder", reference_m=[back[0], back[1], 0.0],
                           velocity_mps=_heading(45.0, 45.0), radius_m=100.0, height_m=2000.0)
    lap = DT + 2.0 * math.pi / LIM.omega_max_rad_s
    thr = BUF + MARGIN_M
    before, _ = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF, spacing_m=D_SAFE)
    now, ch = guard_commands(p, v, v.copy(), DT, (WALL, threat), LIM, BUF, spacing_m=D_SAFE)
    margins = mover_margins(p[0], np.stack([v[0], before[0], now[0]]), [threat], lap, thr,
                            LIM.v_max_mps)
    assert margins is not None
    assert margins[0] >= thr > margins[1]        # c keeps it out, the old give-way did not
    assert margins[2] >= thr and not ch[0] and ch[1]
    assert _viable(p[0], now[0], (WALL,))


@pytest.mark.parametrize("lagged", [False, True], ids=["headless", "lagged"])
def test_a_leader_gives_way_to_a_follower_held_at_a_wall(monkeypatch, lagged: bool) -> None:
    """A follower (row 1) at v_min along a wall 70 m off its right (no turn right keeps
    the buffer, a turn left is towards the leader), the leader (row 0, far from the wall)
    coming down at it at v_max: the follower's give-way cannot keep d_safe; without the
    give-way back the leader flies on into d_safe (world 80 with rolling on: 19 m), with it
    the leader gives way and the pair keeps d_safe over the horizon. Neither is flagged
    as guarded, and the follower's command is the same both ways. Headless (ΔT = 1/8 s)
    and with the emulator's lags (ΔT = 1 s)."""
    from companion.planner import escape_guard

    wall = ObstacleState(id="wall", shape="cylinder", reference_m=[0.0, -3070.0, 0.0],
                         velocity_mps=(0.0, 0.0, 0.0), radius_m=3000.0, height_m=2000.0)
    dt, resp = (1.0, VehicleResponse()) if lagged else (DT, None)
    h = spacing_horizon_s(dt, LIM.omega_max_rad_s)
    p = np.array([[250.0, 150.0, 900.0], [0.0, 0.0, 900.0]])
    v = np.array([_heading(-150.0, LIM.v_max_mps), _heading(0.0, LIM.v_min_mps)])
    sent = {}
    for back in (False, True):
        monkeypatch.setattr(escape_guard, "GIVE_WAY_BACK", back)
        sent[back] = guard_commands(p, v, v.copy(), dt, (wall,), LIM, BUF, response=resp,
                                    spacing_m=D_SAFE)
        assert not sent[back][1].any()
    (blind, _), (told, _) = sent[False], sent[True]
    assert np.array_equal(blind[1], told[1])
    assert spacing_scores(0, blind[:1], p, blind, D_SAFE, h, LIM.v_max_mps)[0] < 0.0
    assert spacing_scores(0, told[:1], p, told, D_SAFE, h, LIM.v_max_mps)[0] >= 0.0
    for k in (0, 1):
        if lagged:
            assert lagged_scores(p[k], v[k], told[k:k + 1], dt, LIM, [wall], BUF + MARGIN_M,
                                 _min_distances, resp,
                                 start=latency_state(p[k], v[k], LIM, resp, None))[0] >= 0.0
        else:
            assert _viable(p[k], told[k], (wall,))


@settings(max_examples=200, deadline=None)
@given(r=st.tuples(st.floats(-2500.0, 2500.0), st.floats(-2500.0, 2500.0),
                   st.floats(-300.0, 300.0)),
       a=st.tuples(*[st.floats(-70.0, 70.0)] * 3), b=st.tuples(*[st.floats(-70.0, 70.0)] * 3))
def test_the_team_score_adds_d_inf_at_the_horizons_end(r, a, b) -> None:
    """team_scores = min(spacing_scores, d_inf − FAR_MARGIN_M − the distance at the
    horizon's end), a d_safe breach ranked below every d_safe keeper; the d_safe score
    alone when the mate cannot reach d_inf − FAR_MARGIN_M in the horizon; None when
    neither can bind."""
    d_inf = 2000.0
    far = d_inf - FAR_MARGIN_M
    p = np.array([[0.0, 0.0, 900.0], [0.0, 0.0, 900.0] + np.asarray(r)])
    mates = np.array([[0.0, 0.0, 0.0], b])
    got = team_scores(0, np.array([a]), p, mates, D_SAFE, d_inf, H, LIM.v_max_mps)
    near = spacing_scores(0, np.array([a]), p, mates, D_SAFE, H, LIM.v_max_mps)
    end = np.linalg.norm((p[0] - p[1]) + H * np.subtract(a, b))
    if np.linalg.norm(r) + 2.0 * LIM.v_max_mps * H < far:
        assert got is near or np.array_equal(got, near)
        assert end <= far
        return
    want = (far - end if near is None else near[0] - D_SAFE_FIRST_M if near[0] < 0.0
            else min(near[0], far - end))
    assert got is not None and math.isclose(got[0], want, abs_tol=1e-9)
    if near is not None and near[0] < 0.0:
        assert got[0] < -d_inf - 1e5          # below any candidate that keeps d_safe


def test_a_uav_drifting_past_d_inf_from_its_leader_turns_back() -> None:
    """A follower 1990 m from its leader, guarded leader at the wall: blind to d_inf the
    follower flies on away (2000 m passed within the horizon); told d_inf it turns
    toward the leader, the distance at the horizon's end within d_inf (or nearer than
    flying on), and still keeps an escape from the wall."""
    p = np.array([[-420.0, 0.0, 900.0], [-420.0, -1990.0, 900.0]])
    v = np.array([_heading(0.0, 50.0), _heading(-90.0, 50.0)])
    blind, _ = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF, spacing_m=D_SAFE)
    told, ch = guard_commands(p, v, v.copy(), DT, (WALL,), LIM, BUF, spacing_m=D_SAFE,
                              far_m=2000.0)
    assert ch[0] and not ch[1]
    assert np.array_equal(blind[1], v[1])
    ends = [np.linalg.norm(p[1] + H * c[1] - (p[0] + H * c[0])) for c in (blind, told)]
    assert ends[0] > 2000.0 and ends[1] < ends[0]
    assert _viable(p[1], told[1], (WALL,))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_spacing_never_costs_the_obstacles_viability(seed: int) -> None:
    """Random fields, a UAV and a team-mate within reach: told d_safe, the first UAV's
    command is viable whenever the blind guard's is, and keeps at least its spacing;
    a UAV it left viable and turned only to give way stays viable."""
    rng = np.random.default_rng(seed)
    obs = [ObstacleState(id=f"c{k}", shape="cylinder",
                         reference_m=[*rng.uniform(-900.0, 900.0, 2), 0.0],
                         velocity_mps=(0.0, 0.0, 0.0), radius_m=rng.uniform(80.0, 400.0),
                         height_m=2000.0) for k in range(int(rng.integers(1, 5)))]
    p0 = np.array([*rng.uniform(-900.0, 900.0, 2), 900.0])
    p = np.array([p0, p0 + [*rng.uniform(-250.0, 250.0, 2), rng.uniform(-30.0, 30.0)]])
    psi = rng.uniform(-math.pi, math.pi, 2)
    v = rng.uniform(LIM.v_min_mps, LIM.v_max_mps, (2, 1)) * np.stack(
        [np.cos(psi), np.sin(psi), np.zeros(2)], axis=1)
    c = limit_velocity(v, rng.normal(0.0, 50.0, (2, 3)), DT, LIM, p[:, 2])
    blind, ch_b = guard_commands(p, v, c, DT, obs, LIM, BUF)
    told, ch_t = guard_commands(p, v, c, DT, obs, LIM, BUF, spacing_m=D_SAFE)
    if _viable(p[0], blind[0], obs):
        assert _viable(p[0], told[0], obs)
    if ch_b[0]:
        assert ch_t[0]
        s_b = spacing_scores(0, blind[:1], p, np.concatenate([blind[:1], c[1:]]), D_SAFE, H,
                             LIM.v_max_mps)
        s_t = spacing_scores(0, told[:1], p, np.concatenate([told[:1], c[1:]]), D_SAFE, H,
                             LIM.v_max_mps)
        if s_b is not None:
            assert s_t[0] >= s_b[0] - 1e-9
    for i in range(2):
        if not ch_t[i] and not np.array_equal(told[i], c[i]):        # it gave way
            assert _viable(p[i], c[i], obs) and _viable(p[i], told[i], obs)


def test_the_lagged_choice_keeps_a_spacing_breaking_escape_in_reserve_only() -> None:
    """Order [0..7], the first 3 keep the spacing. A non-keeping candidate viable on the
    shallow pass is a reserve: the deep pass looks at the keeping ones only, and one of
    them viable there wins; none viable there, the reserve is sent."""
    order = np.arange(8)
    seen: list[tuple[tuple[int, ...], bool]] = []

    def scorer(viable_shallow: set, viable_deep: set):
        def scores_of(block, deep):
            seen.append((tuple(int(k) for k in block), deep))
            good = viable_deep if deep else viable_shallow
            return np.array([1.0 if int(k) in good else -1.0 for k in block])
        return scores_of

    score = np.full(8, -np.inf)
    assert lagged_pick(score, order, 3, scorer({6}, {2})) == 2
    assert seen == [((0, 1, 2, 3, 4, 5), False), ((6, 7), False), ((0, 1, 2), True)]
    seen.clear()
    assert lagged_pick(np.full(8, -np.inf), order, 3, scorer({6}, set())) == 6
    seen.clear()
    assert lagged_pick(np.full(8, -np.inf), order, 3, scorer({1, 6}, set())) == 1
    assert seen == [((0, 1, 2, 3, 4, 5), False)]
    seen.clear()                               # no spacing to keep: the first viable
    assert lagged_pick(np.full(8, -np.inf), order, 0, scorer({7}, set())) == 7
    assert lagged_pick(np.full(8, -np.inf), order, 8, scorer(set(), {4})) == 4


def test_the_lagged_guard_prefers_the_spacing_too() -> None:
    """Flown with the emulator's lags (1 s step, 10 Hz ticks): the lagged guard turns the
    UAV right, toward a mate crossing below it, when blind, and left, keeping d_safe
    from the mate's command over the horizon, when told; both viable for the wall."""
    resp = VehicleResponse()
    p = np.array([[-446.0, 0.0, 900.0], [-446.0, -110.0, 900.0]])
    v = np.array([_heading(0.0, 50.0), _heading(90.0, 40.0)])
    blind, ch_b = guard_commands(p, v, v.copy(), 1.0, (WALL,), LIM, BUF, response=resp)
    told, ch_t = guard_commands(p, v, v.copy(), 1.0, (WALL,), LIM, BUF, response=resp,
                                spacing_m=D_SAFE)
    h = spacing_horizon_s(1.0, LIM.omega_max_rad_s)
    s_b = spacing_scores(0, blind[:1], p, v, D_SAFE, h, LIM.v_max_mps)[0]
    s_t = spacing_scores(0, told[:1], p, v, D_SAFE, h, LIM.v_max_mps)[0]
    assert ch_b[0] and ch_t[0]
    assert blind[0, 1] < 0.0 < told[0, 1]
    assert s_b < 0.0 <= s_t
    thr = BUF + MARGIN_M
    for out in (blind, told):
        assert lagged_scores(p[0], v[0], out[:1], 1.0, LIM, [WALL], thr, _min_distances,
                             resp, start=latency_state(p[0], v[0], LIM, resp, None))[0] >= 0.0


def _scenario(**avoidance) -> dict:
    return {"scenario": {"name": "t", "duration_s": 10.0},
            "uav": [{"id": "uav1", "start": [0.0, 0.0, 800.0]},
                    {"id": "uav2", "start": [0.0, -300.0, 800.0]}],
            "target": {"position": [5000.0, 0.0, 0.0]},
            "avoidance": avoidance}


def test_the_scenario_key_reaches_the_guard(monkeypatch) -> None:
    """`avoidance.guard_spacing` (default true) gives the guard the team's d_safe; false
    gives it None; a non-boolean is refused, naming the key; the planner reports the
    UAVs turned only to give way apart from the guarded ones."""
    seen: list = []

    def spy(p, v, c, dt, obstacles, limits, buf, **kw):
        seen.append(kw["spacing_m"])
        out = np.array(c, dtype=float, copy=True)
        out[1] *= 0.9                      # uav2 "gives way"; uav1 "guarded"
        return out, np.array([True, False])

    monkeypatch.setattr(planner_mod, "guard_commands", spy)
    snap = TeamSnapshot(t_s=0.0, positions_m=[[0.0, 0.0, 900.0], [0.0, -300.0, 900.0]],
                        velocities_mps=[[40.0, 0.0, 0.0], [40.0, 0.0, 0.0]],
                        target_position_m=[6000.0, 0.0, 0.0], target_velocity_mps=[0, 0, 0])
    for value, want in ((None, "d_safe"), (True, "d_safe"), (False, None)):
        av = {"escape_guard": True} | ({} if value is None else {"guard_spacing": value})
        pp = PlannerParams.from_scenario(scenario_from_dict(_scenario(**av)))
        step = Planner(pp).step(snap, 0.5, guard_obstacles=(WALL,))
        assert seen[-1] == (pp.d_safe_m if want else None)
        assert step.info["escape_guard"].tolist() == [True, False]
        assert step.info["guard_gave_way"].tolist() == [False, True]
    try:
        scenario_from_dict(_scenario(escape_guard=True, guard_spacing="yes"))
    except ScenarioError as e:
        assert "avoidance.guard_spacing" in str(e)
    else:
        raise AssertionError("a non-boolean guard_spacing was accepted")
