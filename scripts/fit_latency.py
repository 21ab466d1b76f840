"""Fit the escape guard's `[response] latency_s` to a flown run: from its `flight.tlog`.

    .venv/bin/python scripts/fit_latency.py RUN_DIR [--speed-factor S] [--grid 0,0.01,…]

The guard models a command sent g seconds before a telemetry state as taking effect
latency_s − g after that state (docs/iifds.md, "The escape guard live"). For every pair
of consecutive GLOBAL_POSITION_INT samples of a vehicle, this flies the first sample's
state through the setpoints the companion sent (SET_POSITION_TARGET_LOCAL_NED in the
tlog, by their tlog times) with the guard's own vehicle law (`escape_lagged._law`, the
run config's `[response]` lags and the scenario's limits) under each latency of the
grid, and compares the heading reached with the second sample's. The latency with the
least mean heading error is the one to configure (wall seconds; the runtime multiplies
it by the speed factor). Only pairs where the commanded heading moved are informative;
the count used is printed. Tested in closed loop against a known latency
(tests/test_fit_latency.py).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from companion.planner.escape_lagged import VehicleResponse, _law
from companion.planner.limits import FlightLimits

GRID_S = (0.0, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4)


def read_tlog(path: Path) -> tuple[dict[int, list], dict[int, list]]:
    """Per vehicle sysid: telemetry [(t_s, vx_e, vy_n, vz_u)], setpoints [(t_s, vx_e,
    vy_n, vz_u)] (ENU m/s, tlog wall times)."""
    from pymavlink import mavutil
    tel: dict[int, list] = {}
    sp: dict[int, list] = {}
    log = mavutil.mavlink_connection(str(path))
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        kind = msg.get_type()
        t = float(getattr(msg, "_timestamp", 0.0))
        if kind == "GLOBAL_POSITION_INT":
            tel.setdefault(msg.get_srcSystem(), []).append(
                (t, msg.vy / 100.0, msg.vx / 100.0, -msg.vz / 100.0))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            sp.setdefault(msg.target_system, []).append((t, msg.vy, msg.vx, -msg.vz))
    return tel, sp


def heading_errors(tel: list, sp: list, latency_s: float, speed_factor: float,
                   limits: Any, resp: VehicleResponse, min_turn_deg: float = 1.0
                   ) -> np.ndarray:
    """|heading error| (deg) at each informative telemetry pair under latency_s (wall)."""
    sp_t = np.array([s[0] for s in sp])
    out = []
    for (t0, *v0), (t1, *v1) in zip(tel, tel[1:], strict=False):
        dt = (t1 - t0) * speed_factor
        if not 0.0 < dt < 1.0:
            continue
        # the setpoints that can be in effect during (t0, t1]: sent after t0 − latency − 1 s
        lo = np.searchsorted(sp_t, t0 - latency_s - 1.0)
        hi = np.searchsorted(sp_t, t1, side="right")
        cmds = sp[lo:hi]
        if not cmds:
            continue
        heads = [math.atan2(c[2], c[1]) for c in cmds]
        if max(abs(math.remainder(h - math.atan2(v0[1], v0[0]), 2 * math.pi))
               for h in heads) < math.radians(min_turn_deg):
            continue                                  # nothing to tell latencies apart
        vh = math.hypot(v0[0], v0[1])
        spd = np.array([min(max(vh, limits.v_min_mps), limits.v_max_mps)])
        psi = np.array([math.atan2(v0[1], v0[0])])
        gam = np.array([math.atan2(v0[2], max(vh, 1e-6))])
        pos = np.zeros((1, 3))
        # effect times (mission s after t0) of each setpoint; fly the one in effect
        eff = [((c[0] - t0) + latency_s) * speed_factor for c in cmds]
        tau, k = 0.0, -1
        while k + 1 < len(cmds) and eff[k + 1] <= 0.0:
            k += 1
        while tau < dt - 1e-9:
            nxt = eff[k + 1] if k + 1 < len(cmds) else math.inf
            end = min(dt, nxt)
            if end > tau:
                if k >= 0:
                    _law(pos, spd, psi, gam, np.array([cmds[k][1:]]), end - tau, limits, resp)
                tau = end
            if end == nxt:
                k += 1
        e = math.remainder(float(psi[0]) - math.atan2(v1[1], v1[0]), 2 * math.pi)
        out.append(abs(math.degrees(e)))
    return np.array(out)


def fit(tlog: Path, speed_factor: float, grid: tuple[float, ...], limits: Any,
        resp: VehicleResponse) -> dict[int, dict[float, float]]:
    """Per vehicle, mean heading error (deg) per latency of the grid."""
    tel, sp = read_tlog(tlog)
    result = {}
    for sysid in sorted(tel):
        if sysid not in sp:
            continue
        result[sysid] = {lat: float(np.mean(heading_errors(tel[sysid], sp[sysid], lat,
                                                            speed_factor, limits, resp)))
                         for lat in grid}
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--speed-factor", type=float, default=1.0,
                    help="the run's speed factor (the emulator's mission time / wall time)")
    ap.add_argument("--grid", default=",".join(f"{g:g}" for g in GRID_S),
                    help="latencies to try (wall seconds, comma-separated)")
    args = ap.parse_args(argv)
    tlog = args.run_dir / "flight.tlog"
    if not tlog.is_file():
        print(f"fit_latency: {tlog}: no such file (a live run folder has one)", file=sys.stderr)
        return 2
    limits, resp = FlightLimits(), VehicleResponse()
    scenario = args.run_dir / "scenario.toml"
    if scenario.is_file():
        from companion.planner.params import PlannerParams
        from companion.scenario import load_scenario
        limits = PlannerParams.from_scenario(load_scenario(scenario)).limits
    grid = tuple(float(g) for g in args.grid.split(","))
    res = fit(tlog, args.speed_factor, grid, limits, resp)
    if not res:
        print("fit_latency: no vehicle with both telemetry and setpoints in the tlog",
              file=sys.stderr)
        return 1
    print("mean |heading error| (deg) at the next telemetry sample, per latency (wall s):")
    print("sysid " + " ".join(f"{g:>7g}" for g in grid) + "   best")
    for sysid, row in res.items():
        best = min(row, key=row.get)
        print(f"{sysid:5d} " + " ".join(f"{row[g]:7.3f}" for g in grid) + f"   {best:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
