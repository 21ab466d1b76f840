"""The escape guard's vehicle model for live runs (companion/planner/escape_lagged.py):
it flies a tick as the bundled emulator does, its slowing is the emulator's, and with it
the guard keeps the buffer of a static field for a vehicle that lags (the emulator's own
dynamics in the loop), where the instant escapes of the headless model do not."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.geometry import signed_distance_m
from companion.planner.escape_lagged import (
    SentLog,
    VehicleResponse,
    _law,
    _law_numpy,
    fly_tick,
    in_flight_segments,
    live_latency_s,
    slowing_speed,
)
from companion.planner.limits import FlightLimits
from companion.planner.obstacles import ObstacleState
from sim_vehicle.dynamics import Command, DynamicsParams, VehicleState, step

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # --import-mode=importlib
from guarded_flight import clearance_m, cylinder, dense_field, fly_guarded  # noqa: E402

LIM = FlightLimits()
EMU = DynamicsParams()
RESP = VehicleResponse()
LATE = VehicleResponse(latency_s=0.25)   # the model for a vehicle 0.2–0.24 s late
BUF = 60.0
DT = 1.0          # the planning step ΔT the runtime limits eq. (3) over


@settings(max_examples=60, deadline=None)
@given(v=st.floats(30.0, 70.0), psi=st.floats(-math.pi, math.pi), gam=st.floats(-0.5, 0.5),
       dpsi=st.floats(-0.6, 0.6), spd=st.floats(0.0, 90.0), vz=st.floats(-40.0, 40.0))
def test_a_tick_is_flown_as_the_emulator_flies_it(v, psi, gam, dpsi, spd, vz) -> None:
    """Same law, same Euler steps, same ENU frame: positions to 1e-6 m."""
    s = VehicleState(100.0, -50.0, 900.0, v_mps=v, psi_rad=psi, gamma_rad=gam,
                     vz_mps=v * math.tan(gam), on_ground=False)
    cmd = np.array([spd * math.cos(psi + dpsi), spd * math.sin(psi + dpsi), vz])
    for _ in range(round(RESP.tick_s / RESP.substep_s)):
        s = step(s, Command(*cmd), RESP.substep_s, EMU)
    pos, sp, hd, gm = fly_tick(np.array([100.0, -50.0, 900.0]), np.array(
        [v * math.cos(psi), v * math.sin(psi), v * math.tan(gam)]), cmd[None], LIM,
        VehicleResponse(latency_s=0.0))
    np.testing.assert_allclose(pos[0], s.position_enu_m, atol=1e-6)
    assert sp[0] == pytest.approx(s.v_mps, abs=1e-9)
    assert math.remainder(hd[0] - s.psi_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert gm[0] == pytest.approx(s.gamma_rad, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 40),
       duration=st.floats(0.005, 0.5), tau_gamma=st.floats(0.005, 2.0))
def test_the_compiled_law_is_the_numpy_law(seed, n, duration, tau_gamma) -> None:
    """`_law` (the kernel, what runs) against `_law_numpy` on the same states: any
    speed (below v_min too), heading, flight-path angle and command, zero horizontal
    commands included, one to many Euler steps; to 1e-9."""
    rng = np.random.default_rng(seed)
    resp = VehicleResponse(tau_gamma_s=tau_gamma)
    pos = rng.normal(0.0, 1e3, (n, 3))
    spd = rng.uniform(0.0, 90.0, n)
    psi = rng.uniform(-math.pi, math.pi, n)
    gam = rng.uniform(-0.6, 0.6, n)
    cmd = rng.normal(0.0, 40.0, (n, 3))
    cmd[rng.random(n) < 0.2, :2] = 0.0                  # heading kept: no horizontal command
    a = [x.copy() for x in (pos, spd, psi, gam)]
    b = [x.copy() for x in (pos, spd, psi, gam)]
    _law(*a, cmd, duration, LIM, resp)
    _law_numpy(*b, cmd, duration, LIM, resp)
    for got, want in zip(a, b, strict=True):
        np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(v=st.floats(30.0, 70.0), psi=st.floats(-math.pi, math.pi),
       sent=st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(20.0, 80.0),
                               st.floats(-30.0, 30.0)), min_size=3, max_size=3),
       dpsi=st.floats(-0.6, 0.6))
def test_the_commands_in_flight_are_flown_as_the_emulator_flies_them(v, psi, sent, dpsi
                                                                     ) -> None:
    """Three commands sent a tick apart, the newest a tick ago, taking effect 0.24 s
    after they were sent: the model flies the latency window with them, then the new
    command's tick, to 1e-6 m of the emulator flying its queue."""
    cmds = [np.array([sp * math.cos(psi + d), sp * math.sin(psi + d), vz])
            for d, sp, vz in sent]
    resp = VehicleResponse(latency_s=0.24)
    s = VehicleState(0.0, 0.0, 1000.0, v_mps=v, psi_rad=psi, on_ground=False)
    # effect windows from now: [0, 0.04] the oldest, [0.04, 0.14], [0.14, 0.24]
    for cmd, n in zip(cmds, (2, 5, 5), strict=True):
        for _ in range(n):
            s = step(s, Command(*cmd), 0.02, EMU)
    new = np.array([50.0 * math.cos(psi + dpsi), 50.0 * math.sin(psi + dpsi), 5.0])
    for _ in range(5):
        s = step(s, Command(*new), 0.02, EMU)
    rows = np.array([[0.3, *cmds[0]], [0.2, *cmds[1]], [0.1, *cmds[2]]])
    pos, sp, hd, gm = fly_tick(np.array([0.0, 0.0, 1000.0]),
                               np.array([v * math.cos(psi), v * math.sin(psi), 0.0]),
                               new[None], LIM, resp, rows)
    np.testing.assert_allclose(pos[0], s.position_enu_m, atol=1e-6)
    assert sp[0] == pytest.approx(s.v_mps, abs=1e-9)
    assert math.remainder(hd[0] - s.psi_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_the_latency_window_is_covered_once_by_the_commands_in_flight() -> None:
    a, b = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    segs = in_flight_segments(np.array([[0.4, *a], [0.1, *b]]), 0.25)
    assert [d for d, _ in segs] == pytest.approx([0.15, 0.1])
    np.testing.assert_array_equal(segs[0][1], a)
    # nothing old enough to be in effect yet: the vehicle flies on as it is until then
    segs = in_flight_segments(np.array([[0.1, *b]]), 0.25)
    assert segs[0][0] == pytest.approx(0.15) and segs[0][1] is None
    assert [d for d, _ in in_flight_segments(None, 0.25)] == [0.25]
    assert in_flight_segments(np.array([[0.1, *b]]), 0.0) == []
    with pytest.raises(ValueError, match="newest last"):
        in_flight_segments(np.array([[0.1, *a], [0.3, *b]]), 0.25)
    with pytest.raises(ValueError, match="finite"):
        in_flight_segments(np.array([[0.1, np.nan, 0.0, 0.0]]), 0.25)


def test_the_live_latency_adds_the_companions_own_delay_in_mission_time() -> None:
    assert live_latency_s(0.04, [], 4.0) == 0.04          # nothing timed yet
    # p90 of 1…10 ms is 9.1 ms wall, 36.4 ms of mission time at 4×
    got = live_latency_s(0.04, [float(k) for k in range(1, 11)], 4.0)
    assert got == pytest.approx(0.04 + 0.0364)


def test_the_sent_log_gives_the_recent_commands_and_the_one_before() -> None:
    log = SentLog(keep=4)
    assert log.rows("uav1", 1.0, 0.35) is None
    for k in range(6):
        log.note("uav1", 0.1 * k, [float(k), 0.0, 0.0])
    rows = log.rows("uav1", 0.55, 0.35)       # sent at 0.2 … 0.5, and 0.1 before them
    np.testing.assert_allclose(rows[:, 0], [0.35, 0.25, 0.15, 0.05])
    np.testing.assert_allclose(rows[:, 1], [2.0, 3.0, 4.0, 5.0])      # kept: the last 4
    assert log.rows("uav2", 0.55, 0.35) is None
    with pytest.raises(ValueError, match="before the last"):
        log.note("uav1", 0.2, [0.0, 0.0, 0.0])


@pytest.mark.parametrize("v0", [30.0, 33.0, 50.0, 70.0])
def test_the_slowing_is_the_emulators(v0: float) -> None:
    """Commanded v_min, the emulator (Euler at 50 Hz) and the closed form agree to
    0.1 m/s over 15 s, and the emulator is never the faster by more than that."""
    s = VehicleState(0.0, 0.0, 900.0, v_mps=v0, on_ground=False)
    t, got = [], []
    for k in range(1, 751):
        s = step(s, Command(LIM.v_min_mps, 0.0, 0.0), 0.02, EMU)
        t.append(0.02 * k)
        got.append(s.v_mps)
    want = slowing_speed(v0, np.array(t), LIM.v_min_mps, RESP)
    assert np.max(np.abs(np.array(got) - want)) < 0.1


def test_bad_responses_and_too_short_a_step_are_refused() -> None:
    with pytest.raises(ValueError, match="tau_psi_s"):
        VehicleResponse(tau_psi_s=0.0)
    with pytest.raises(ValueError, match="tick_s"):
        VehicleResponse(tick_s=float("nan"))
    with pytest.raises(ValueError, match="latency_s"):
        VehicleResponse(latency_s=-0.1)
    VehicleResponse(latency_s=0.0)
    with pytest.raises(ValueError, match="ΔT"):
        VehicleResponse(tick_s=0.5, tau_psi_s=0.5).turn_rate_rad_s(LIM.omega_max_rad_s, 0.5)
    assert RESP.turn_rate_rad_s(LIM.omega_max_rad_s, DT) == LIM.omega_max_rad_s


def _fly(obstacles, p0, psi0, goal, secs: float, response, speed: float = 70.0,
         latency_s: float = 0.0, in_flight: bool = False) -> float:
    return fly_guarded(obstacles, p0, psi0, goal, secs, response, speed, latency_s,
                       in_flight)


def _field(seed: int):
    rng = np.random.default_rng(seed)
    obs = [cylinder(f"c{k}", rng.uniform(600, 2500), rng.uniform(-1000, 1000),
                    rng.uniform(100, 400)) for k in range(int(rng.integers(1, 6)))]
    p0 = [0.0, rng.uniform(-300, 300), 900.0]
    goal = [rng.uniform(2000, 3500), rng.uniform(-1500, 1500), 900.0]
    return obs, p0, rng.uniform(-0.5, 0.5), goal


# fields whose start leaves room to turn at 70 m/s (clearance ≥ buffer + 2.5 v/ω + 300 m);
# found by drawing seeds 0–40 once, before any outcome was looked at
ROOMY = [s for s in range(41)
         if clearance_m(_field(s)[0], _field(s)[1]) >= BUF + 2.5 * 70.0 / LIM.omega_max_rad_s + 300]


@pytest.mark.slow
def test_with_the_vehicles_lag_modelled_a_lagging_vehicle_keeps_the_buffer() -> None:
    """Random static fields, the emulator in the loop: the lagged guard keeps every
    sample ≥ the buffer; the instant model (the headless one) breaches it on some field,
    which is why the live runtime gives the guard the vehicles' response."""
    assert len(ROOMY) >= 12
    lagged = {s: _fly(*_field(s), 60.0, RESP) for s in ROOMY[:12]}
    assert min(lagged.values()) >= BUF, lagged
    instant = {s: _fly(*_field(s), 60.0, None) for s in ROOMY[:12]}
    assert min(instant.values()) < BUF, instant


@pytest.mark.slow
def test_a_late_command_is_modelled_too() -> None:
    """Commands taking effect 0.2 s after the state they answer (the model allows
    0.25 s): the buffer holds; with the latency left out of the model it does not."""
    late = {s: _fly(*_field(s), 60.0, LATE, latency_s=0.2) for s in ROOMY[:6]}
    assert min(late.values()) >= BUF, late
    prompt = VehicleResponse(latency_s=0.0)    # the same vehicle, the latency not modelled
    unmodelled = {s: _fly(*_field(s), 60.0, prompt, latency_s=0.2) for s in ROOMY[:6]}
    assert min(unmodelled.values()) < BUF, unmodelled


@pytest.mark.slow
def test_told_the_commands_in_flight_the_guard_keeps_the_buffer_of_a_dense_field() -> None:
    """Dense fields (gaps narrower than the turn circle), commands in effect 0.24 s after
    the state they answer: told the commands in flight (as the runtime tells it), the
    guard keeps the buffer; modelling the latency as "flying on as it is" it does not."""
    told = {s: _fly(*dense_field(s), 60.0, LATE, latency_s=0.24, in_flight=True)
            for s in range(4)}
    assert min(told.values()) >= BUF, told
    as_is = {s: _fly(*dense_field(s), 60.0, LATE, latency_s=0.24) for s in range(4)}
    assert min(as_is.values()) < BUF, as_is


@pytest.mark.slow
def test_a_crease_is_not_entered_by_a_lagging_vehicle() -> None:
    obs = [cylinder("a", 1200.0, 350.0, 300.0), cylinder("b", 1200.0, -350.0, 300.0)]
    assert _fly(obs, [0.0, 0.0, 900.0], 0.0, [2400.0, 0.0, 900.0], 80.0, RESP) >= BUF


def _mixed_field(rng: np.random.Generator) -> list[ObstacleState]:
    """A few cylinders, spheres and boxes within a kilometre of the origin."""
    out = []
    for k in range(int(rng.integers(1, 7))):
        x, y = rng.uniform(-900.0, 900.0, 2)
        kind = ("cylinder", "sphere", "box")[k % 3]
        if kind == "cylinder":
            out.append(cylinder(f"c{k}", x, y, float(rng.uniform(80.0, 300.0))))
        elif kind == "sphere":
            out.append(ObstacleState(id=f"s{k}", shape="sphere",
                                     reference_m=[x, y, float(rng.uniform(500.0, 1300.0))],
                                     velocity_mps=(0.0, 0.0, 0.0),
                                     radius_m=float(rng.uniform(80.0, 300.0))))
        else:
            out.append(ObstacleState(id=f"b{k}", shape="box",
                                     reference_m=[x, y, float(rng.uniform(600.0, 1200.0))],
                                     velocity_mps=(0.0, 0.0, 0.0),
                                     size_m=tuple(rng.uniform(50.0, 250.0, 3))))
    return out


@pytest.mark.parametrize("seed", range(12))
def test_the_compiled_escape_scores_are_the_numpy_ones(seed: int) -> None:
    """kernels_distance.escape_best (pruned, points skipped by the Lipschitz bound) gives
    the scores of the numpy path on the same samples, for every candidate, on the
    shallow pass, the deep pass and the deep pass after a shallow one."""
    from companion.planner import kernels_distance
    from companion.planner.escape_lagged import SHALLOW_STARTS, lagged_scores
    from companion.planner.escape_paths import _min_distances
    rng = np.random.default_rng(seed)
    field = _mixed_field(rng)
    packed = kernels_distance.pack(field)
    assert packed is not None
    p = np.array([*rng.uniform(-300.0, 300.0, 2), rng.uniform(700.0, 1100.0)])
    spd, psi, gam = rng.uniform(30.0, 70.0), rng.uniform(-math.pi, math.pi), rng.uniform(-0.2, 0.2)
    v = spd * np.array([math.cos(psi), math.sin(psi), math.tan(gam)])
    heads = psi + rng.uniform(-0.5, 0.5, 8)
    s = rng.uniform(30.0, 70.0, 8)
    cands = np.stack([s * np.cos(heads), s * np.sin(heads), rng.uniform(-10, 10, 8)], axis=1)
    thr = BUF + 1.0
    for starts, stride in ((SHALLOW_STARTS, 1), (81, 4), (81, 1)):
        want = lagged_scores(p, v, cands, DT, LIM, field, thr, _min_distances, RESP,
                             starts, stride)
        got = lagged_scores(p, v, cands, DT, LIM, field, thr, _min_distances, RESP,
                            starts, stride, packed)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    shallow = lagged_scores(p, v, cands, DT, LIM, field, thr, _min_distances, RESP,
                            SHALLOW_STARTS, 1, packed)
    both = lagged_scores(p, v, cands, DT, LIM, field, thr, _min_distances, RESP, 81, 4,
                         packed, shallow_best=shallow)
    full = lagged_scores(p, v, cands, DT, LIM, field, thr, _min_distances, RESP, 81, 4)
    # the deep pass after a shallow one stops where the shallow one was viable already
    np.testing.assert_allclose(both[shallow < 0], full[shallow < 0], rtol=0, atol=1e-6)
    assert np.all(both[shallow >= 0] == shallow[shallow >= 0])


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_the_compiled_distance_is_geometrys(seed: int) -> None:
    """kernels_distance.static_min_distance_m equals companion.geometry's signed distance
    (the shapes runs are judged on), inside and outside, for spheres, boxes, cylinders."""
    from companion.planner import kernels_distance
    rng = np.random.default_rng(seed)
    field = _mixed_field(rng)
    pts = np.concatenate([rng.uniform(-1200.0, 1200.0, (200, 2)),
                          rng.uniform(0.0, 2500.0, (200, 1))], axis=1)
    pts[:20] = field[0].reference_m            # on its reference point (a surface or centre)
    want = np.min([signed_distance_m(o, o.reference_m, pts) for o in field], axis=0)
    np.testing.assert_allclose(kernels_distance.static_min_distance_m(field, pts), want,
                               rtol=0, atol=1e-9)
