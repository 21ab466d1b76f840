"""The live guard's bent escapes (companion/planner/escape_lagged_bent.py): a bent run is
what the bundled emulator flies when its commanded heading is ramped every tick, with the
latency; the command that continues one is a guard candidate whose bent run is the same
run a tick shorter; and a passage the lagged straight escapes refuse is flown on a bent
one."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

import companion.planner.escape_lagged_bent as elb
import companion.planner.escape_paths as ep
from companion.planner import escape_guard, kernels_distance
from companion.planner.escape_guard import guard_commands
from companion.planner.escape_lagged import VehicleResponse, fly_tick, lagged_scores
from companion.planner.escape_paths import _min_distances
from companion.planner.limits import FlightLimits
from sim_vehicle.dynamics import Command, DynamicsParams, VehicleState, step

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # --import-mode=importlib
from guarded_flight import cylinder  # noqa: E402

LIM = FlightLimits()
EMU = DynamicsParams()
BUF = 60.0
DT = 1.0
SUB = 0.02


def _bent_lines(monkeypatch, p, v, cands, resp, fracs):
    """The bent runs `lagged_scores` builds for cands (rows c · B + b), captured from
    its call to `bent_best` (every candidate is made non-viable by a cylinder round
    the UAV, so each gets its bends)."""
    got: dict = {}

    def spy(cs, chunks, arrays, field, thr, fr, limits, rsp):
        got.update(cs=cs, arrays=arrays)
        return np.full(cs.size, -1.0)

    monkeypatch.setattr(elb, "bent_best", spy)
    wall = [cylinder("round", float(p[0]), float(p[1]), 50.0)]
    lagged_scores(p, v, cands, DT, LIM, wall, BUF + 1.0, _min_distances, resp,
                  field=kernels_distance.pack(wall), bends=fracs)
    a = got["arrays"]
    assert np.array_equal(got["cs"], np.arange(cands.shape[0]))
    turned, chord = elb.bent_turns(a["psi_eff"], a["cmd_heads"], fracs, a["n_line"],
                                   a["m_tick"], LIM, resp)
    line, _, _ = elb.bent_paths(a["pos1"], a["psi1"], a["g1"], a["ds"], turned, chord,
                                a["m_tick"], resp, a["lo_z"], a["hi_z"])
    return line


def _flown(p, v, cand, frac, resp, n_ticks):
    """The emulator (50 Hz), each command in effect latency_s after the state it answers
    (before the first, flying on as it is): cand for a tick, then at the k-th tick
    cand's heading + k·frac·ω_max·tick at v_min, level. Positions at the ends of the
    ticks after the candidate's, from when it took effect."""
    s = VehicleState(*p, v_mps=math.hypot(v[0], v[1]), psi_rad=math.atan2(v[1], v[0]),
                     on_ground=False)
    per = round(resp.tick_s / SUB)
    queue = [Command(*v)] * round(resp.latency_s / SUB)
    track = []
    ramp = frac * LIM.omega_max_rad_s * resp.tick_s
    psi_c = math.atan2(cand[1], cand[0])
    for k in range(n_ticks + 2 + math.ceil(resp.latency_s / resp.tick_s)):
        if k == 0:
            cmd = Command(*cand)
        else:
            h = psi_c + k * ramp
            cmd = Command(LIM.v_min_mps * math.cos(h), LIM.v_min_mps * math.sin(h), 0.0)
        queue += [cmd] * per
        for _ in range(per):
            s = step(s, queue.pop(0), SUB, EMU)
            track.append(s.position_enu_m)
    lag = round(resp.latency_s / SUB)
    # sample j of the run: latency + candidate tick + j ticks after now
    return np.array([track[lag + per * (j + 1) - 1] for j in range(n_ticks + 1)])


@pytest.mark.parametrize("latency_s", [0.0, 0.2])
def test_a_bent_run_is_what_the_emulator_flies(monkeypatch, latency_s: float) -> None:
    """Its commanded heading ramped every tick at v_min, the emulator flies the modelled
    bent run to within half a metre over 8 s, for each bend, from a candidate that turns
    it the other way first, whatever the latency."""
    resp = VehicleResponse(latency_s=latency_s)
    p = np.array([100.0, -50.0, 900.0])
    v = np.array([60.0, 10.0, 0.0])
    psi = math.atan2(v[1], v[0])
    cands = np.array([[62.0 * math.cos(psi - 0.4), 62.0 * math.sin(psi - 0.4), 0.0],
                      [40.0 * math.cos(psi + 0.3), 40.0 * math.sin(psi + 0.3), 0.0]])
    fracs = tuple(ep.BENDS)
    line = _bent_lines(monkeypatch, p, v, cands, resp, fracs)
    n = line.shape[1] - 1
    for c in range(cands.shape[0]):
        for b, frac in enumerate(fracs):
            want = _flown(p, v, cands[c], frac, resp, n)
            err = np.linalg.norm(line[c * len(fracs) + b] - want, axis=1)
            assert err.max() < 0.5, (c, frac, err.max())


