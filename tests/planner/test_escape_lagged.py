"""The escape guard's vehicle model for live runs (companion/planner/escape_lagged.py):
it flies a tick as the bundled emulator does, its slowing is the emulator's, and with it
the guard keeps the buffer of a static field for a vehicle that lags (the emulator's own
dynamics in the loop), where the instant escapes of the headless model do not."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.geometry import signed_distance_m
from companion.planner.escape_guard import guard_commands
from companion.planner.escape_lagged import VehicleResponse, fly_tick, slowing_speed
from companion.planner.limits import FlightLimits, limit_velocity
from companion.planner.obstacles import ObstacleState
from sim_vehicle.dynamics import Command, DynamicsParams, VehicleState, step

LIM = FlightLimits()
EMU = DynamicsParams()
RESP = VehicleResponse()
BUF = 60.0
DT = 1.0          # the planning step ΔT the runtime limits eq. (3) over


def _cyl(i: str, x: float, y: float, r: float) -> ObstacleState:
    return ObstacleState(id=i, shape="cylinder", reference_m=[x, y, 0.0],
                         velocity_mps=(0.0, 0.0, 0.0), radius_m=r, height_m=2000.0)


def _clearance(obstacles, p) -> float:
    return min(float(signed_distance_m(o, o.reference_m, np.asarray(p))) for o in obstacles)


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
         latency_s: float = 0.0) -> float:
    """The emulator's fixed wing, guidance 'straight at the goal at `speed`' (blind to the
    obstacles), eq. (3) over ΔT, the guard, a new command every tick, which takes effect
    latency_s after the state it answers was measured: the least clearance."""
    s = VehicleState(*p0, v_mps=speed, psi_rad=psi0, on_ground=False)
    worst = math.inf
    per_tick = round(RESP.tick_s / RESP.substep_s)
    late = round(latency_s / RESP.substep_s)
    queue = [Command(*s.velocity_enu_mps)] * late      # commands in flight, oldest first
    for _ in range(round(secs / RESP.tick_s)):
        p, v = np.array(s.position_enu_m), np.array(s.velocity_enu_mps)
        want = np.asarray(goal, float) - p
        want = speed * want / max(float(np.linalg.norm(want)), 1e-9)
        c = limit_velocity(v[None], want[None], DT, LIM, p[None, 2])
        c, _ = guard_commands(p[None], v[None], c, DT, obstacles, LIM, BUF, response=response)
        queue += [Command(*c[0])] * per_tick
        for _ in range(per_tick):
            s = step(s, queue.pop(0), RESP.substep_s, EMU)
            worst = min(worst, _clearance(obstacles, s.position_enu_m))
    return worst


def _field(seed: int):
    rng = np.random.default_rng(seed)
    obs = [_cyl(f"c{k}", rng.uniform(600, 2500), rng.uniform(-1000, 1000), rng.uniform(100, 400))
           for k in range(int(rng.integers(1, 6)))]
    p0 = [0.0, rng.uniform(-300, 300), 900.0]
    goal = [rng.uniform(2000, 3500), rng.uniform(-1500, 1500), 900.0]
    return obs, p0, rng.uniform(-0.5, 0.5), goal


# fields whose start leaves room to turn at 70 m/s (clearance ≥ buffer + 2.5 v/ω + 300 m);
# found by drawing seeds 0–40 once, before any outcome was looked at
ROOMY = [s for s in range(41)
         if _clearance(_field(s)[0], _field(s)[1]) >= BUF + 2.5 * 70.0 / LIM.omega_max_rad_s + 300]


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
    late = {s: _fly(*_field(s), 60.0, RESP, latency_s=0.2) for s in ROOMY[:6]}
    assert min(late.values()) >= BUF, late
    prompt = VehicleResponse(latency_s=0.0)    # the same vehicle, the latency not modelled
    unmodelled = {s: _fly(*_field(s), 60.0, prompt, latency_s=0.2) for s in ROOMY[:6]}
    assert min(unmodelled.values()) < BUF, unmodelled


@pytest.mark.slow
def test_a_crease_is_not_entered_by_a_lagging_vehicle() -> None:
    obs = [_cyl("a", 1200.0, 350.0, 300.0), _cyl("b", 1200.0, -350.0, 300.0)]
    assert _fly(obs, [0.0, 0.0, 900.0], 0.0, [2400.0, 0.0, 900.0], 80.0, RESP) >= BUF


def _mixed_field(rng: np.random.Generator) -> list[ObstacleState]:
    """A few cylinders, spheres and boxes within a kilometre of the origin."""
    out = []
    for k in range(int(rng.integers(1, 7))):
        x, y = rng.uniform(-900.0, 900.0, 2)
        kind = ("cylinder", "sphere", "box")[k % 3]
        if kind == "cylinder":
            out.append(_cyl(f"c{k}", x, y, float(rng.uniform(80.0, 300.0))))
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
    from companion.planner.escape_guard import _min_distances
    from companion.planner.escape_lagged import SHALLOW_STARTS, lagged_scores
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
