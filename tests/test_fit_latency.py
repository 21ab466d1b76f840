"""scripts/fit_latency.py: the latency it fits from a tlog is the one the vehicle had.

A tlog is written from a closed loop with the emulator's fixed wing (sim_vehicle.dynamics
at 50 Hz): telemetry every 0.1 s, then a weaving velocity setpoint that takes effect a
known latency after it was sent (a queue of the emulator's steps)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.mavlink.tlog import TlogWriter
from companion.planner.escape_lagged import VehicleResponse
from companion.planner.limits import FlightLimits
from sim_vehicle.dynamics import Command, DynamicsParams, VehicleState, step

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("fit_latency", ROOT / "scripts" / "fit_latency.py")
fit_latency = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
spec.loader.exec_module(fit_latency)  # type: ignore[union-attr]

GRID = (0.0, 0.04, 0.1, 0.16, 0.24, 0.3)


def _flight_tlog(path: Path, latency_s: float, secs: float = 40.0) -> None:
    now = [0.0]
    vehicle = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    companion = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
    s = VehicleState(0.0, 0.0, 1000.0, v_mps=50.0, on_ground=False)
    queue = [Command(*s.velocity_enu_mps)] * round(latency_s / 0.02)
    with TlogWriter(path, wall_clock=lambda: now[0]) as tlog:
        for k in range(round(secs / 0.1)):
            now[0] = 1000.0 + 0.1 * k
            ve, vn, vu = s.velocity_enu_mps
            tlog.write(vehicle.global_position_int_encode(
                k * 100, 0, 0, 1000000, 1000000, round(vn * 100), round(ve * 100),
                round(-vu * 100), 0).pack(vehicle))
            psi = 0.8 * math.sin(0.35 * k * 0.1) + 0.3 * math.sin(1.1 * k * 0.1)
            spd = 45.0 + 10.0 * math.sin(0.2 * k * 0.1)
            cmd = (spd * math.cos(psi), spd * math.sin(psi), 0.0)      # ENU
            now[0] += 0.002                                           # planning
            tlog.write(companion.set_position_target_local_ned_encode(
                k * 100, 1, 1, 1, 3527, 0, 0, 0, cmd[1], cmd[0], -cmd[2], 0, 0, 0, 0,
                0).pack(companion))
            queue += [Command(*cmd)] * 5
            for _ in range(5):
                s = step(s, queue.pop(0), 0.02, DynamicsParams())


@pytest.mark.parametrize("latency_s", [0.0, 0.1, 0.24])
def test_the_fitted_latency_is_the_vehicles(tmp_path: Path, latency_s: float) -> None:
    _flight_tlog(tmp_path / "flight.tlog", latency_s)
    res = fit_latency.fit(tmp_path / "flight.tlog", 1.0, GRID, FlightLimits(),
                          VehicleResponse())
    assert list(res) == [1]
    row = res[1]
    assert min(row, key=row.get) == latency_s, row
    # and the fit tells the latencies apart: the best beats the next by a clear factor
    others = sorted(v for g, v in row.items() if g != latency_s)
    assert row[latency_s] < 0.5 * others[0], row


def test_a_folder_without_a_tlog_is_refused(tmp_path: Path, capsys) -> None:
    assert fit_latency.main([str(tmp_path)]) == 2
    assert "flight.tlog" in capsys.readouterr().err
