"""Frames (issue 5): vehicles whose homes are kilometres apart still agree on every
position to < 1 m.

Each emulated vehicle's LOCAL_POSITION_NED is relative to its own home (the ground below
its start), so with starts kilometres apart the vehicles' local frames disagree by
kilometres; the companion must still put every vehicle in the one mission ENU frame
around the scenario origin (here far from the default, at a high latitude).

- the pure check: one geodetic point seen through two homes' LOCAL_POSITION_NED + home
  geodetic (the emulator's own message builders) lands on the same mission ENU point;
- the live check: `companion run` flies three vehicles of an in-process `VehicleSet`
  (this test's event loop); every trajectory.csv row is compared with the emulator's
  internal ENU state at the moment it stamped that GLOBAL_POSITION_INT (matched on
  time_boot_ms, not on arrival times); the vehicles' LOCAL_POSITION_NED in flight.tlog
  are shown to be kilometres apart from the mission frame, and through HOME_POSITION
  they agree with it to < 1 m as well.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from livetools import companion, free_udp_block, stop, tail, wait

from companion.mavlink.frames import Geodetic, geodetic_to_enu
from companion.runfiles import read_run
from sim_vehicle import config as sim_config
from sim_vehicle import fleet as sim_fleet
from sim_vehicle import telemetry
from sim_vehicle.autopilot import Autopilot

ORIGIN = (69.6492, 18.9553, 30.0)  # Tromsø: far from PX4's default home, high latitude
STARTS_ENU_M = ((0.0, 0.0, 1000.0), (6000.0, 0.0, 1300.0), (0.0, 5000.0, 800.0))
HEADINGS_DEG = (45.0, 135.0, -90.0)
SPEED = 5.0
DURATION_S = 50.0  # mission seconds from --start-at (bring-up included)
MIN_FLOWN_S = 15.0
TOL_M = 1.0


def _scenario(path: Path) -> Path:
    uavs = "\n".join(f'[[uav]]\nid = "uav{i + 1}"\nstart = {list(s)}\nheading_deg = {h}\n'
                     for i, (s, h) in enumerate(zip(STARTS_ENU_M, HEADINGS_DEG, strict=True)))
    lat, lon, alt = ORIGIN
    path.write_text(f"""
[scenario]
name = "frames-km-apart"
duration_s = {DURATION_S}
dt_s = 1.0
origin = {{ lat_deg = {lat}, lon_deg = {lon}, alt_m = {alt} }}

[rolling]
enabled = false

