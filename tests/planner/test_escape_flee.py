"""Fleeing a moving threat (companion/planner/escape_flee.py, used by the headless escape
guard): a flee is what a fixed wing can fly (the turn at v_min and ω_max, then the run at
v_max, level), and a UAV whose guidance steers it at a threat that is coming for it stays
out of the threat's buffer, where the guard's snapshot of the threat let it be swept over."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.geometry import signed_distance_m
from companion.planner import escape_guard, kernels_distance
from companion.planner.escape_flee import (
    FLEE_HEADINGS,
    FLEE_SAMPLES,
    _flee_steps_numpy,
    _least,
    flee_candidates,
    flee_paths,
    flee_scores,
)
from companion.planner.escape_guard import N_HEADINGS, guard_commands
from companion.planner.escape_lagged import VehicleResponse
from companion.planner.limits import FlightLimits
from companion.planner.obstacles import ObstacleState

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # --import-mode=importlib
from guarded_flight import chasing_threat, cylinder, fly_chased, steered_at  # noqa: E402

LIM = FlightLimits()
BUF = 60.0
DT = 0.125
LAP = DT + 2.0 * math.pi / LIM.omega_max_rad_s


def _cyl(i: str, x: float, y: float, r: float, v: tuple) -> ObstacleState:
    return ObstacleState(id=i, shape="cylinder", reference_m=[x, y, 0.0], velocity_mps=v,
                         radius_m=r, height_m=3000.0)


@pytest.mark.parametrize("psi_deg", [0.0, 77.0, 180.0, -135.0])
def test_a_flee_is_the_turn_at_v_min_then_the_run_at_v_max(psi_deg: float) -> None:
    psi = math.radians(psi_deg)
    p = np.array([100.0, -50.0, 900.0])
    cand = np.array([[40.0 * math.cos(psi), 40.0 * math.sin(psi), 3.0]])
    pts, times = flee_paths(p, cand, DT, LIM.v_min_mps, LIM.v_max_mps,
                            LIM.omega_max_rad_s, LAP)
    assert pts.shape == (1, FLEE_HEADINGS, FLEE_SAMPLES, 3) and times.shape == (FLEE_SAMPLES,)
    assert times[0] == pytest.approx(DT) and times[-1] == pytest.approx(DT + LAP)
    np.testing.assert_allclose(pts[0, :, 0], np.broadcast_to(p + cand[0] * DT, (12, 3)))
    assert np.all(pts[..., 2] == p[2] + cand[0, 2] * DT)               # level after the step
    step = np.linalg.norm(np.diff(pts[0], axis=1), axis=2)             # (H, S - 1)
    ds = times[1] - times[0]
    # every chord is at most v_max·ds and at least the chord of a v_min turn
    assert np.all(step <= LIM.v_max_mps * ds + 1e-9)
    turn_chord = 2.0 * LIM.v_min_mps / LIM.omega_max_rad_s * math.sin(
        0.5 * LIM.omega_max_rad_s * ds)
    assert np.all(step >= turn_chord - 1e-9)
    for h in range(FLEE_HEADINGS):
        end = 2.0 * math.pi * h / FLEE_HEADINGS
        turn_s = abs((end - psi + math.pi) % (2.0 * math.pi) - math.pi) / LIM.omega_max_rad_s
        late = np.flatnonzero(times - DT > turn_s + ds)
        d = np.diff(pts[0, h, late[0]:, :2], axis=0)
        # after the turn: straight at v_max along the end heading
        np.testing.assert_allclose(d, np.broadcast_to(
            LIM.v_max_mps * ds * np.array([math.cos(end), math.sin(end)]), d.shape),
            atol=1e-6)


def test_the_flee_candidates_are_level_at_v_max_within_one_turn() -> None:
    v_prev = np.array([30.0, 10.0, -2.0])
    c = flee_candidates(v_prev, DT, LIM.omega_max_rad_s, LIM.v_max_mps, N_HEADINGS)
    assert c.shape == (N_HEADINGS, 3) and np.all(c[:, 2] == 0.0)
    np.testing.assert_allclose(np.hypot(c[:, 0], c[:, 1]), LIM.v_max_mps)
    turn = np.angle(np.exp(1j * (np.arctan2(c[:, 1], c[:, 0]) - math.atan2(10.0, 30.0))))
    assert np.max(np.abs(turn)) == pytest.approx(LIM.omega_max_rad_s * DT)
    assert np.any(np.abs(turn) < 1e-12)                 # ψ_prev itself, at v_max


def test_a_flee_away_from_a_threat_scores_above_one_into_it() -> None:
    threat = _cyl("t", 0.0, 0.0, 300.0, (10.0, 0.0, 0.0))
    p = np.array([700.0, 0.0, 1000.0])
    away, into = np.array([[50.0, 0.0, 0.0]]), np.array([[-50.0, 0.0, 0.0]])
    s_away = flee_scores(p, away, DT, LIM, [threat], BUF + 1.0, LAP)[0]
    s_into = flee_scores(p, into, DT, LIM, [threat], BUF + 1.0, LAP)[0]
    assert s_away == pytest.approx(400.0 - BUF - 1.0)   # now: the flee only draws away
    assert s_into < s_away


def _chased(psi_deg: float, r_m: float, speed_mps: float, bearing_deg: float,
            flee: bool, monkeypatch) -> float:
    """A UAV whose guidance flies it at a cylinder threat coming for it (blind to it),
    through the eq. (3) filter and the guard (snapshot of the threat, the default);
    the least true-surface clearance over 60 s."""
    monkeypatch.setattr(escape_guard, "FLEE", flee)
    threat_at = chasing_threat(r_m, speed_mps, bearing_deg)
    p = np.array([0.0, 0.0, 1000.0])
    psi = math.radians(psi_deg)
    v = 50.0 * np.array([math.cos(psi), math.sin(psi), 0.0])
    least = math.inf
    for k in range(int(60.0 / DT)):
        threat = threat_at(k * DT)
        least = min(least, float(signed_distance_m(threat, threat.reference_m, p)))
        c = guard_commands(p[None], v[None], steered_at(threat, p, v, DT), DT, [threat],
                           LIM, BUF, frozen_movers=True)[0]
        v = c[0]
        p = p + v * DT
    return least


def test_a_threat_the_snapshot_lets_sweep_over_the_uav_is_fled(monkeypatch) -> None:
    """Guided at a 400 m cylinder coming at 15 m/s: on the threat's snapshot alone the
    guard circles the UAV at v_min in front of it until it is swept deep into the buffer;
    fleeing (the turn, then v_max away) keeps the buffer."""
    assert _chased(0.0, 400.0, 15.0, 20.0, flee=False, monkeypatch=monkeypatch) < BUF - 30.0
    assert _chased(0.0, 400.0, 15.0, 20.0, flee=True, monkeypatch=monkeypatch) >= BUF - 1.0


@settings(max_examples=12, deadline=None)
@given(psi_deg=st.floats(-180.0, 180.0), r_m=st.floats(150.0, 450.0),
       speed_mps=st.floats(3.0, 25.0), bearing_deg=st.floats(-180.0, 180.0))
def test_a_uav_guided_at_a_threat_coming_for_it_keeps_its_buffer(
        psi_deg: float, r_m: float, speed_mps: float, bearing_deg: float) -> None:
    """Any heading, threat size, speed (below v_max) and direction."""
    with pytest.MonkeyPatch.context() as mp:
        assert _chased(psi_deg, r_m, speed_mps, bearing_deg, True, mp) >= BUF - 1.0


def _chased_among(seed: int) -> tuple[float, float]:
    """`_chased` (the flees on) with four static cylinders (radius 100–250 m) drawn 400–1500
    m round the start, so the flees must also miss them; heading, threat and statics from
    `default_rng(seed)`. The least clearance (threat, statics) over 60 s."""
    rng = np.random.default_rng(seed)
    psi = rng.uniform(-math.pi, math.pi)
    threat_at = chasing_threat(rng.uniform(150.0, 450.0), rng.uniform(3.0, 25.0),
                               rng.uniform(-180.0, 180.0))
    statics: list[ObstacleState] = []
    while len(statics) < 4:
        a, d, rad = rng.uniform(-math.pi, math.pi), rng.uniform(400.0, 1500.0), \
            rng.uniform(100.0, 250.0)
        x, y = d * math.cos(a), d * math.sin(a)
        if d - rad >= BUF + 200.0 and all(
                math.hypot(x - o.reference_m[0], y - o.reference_m[1])
                > rad + o.radius_m + 150.0 for o in statics):
            statics.append(cylinder(f"s{len(statics)}", x, y, rad))
    p = np.array([0.0, 0.0, 1000.0])
    v = 50.0 * np.array([math.cos(psi), math.sin(psi), 0.0])
    least_threat = least_static = math.inf
    for k in range(int(60.0 / DT)):
        threat = threat_at(k * DT)
        least_threat = min(least_threat, float(signed_distance_m(threat, threat.reference_m, p)))
        least_static = min(least_static, min(float(signed_distance_m(o, o.reference_m, p))
                                             for o in statics))
        v = guard_commands(p[None], v[None], steered_at(threat, p, v, DT), DT,
                           [threat, *statics], LIM, BUF, frozen_movers=True)[0][0]
        p = p + v * DT
    return least_threat, least_static


@pytest.mark.parametrize("seed", [0, 6, 32, 36])
def test_a_uav_guided_at_a_threat_among_static_obstacles_keeps_every_buffer(seed: int
                                                                            ) -> None:
    """Chased among static cylinders, the flees miss both: every buffer is kept, the
    threat's by the flee's step ahead as well (escape_guard.FLEE_STEPS: v_max × DT more;
    seeds 0–39 by hand: least 66.9 m from the threat, 61.0 m from the statics, against
    61.0 / 61.0 m without the step ahead)."""
    least_threat, least_static = _chased_among(seed)
    assert least_static >= BUF
    assert least_threat >= BUF + LIM.v_max_mps * DT - 5.0


def _chased_live(psi_deg: float, r_m: float, speed_mps: float, bearing_deg: float,
                 flee: bool, monkeypatch) -> float:
    """`_chased` with the live guard (tests/guarded_flight.py, `fly_chased`): the bundled
    emulator's fixed wing at 50 Hz, the guard on every 0.1 s tick with the vehicle's
    response (lags, acceleration limit), eq. (3) over the runtime's ΔT = 1 s; the least
    clearance over every sub-step."""
    monkeypatch.setattr(escape_guard, "FLEE", flee)
    return fly_chased(psi_deg, r_m, speed_mps, bearing_deg, VehicleResponse())


@pytest.mark.slow
def test_live_a_threat_the_snapshot_lets_sweep_over_a_lagging_vehicle_is_fled(
        monkeypatch) -> None:
    """The same chase with the emulator's fixed wing and the live (lagged) guard: on the
    snapshot alone the threat sweeps into the buffer; fleeing with the vehicle's lags
    keeps it."""
    assert _chased_live(0.0, 400.0, 15.0, 20.0, False, monkeypatch) < BUF - 30.0
    assert _chased_live(0.0, 400.0, 15.0, 20.0, True, monkeypatch) >= BUF


@pytest.mark.slow
@settings(max_examples=6, deadline=None)
@given(psi_deg=st.floats(-180.0, 180.0), r_m=st.floats(150.0, 450.0),
       speed_mps=st.floats(3.0, 25.0), bearing_deg=st.floats(-180.0, 180.0))
def test_live_a_lagging_vehicle_guided_at_a_threat_coming_for_it_keeps_its_buffer(
        psi_deg: float, r_m: float, speed_mps: float, bearing_deg: float) -> None:
    with pytest.MonkeyPatch.context() as mp:
        assert _chased_live(psi_deg, r_m, speed_mps, bearing_deg, True, mp) >= BUF


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), shape=st.sampled_from(["sphere", "box", "cylinder"]))
def test_the_live_flees_compile_the_moving_threats_as_numpy_measures_them(seed, shape
                                                                         ) -> None:
    """`_least(..., compiled_movers=True)` (the live guard's flees: each threat's points
    shifted by its motion, then the compiled kernel) against the numpy path, on points
    inside, on and outside a moving threat beside a static one; to 1e-9 m."""
    rng = np.random.default_rng(seed)
    threat = ObstacleState(id="t", shape=shape, reference_m=rng.normal(0.0, 300.0, 3),
                           velocity_mps=rng.normal(0.0, 20.0, 3), radius_m=200.0,
                           height_m=800.0, size_m=(300.0, 200.0, 500.0))
    still = ObstacleState(id="s", shape="cylinder", reference_m=np.array([500.0, 0.0, 0.0]),
                          velocity_mps=np.zeros(3), radius_m=150.0, height_m=1000.0)
    pts = rng.normal(0.0, 600.0, (7, 9, 3))
    times = rng.uniform(0.0, 30.0, (7, 9))
    for obs in ([threat], [threat, still]):
        got = _least(obs, pts, times, compiled_movers=True)
        want = _least(obs, pts, times)
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 30))
def test_the_live_flees_steps_compiled_are_the_numpy_steps(seed, k) -> None:
    """`kernels_distance.flee_steps` (what runs) against `_flee_steps_numpy`: any start
    heading and speed (below v_min and above v_max too), turns of 0 to π either way;
    to 1e-9 m."""
    rng = np.random.default_rng(seed)
    shape = (k, FLEE_HEADINGS)
    pts = np.zeros(shape + (27, 3))
    pts[..., 0, :2] = rng.normal(0.0, 1e3, shape + (2,))
    head = rng.uniform(-math.pi, math.pi, shape)
    v = rng.uniform(20.0, 80.0, shape)
    sign = np.where(rng.random(shape) < 0.5, 1.0, -1.0)
    left = rng.uniform(0.0, math.pi, shape)
    left[rng.random(shape) < 0.1] = 0.0
    want = pts.copy()
    args = (head, v, sign, left, 0.3 * 0.5, 0.5, LIM.v_min_mps, LIM.v_max_mps, 5.0, 1.0)
    kernels_distance.kernel("flee_steps")(pts, *args)
    _flee_steps_numpy(want, *args)
    np.testing.assert_allclose(pts, want, rtol=0.0, atol=1e-9)
