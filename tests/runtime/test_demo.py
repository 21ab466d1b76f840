"""`companion demo` end to end: sim-vehicle as its own process, real UDP MAVLink, the
planner of `companion sim`, the run folder with flight.tlog; PX4 and ArduPilot."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from livetools import companion, free_udp_block, tail, wait

from companion.runfiles import read_run
from companion.scenario import load_scenario
from companion.sim import simulate

pytestmark = pytest.mark.integration

DURATION_S = 120.0
EARLY_S = 20.0  # the team converging on the target, before any obstacle
# the emulator follows with lags (τ_ψ 0.5 s, τ_v 1 s, |a| ≤ 5 m/s²) where the headless
# simulation's ideal kinematics change speed at once: measured 20–120 m after 20 s
EARLY_RMS_FRACTION_OF_R = 0.5
SPEED = 5.0  # 10× (the demo's default) on a 2-core CI machine shared with pytest


_FLIGHTS: dict[str, tuple[Path, dict]] = {}


@pytest.fixture(scope="module")
def fly(tmp_path_factory: pytest.TempPathFactory):
    """One demo flight per autopilot, shared by the tests of this module."""
    def get(autopilot: str) -> tuple[Path, dict]:
        if autopilot not in _FLIGHTS:
            _FLIGHTS[autopilot] = _fly(tmp_path_factory.mktemp(f"demo-{autopilot}"), autopilot)
        return _FLIGHTS[autopilot]
    return get


#: PX4's flight plans in a worker process, ArduPilot's in the loop: both paths flown
WORKER = {"px4": "on", "ardupilot": "off"}


def _fly(tmp_path: Path, autopilot: str) -> tuple[Path, dict]:
    out = tmp_path / f"demo-{autopilot}"
    base, api = free_udp_block(3), free_udp_block(3)
    proc = companion("demo", "--duration", str(DURATION_S), "--speed-factor", str(SPEED),
                     "--autopilot", autopilot, "--out", str(out), "--quiet", "--no-plots",
                     "--base-port", str(base), "--api-port", str(api), "--gcs-port", "0",
                     "--plan-in-worker", WORKER[autopilot], log=tmp_path / "demo.log")
    rc = wait(proc, DURATION_S / SPEED + 120)
    assert rc == 0, tail(tmp_path / "demo.log") + "\n" + tail(out / "sim-vehicle.log")
    return out, json.loads((out / "metrics.json").read_text())


def _rms_vs_sim(out: Path, t_max_s: float = float("inf")) -> dict[str, float]:
    """RMS position difference between the live run and `companion sim` of the same
    scenario started from the live run's first state (the parked emulators start within
    a few metres of the scenario's starts, `test_demo_starts_from_the_scenarios_starts`;
    this takes out even that)."""
    live = read_run(out)
    sc = live.scenario
    uavs = []
    for u in sc.uavs:
        tr = live.uavs[u.id]
        v = tr.velocity_mps[0]
        uavs.append(dataclasses.replace(u, start_m=tuple(map(float, tr.position_m[0])),
                                        heading_deg=float(np.degrees(np.arctan2(v[1], v[0])))))
    sim = simulate(dataclasses.replace(sc, uavs=tuple(uavs)))
    rms = {}
    for u in sc.uavs:
        s, tr = sim.uavs[u.id], live.uavs[u.id]
        t = s.t_s[(s.t_s >= tr.t_s[0]) & (s.t_s <= min(tr.t_s[-1], t_max_s))]
        live_p = np.stack([np.interp(t, tr.t_s, tr.position_m[:, k]) for k in range(3)], 1)
        sim_p = np.stack([np.interp(t, s.t_s, s.position_m[:, k]) for k in range(3)], 1)
        rms[u.id] = float(np.sqrt(np.mean(np.sum((live_p - sim_p) ** 2, axis=1))))
    return rms


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_demo_keeps_every_constraint(fly, autopilot: str) -> None:
    out, metrics = fly(autopilot)
    sc = load_scenario(out / "scenario.toml")
    for name in ("scenario.toml", "trajectory.csv", "target.csv", "obstacles.csv",
                 "metrics.json", "flight.tlog"):
        assert (out / name).is_file(), name
    for uid, m in metrics["uav"].items():
        assert m["min_clearance_m"] >= sc.avoidance.buffer_m, (uid, m["violations"][:5])
        assert m["feasible"], (uid, m["violations"][:5])
    for pair, (lo, hi) in metrics["spacing_m"].items():
        assert sc.cooperation.d_safe_m <= lo and hi <= sc.cooperation.d_inf_m, pair
    live = metrics["live"]
    # never out of OFFBOARD/GUIDED by the autopilot's hand (e.g. PX4's offboard-loss
    # failsafe after a gap in the setpoint stream): its setpoints would be ignored
    assert not [e for e in live["events"] if e[1].startswith("mode ")], live["events"]
    for u in sc.uavs:  # telemetry at its stream rate for the whole mission
        assert live[u.id]["samples"] >= 0.8 * 10 * DURATION_S, live[u.id]
        assert live[u.id]["bad_frames"] == 0 and live[u.id]["spoofed"] == 0
    if WORKER[autopilot] == "on":   # every plan from the worker, none fell back
        assert live["plan_worker"]["worker_steps"] == live["ticks"] > 0, live["plan_worker"]
        assert live["plan_worker"]["loop_steps"] == 0, live["plan_worker"]
    else:
        assert "plan_worker" not in live
    # the same scenario flown by `companion sim` from the same start: close while the
    # team converges on the target; later, around the obstacles, small differences in
    # timing can send a UAV round the other side (reported, not asserted)
    early = _rms_vs_sim(out, t_max_s=EARLY_S)
    whole = _rms_vs_sim(out)
    print(f"{autopilot}: RMS live vs sim, first {EARLY_S:g} s: "
          + ", ".join(f"{k} {v:.0f} m" for k, v in early.items())
          + f"; whole {DURATION_S:g} s: " + ", ".join(f"{k} {v:.0f} m" for k, v in whole.items()))
    # ArduPlane has no velocity setpoint: it flies speed, course and altitude commands
    # (companion/mavlink/dialects.py), which follow the planner's velocity more loosely
    fraction = EARLY_RMS_FRACTION_OF_R * (2.0 if autopilot == "ardupilot" else 1.0)
    assert max(early.values()) < fraction * sc.tracking.standoff_radius_m, early


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_demo_starts_from_the_scenarios_starts(fly, autopilot: str) -> None:
    """The emulators hang parked at the scenario's starts until the companion takes
    them over (`sim-vehicle --park`): unparked, the loiter before the takeover carried
    them up to 160 m (twice the loiter radius) away, and two UAVs could begin inside
    d_safe of each other (generated world 2 at 4x and 10x)."""
    out, _ = fly(autopilot)
    live = read_run(out)
    for u in live.scenario.uavs:
        tr = live.uavs[u.id]
        off = float(np.linalg.norm(tr.position_m[0] - np.asarray(u.start_m)))
        # the first sample after the takeover: the bring-ups of the team end within a
        # mission second or so of each other, flown at v0 (50 m/s)
        assert off < 60.0, (u.id, off, tr.t_s[0])


def test_flight_tlog_holds_every_setpoint_sent(fly) -> None:
    from pymavlink import mavutil

    out, metrics = fly("px4")
    conn = mavutil.mavlink_connection(str(out / "flight.tlog"))
    sent = {1: 0, 2: 0, 3: 0}
    heard = 0
    for _ in range(2_000_000):  # bounded read of the whole file
        msg = conn.recv_match(blocking=False)
        if msg is None:
            break
        if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.get_srcSystem() == 245:
            sent[msg.target_system] += 1
            assert msg.coordinate_frame == 1 and msg.type_mask == 0x0DC7
        elif msg.get_type() == "GLOBAL_POSITION_INT":
            heard += 1
    live = metrics["live"]
    for i, uid in enumerate(("uav1", "uav2", "uav3"), start=1):
        # bring-up's pre-stream adds a few setpoints the streamer did not count
        assert sent[i] >= live[uid]["setpoints_sent"] > 0, (uid, sent, live[uid])
        assert sent[i] - live[uid]["setpoints_sent"] < 100
    assert heard >= sum(live[u]["samples"] for u in ("uav1", "uav2", "uav3"))


@pytest.mark.parametrize("extra", [(), ("--set", "avoidance.escape_guard=false")],
                         ids=["defaults", "paper"])
def test_first_demo_at_10x_with_an_empty_kernel_cache_keeps_offboard(
        tmp_path: Path, extra: tuple[str, ...]) -> None:
    """A new user's first `companion demo`: the planner's kernels compile first (numba
    cache empty), then the vehicles are taken over at the demo's 10×, where PX4's 1 s
    offboard-loss timeout is 0.1 s of wall time: no gap in the setpoint stream may open
    (a full garbage collection after the compile once did, and the team loitered; the
    escape guard's distance kernels, on by default, once compiled on its first call in
    flight, 580 ms). Also with the paper's planner alone (the guard off)."""
    out = tmp_path / "demo"
    base, api = free_udp_block(3), free_udp_block(3)
    proc = companion("demo", "--duration", "40", "--out", str(out), "--quiet", "--no-plots",
                     "--base-port", str(base), "--api-port", str(api), "--gcs-port", "0",
                     *extra, log=tmp_path / "demo.log",
                     env={"NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")})
    rc = wait(proc, 180)
    assert rc == 0, tail(tmp_path / "demo.log") + "\n" + tail(out / "sim-vehicle.log")
    assert any((tmp_path / "numba-cache").rglob("*.nbi"))  # it did compile, into there
    events = json.loads((out / "metrics.json").read_text())["live"]["events"]
    assert not [e for e in events if e[1].startswith("mode ")], events
    assert "offboard loss" not in (out / "sim-vehicle.log").read_text()