{uavs}
[target]
known = true
position = [3000, 2500, 0]
""")
    return path


# ---- the pure check -------------------------------------------------------------------
def _autopilot_at(start_enu_m: tuple[float, float, float], point_enu_m) -> Autopilot:
    """An emulated PX4 vehicle that started (home) at `start_enu_m`, now at `point_enu_m`."""
    cfg = sim_config.VehicleConfig(index=0, airframe="fixed-wing", origin=ORIGIN,
                                   start=sim_config.StartState(start_enu_m, 0.0, True))
    ap = Autopilot(cfg)
    x, y, z = point_enu_m
    ap.state = dataclasses.replace(ap.state, x_m=x, y_m=y, z_m=z)
    return ap


def _local_to_mission_enu(local: dict, home: dict, origin: Geodetic) -> np.ndarray:
    """LOCAL_POSITION_NED (m) + HOME_POSITION (degE7, mm) -> mission ENU (m)."""
    lat, lon, alt = pymap3d.ned2geodetic(local["x"], local["y"], local["z"],
                                         home["latitude"] * 1e-7, home["longitude"] * 1e-7,
                                         home["altitude"] * 1e-3)
    return np.array(geodetic_to_enu(Geodetic(float(lat), float(lon), float(alt)), origin))


def _as_wire(local_ned_m, home: Geodetic) -> tuple[dict, dict]:
    """LOCAL_POSITION_NED (float32 metres) and HOME_POSITION (degE7, mm) as sent."""
    f32 = np.float32
    local = {"x": float(f32(local_ned_m[0])), "y": float(f32(local_ned_m[1])),
             "z": float(f32(local_ned_m[2]))}
    wire_home = {"latitude": round(home.lat_deg * 1e7), "longitude": round(home.lon_deg * 1e7),
                 "altitude": round(home.alt_m * 1e3)}
    return local, wire_home


km = st.floats(-8000.0, 8000.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(km, km, st.floats(0.0, 500.0), km, km, st.floats(0.0, 500.0),
       km, km, st.floats(200.0, 3000.0))
def test_one_point_through_two_homes_is_one_mission_position(ea, na, ua, eb, nb, ub,
                                                            ep, np_, up):
    """MAVLink's LOCAL_NED is a tangent frame at the vehicle's EKF origin (its home). Two
    vehicles with homes up to ~11 km apart see one point in local frames that disagree by
    kilometres; local + home -> mission ENU (the companion's frames) is one point."""
    origin = Geodetic(*ORIGIN)
    point = Geodetic(*pymap3d.enu2geodetic(ep, np_, up, *ORIGIN))
    seen, raw = [], []
    for start in ((ea, na, ua), (eb, nb, ub)):
        home = Geodetic(*map(float, pymap3d.enu2geodetic(*start, *ORIGIN)))
        local_ned = pymap3d.geodetic2ned(*point, *home)  # what the vehicle's EKF reports
        local, wire_home = _as_wire(local_ned, home)
        raw.append(np.array([local["y"], local["x"], -local["z"]]))  # naive: local as ENU
        seen.append(_local_to_mission_enu(local, wire_home, origin))
    assert np.linalg.norm(seen[0] - seen[1]) < TOL_M
    assert np.linalg.norm(seen[0] - np.array([ep, np_, up])) < TOL_M
    # the local frames themselves are the homes' offset apart (within the Earth's curvature
    # over ~11 km at these heights): km, where the homes are km apart
    apart = math.dist((ea, na, ua), (eb, nb, ub))
    assert abs(np.linalg.norm(raw[0] - raw[1]) - apart) < 0.01 * apart + 15.0


# LOCAL_POSITION_NED is the tangent frame at the vehicle's home (MAV_FRAME_LOCAL_NED):
# through its own HOME_POSITION a client lands on the mission position (once a flat
# shift in the origin's plane, off by 10.0 m and 2.6 m here; fixed in sim_vehicle).
@pytest.mark.parametrize("start", [STARTS_ENU_M[1], STARTS_ENU_M[2]])
def test_the_emulators_local_position_through_its_home_is_the_mission_position(start):
    origin = Geodetic(*ORIGIN)
    point = (start[0] + 3000.0, start[1] + 3000.0, start[2] + 500.0)
    ap = _autopilot_at(start, point)
    _, local = telemetry.local_position_ned(ap)
    _, home = telemetry.home_position(ap)
    enu = _local_to_mission_enu(local, home, origin)
    assert np.linalg.norm(enu - np.array(point)) < TOL_M, enu - np.array(point)


def test_the_emulators_global_position_is_the_mission_frame():
    """GLOBAL_POSITION_INT of a vehicle whose home is 6 km away, back through the
    companion's conversion: its ENU state to the 1e-7 deg / mm quantisation."""
    origin = Geodetic(*ORIGIN)
    point = (5800.0, -1200.0, 1450.0)
    ap = _autopilot_at(STARTS_ENU_M[1], point)
    _, g = telemetry.global_position_int(ap)
    enu = geodetic_to_enu(Geodetic(g["lat"] * 1e-7, g["lon"] * 1e-7, g["alt"] * 1e-3), origin)
    assert math.dist(enu, point) < 0.05
    # and the home it reports is the ground below its start, 6 km from the origin
    _, h = telemetry.home_position(ap)
    home = geodetic_to_enu(Geodetic(h["latitude"] * 1e-7, h["longitude"] * 1e-7,
                                    h["altitude"] * 1e-3), origin)
    assert math.dist(home, (*STARTS_ENU_M[1][:2], 0.0)) < 0.05


# ---- the live check -------------------------------------------------------------------
class Truth:
    """The emulator's internal ENU state at each GLOBAL_POSITION_INT / LOCAL_POSITION_NED
    it sends, keyed by (sysid, time_boot_ms), with the wall time it was sent."""

    NAMES = ("global_position_int", "local_position_ned")

    def __init__(self, fleet: sim_fleet.VehicleSet) -> None:
        self.state: dict[int, dict[int, tuple[float, ...]]] = {}
        self.gpi_sent: dict[int, list[tuple[int, float]]] = {}  # (time_boot_ms, unix s)
        for v in fleet.vehicles:
            self.state[v.sysid], self.gpi_sent[v.sysid] = {}, []
            v.send = self._recording(v, v.send)  # the instance's own send, wrapped

    def _recording(self, vehicle, send):
        def recording(spec) -> None:
            if spec[0] in self.NAMES:
                s = vehicle.autopilot.state
                stamp = spec[1]["time_boot_ms"]
                self.state[vehicle.sysid][stamp] = (s.x_m, s.y_m, s.z_m, *s.velocity_enu_mps)
                if spec[0] == "global_position_int":
                    self.gpi_sent[vehicle.sysid].append((stamp, time.time()))
            send(spec)
        return recording


def _config(path: Path, scenario: Path, api: int) -> Path:
    vehicles = "\n".join(
        f'[[vehicle]]\nid = "uav{i + 1}"\nurl = "udpin://127.0.0.1:{api + i}"\nsysid = {i + 1}\n'
        f'autopilot = "px4"\nairframe = "fixed-wing"\n' for i in range(3))
    path.write_text(f'[mission]\nscenario = "{scenario}"\nspeed_factor = {SPEED}\n\n'
                    f"{vehicles}")
    return path


def _stamps_of_rows(t_rows_s: np.ndarray, truth_stamps_ms: np.ndarray,
                    sent: list[tuple[int, float]], start_at: float) -> np.ndarray:
    """The time_boot_ms of each trajectory row.

    The companion maps a sample's time_boot_ms to mission time with one offset per
    vehicle (the least-delayed sample's arrival − stamp). `--start-at` makes its mission
    time (unix − start_at) × K, so the same least-delay offset computed from the
    emulator's send times estimates it to the loopback latency (about a millisecond);
    each row then snaps to the stamp it carries. Every row must land on a stamp the
    emulator sent, all with one and the same residual."""
    est = min((unix - start_at) * SPEED - stamp / 1000.0 for stamp, unix in sent)
    tau_ms = (t_rows_s - est) * 1000.0
    idx = np.clip(np.searchsorted(truth_stamps_ms, tau_ms), 1, len(truth_stamps_ms) - 1)
    lo, hi = truth_stamps_ms[idx - 1], truth_stamps_ms[idx]
    nearest = np.where(tau_ms - lo <= hi - tau_ms, lo, hi)
    resid_ms = tau_ms - nearest
    # stamps are 40–60 ms apart (20 Hz on a 50 Hz physics tick): the estimate must be
    # well inside half of that, and the mapping one constant shift
    assert np.all(np.abs(resid_ms) < 15.0), (resid_ms.min(), resid_ms.max())
    assert np.ptp(resid_ms) < 1e-3, np.ptp(resid_ms)
    return nearest.astype(int)


def _tlog_local_vs_truth(tlog: Path, truth: Truth, origin: Geodetic) -> dict[int, dict]:
    """Each vehicle's LOCAL_POSITION_NED in flight.tlog, through its HOME_POSITION, vs the
    emulator's state at the same time_boot_ms: the error, and how far the raw local
    frame is from the mission frame."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(tlog))
    home: dict[int, dict] = {}
    out = {i: {"n": 0, "max_err_m": 0.0, "min_frame_offset_m": math.inf} for i in truth.state}
    for _ in range(2_000_000):  # bounded read of the whole file
        msg = conn.recv_match(blocking=False)
        if msg is None:
            break
        src = msg.get_srcSystem()
        if src not in truth.state or msg.get_srcComponent() != 1:
            continue
        if msg.get_type() == "HOME_POSITION":
            home[src] = {"latitude": msg.latitude, "longitude": msg.longitude,
                         "altitude": msg.altitude}
        elif msg.get_type() == "LOCAL_POSITION_NED" and src in home:
            s = truth.state[src].get(msg.time_boot_ms)
            if s is None:
                continue
            local = {"x": msg.x, "y": msg.y, "z": msg.z}
            enu = _local_to_mission_enu(local, home[src], origin)
            o = out[src]
            o["n"] += 1
            o["max_err_m"] = max(o["max_err_m"], float(np.linalg.norm(enu - np.array(s[:3]))))
            naive = np.array([msg.y, msg.x, -msg.z])  # the local NED taken as mission ENU
            o["min_frame_offset_m"] = min(o["min_frame_offset_m"],
                                          float(np.linalg.norm(naive - np.array(s[:3]))))
    return out


@pytest.mark.integration
async def test_homes_kilometres_apart_agree_on_every_position(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path / "frames.toml")
    api = free_udp_block(3)
    cfg = _config(tmp_path / "field.toml", scenario, api)
    out = tmp_path / "run"
    cfgs = sim_config.create_vehicle_configs(
        3, autopilot="px4", airframe="fixed-wing", base_port=0, api_port=api, gcs_port=None,
        bind_host="127.0.0.1", remote_host="127.0.0.1", scenario=scenario)
    fleet = sim_fleet.VehicleSet(cfgs, speed_factor=SPEED)
    truth = Truth(fleet)
    async with fleet:
        start_at = time.time()
        proc = companion("run", str(cfg), "--start-at", repr(start_at), "--duration",
                         str(DURATION_S), "--out", str(out), "--quiet", "--no-plots", "-v",
                         log=tmp_path / "companion.log")
        try:
            rc = await asyncio.to_thread(wait, proc, DURATION_S / SPEED + 30.0)
        finally:
            stop(proc)
        modes = [v.status()["mode"] for v in fleet.vehicles]
    assert rc == 0, tail(tmp_path / "companion.log")
    metrics = json.loads((out / "metrics.json").read_text())
    for i in range(1, 4):
        assert metrics["live"][f"uav{i}"]["setpoints_sent"] > 0, metrics["live"]
    assert all(m != "OFFBOARD" for m in modes), modes  # held at the end of the run

    run = read_run(out)
    report = []
    for i, uid in enumerate(("uav1", "uav2", "uav3"), start=1):
        tr = run.uavs[uid]
        assert tr.t_s[-1] - tr.t_s[0] >= MIN_FLOWN_S, (uid, tr.t_s[0], tr.t_s[-1])
        stamps = np.array(sorted(truth.state[i]), dtype=float)
        row_stamps = _stamps_of_rows(tr.t_s, stamps, truth.gpi_sent[i], start_at)
        true = np.array([truth.state[i][s] for s in row_stamps])
        err_m = np.linalg.norm(tr.position_m - true[:, :3], axis=1)
        err_v = np.linalg.norm(tr.velocity_mps - true[:, 3:], axis=1)
        home_m = math.hypot(*STARTS_ENU_M[i - 1][:2])
        report.append(f"{uid} (home {home_m / 1000:.1f} km from the origin): {len(err_m)} "
                      f"rows, max |ENU − truth| {err_m.max() * 100:.1f} cm, "
                      f"velocity {err_v.max() * 100:.1f} cm/s")
        assert err_m.max() < TOL_M, (uid, int(err_m.argmax()), err_m.max())
        assert err_v.max() < 0.05, (uid, err_v.max())  # cm/s rounding only
        # the vehicles really flew the mission frame, away from their starts
        assert np.linalg.norm(true[-1, :3] - np.array(STARTS_ENU_M[i - 1])) > 500.0

    local = _tlog_local_vs_truth(out / "flight.tlog", truth, Geodetic(*ORIGIN))
    for i, o in local.items():
        assert o["n"] >= 10 * MIN_FLOWN_S, (i, o)
        # LOCAL_POSITION_NED through the vehicle's own HOME_POSITION agrees too
        assert o["max_err_m"] < 1.0, (i, o)
        home_m = math.hypot(*STARTS_ENU_M[i - 1][:2])
        # LOCAL_POSITION_NED alone is off by the home's offset (km for uav2 and uav3)
        assert o["min_frame_offset_m"] >= 0.99 * home_m, (i, o)
        report.append(f"sysid {i}: {o['n']} LOCAL_POSITION_NED + home, max error "
                      f"{o['max_err_m'] * 100:.1f} cm; raw local frame off by "
                      f"≥ {o['min_frame_offset_m']:.0f} m")
    print("\n".join(report))