def test_the_command_that_continues_a_bent_run_is_a_candidate_and_its_run_a_tick_shorter(
        monkeypatch) -> None:
    """The guard offers the last command sent plus one step of each ramp (at v_min,
    level); flown a tick, that candidate's bent run is the sent command's, a tick on."""
    resp = VehicleResponse(latency_s=0.0)
    p = np.array([0.0, 0.0, 900.0])
    v = np.array([55.0, 20.0, 0.0])
    sent = np.array([40.0, 35.0, 0.0])
    fracs = tuple(ep.BENDS)
    nxt = elb.bent_candidates(sent, fracs, LIM, resp)
    psi_s = math.atan2(sent[1], sent[0])
    for b, frac in enumerate(fracs):
        h = psi_s + frac * LIM.omega_max_rad_s * resp.tick_s
        np.testing.assert_allclose(nxt[b], LIM.v_min_mps * np.array([math.cos(h), math.sin(h),
                                                                     0.0]), atol=1e-12)
    monkeypatch.setattr(escape_guard, "LIVE_BENDS", True)
    line = _bent_lines(monkeypatch, p, v, sent[None], resp, fracs)
    pos1, spd, psi, gam = fly_tick(p, v, sent[None], LIM, resp)
    v1 = spd[0] * np.array([math.cos(psi[0]), math.sin(psi[0]), math.tan(gam[0])])
    for b, frac in enumerate(fracs):
        line2 = _bent_lines(monkeypatch, pos1[0], v1, nxt[b][None], resp, (frac,))
        err = np.linalg.norm(line2[0, :-1] - line[b, 1:], axis=1)
        assert err.max() < 0.5, (frac, err.max())


def test_a_passage_the_lagged_straight_escapes_refuse_is_flown_on_a_bent_one(
        monkeypatch) -> None:
    """The three cylinders of the headless case (test_escape_guard.py) round a UAV
    flying east at 50 m/s, with the vehicle's lags: every lagged straight escape comes
    within the buffer, a bent one keeps it, so the live guard sends the command as it
    is with `LIVE_BENDS`; by default (off) it turns the UAV away (generated world 164
    live: held circling in front of a gap the flow crosses)."""
    obs = [cylinder("a", 9.0, 306.0, 183.0), cylinder("b", 309.0, -383.0, 344.0),
           cylinder("c", 560.0, 123.0, 155.0)]
    p = np.array([0.0, 0.0, 900.0])
    v = np.array([[50.0, 0.0, 0.0]])
    resp = VehicleResponse()
    field = kernels_distance.pack(obs)
    thr = BUF + 1.0
    assert lagged_scores(p, v[0], v, DT, LIM, obs, thr, _min_distances, resp, field=field,
                         bends=tuple(ep.BENDS))[0] >= 0.0
    assert lagged_scores(p, v[0], v, DT, LIM, obs, thr, _min_distances, resp,
                         field=field)[0] < 0.0
    assert guard_commands(p[None], v, v.copy(), DT, obs, LIM, BUF, response=resp)[1][0]
    monkeypatch.setattr(escape_guard, "LIVE_BENDS", True)
    out, changed = guard_commands(p[None], v, v.copy(), DT, obs, LIM, BUF, response=resp)
    assert not changed[0] and np.array_equal(out, v)


@pytest.mark.slow
def test_with_the_bent_escapes_a_late_command_keeps_the_buffer(monkeypatch) -> None:
    """The late-command flights of test_escape_lagged.py (commands in effect 0.2 s after
    the state they answer, modelled 0.25 s, the commands in flight told) with the bent
    escapes on: every buffer is kept. Field 2 went 34 m inside while a candidate with no
    viable escape was scored on turning at once alone: a bent escape's continuation that
    fell 0.15 m short lost to a turn 125 m deep."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from guarded_flight import fly_guarded
    from test_escape_lagged import ROOMY, _field
    monkeypatch.setattr(escape_guard, "LIVE_BENDS", True)
    late = VehicleResponse(latency_s=0.25)
    got = {s: fly_guarded(*_field(s), 60.0, late, 70.0, 0.2, True) for s in ROOMY[:6]}
    assert min(got.values()) >= BUF, got


def test_bent_headings_sampled_finer_than_a_step_agree_at_the_ticks() -> None:
    """With samples that do not hold whole Euler steps (sample_s = tick / 3, five steps
    a tick), the headings reached at each tick are those of one sample a tick, and the
    chord directions stay unit (to 1e-4: a mean of unit steps) and within the turn."""
    fracs = (0.25, -0.5)
    cmd = np.array([0.3, -0.2])
    coarse, _ = elb.bent_turns(0.1, cmd, fracs, 20, 1, LIM, VehicleResponse())
    fine, chord = elb.bent_turns(0.1, cmd, fracs, 60, 3, LIM,
                                 VehicleResponse(sample_s=0.1 / 3))
    np.testing.assert_allclose(fine[..., ::3], coarse, atol=1e-12)
    np.testing.assert_allclose(np.abs(chord), 1.0, atol=1e-4)
    ang = np.angle(chord)
    assert np.all((ang >= np.minimum(fine[..., :-1], fine[..., 1:]) - 1e-9)
                  & (ang <= np.maximum(fine[..., :-1], fine[..., 1:]) + 1e-9))
