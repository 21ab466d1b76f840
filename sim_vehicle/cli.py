"""`sim-vehicle`: run N emulated PX4 / ArduPilot vehicles on UDP until Ctrl-C or --duration.

Vehicle i (0-based) has sysid i+1, binds --base-port + i, streams to --api-port + i and
--gcs-port, and answers every peer that talks to it. One status line per vehicle is
refreshed on a terminal; a JSON summary (counters, mission-time drift) is printed to
stdout at exit. Configuration errors exit with status 2 and a message naming the option
or the scenario key.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import signal
import sys
from pathlib import Path

from sim_vehicle.config import (
    AUTOPILOTS,
    Limits,
    SimConfigError,
    create_vehicle_configs,
    load_scenario_starts,
)
from sim_vehicle.dynamics import AIRFRAMES, MULTIROTOR
from sim_vehicle.fleet import VehicleSet

_LIMIT_FLAGS = {
    "v0": "v0_mps", "v_min": "v_min_mps", "v_max": "v_max_mps", "omega_max": "omega_max_dps",
    "gamma_min": "gamma_min_deg", "gamma_max": "gamma_max_deg", "h_min": "h_min_m",
    "h_max": "h_max_m",
}


def _home(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(x) for x in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"--home wants lat,lon,alt, got {text!r}") from err
    if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"--home out of range: {text!r}")
    return (lat, lon, alt)


def _positive(text: str) -> float:
    v = float(text)
    if not v > 0 or not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sim-vehicle", description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=None, help="vehicles (default 1, or the "
                   "scenario's UAV count)")
    p.add_argument("--autopilot", choices=AUTOPILOTS, default="px4")
    p.add_argument("--airframe", choices=AIRFRAMES, default=MULTIROTOR)
    p.add_argument("--scenario", type=Path, help="start airborne at the scenario's UAV starts")
    p.add_argument("--park", action="store_true",
                   help="with --scenario: each vehicle hangs at its start, physics paused, "
                   "until it is taken over (its first mode change), so a live run starts "
                   "from the scenario's starts instead of wherever the loiter took it")
    p.add_argument("--speed-factor", type=_positive, default=1.0,
                   help="mission seconds per wall second")
    p.add_argument("--base-port", type=int, default=14580)
    p.add_argument("--api-port", type=int, default=14540, help="0 disables the API stream")
    p.add_argument("--gcs-port", type=int, default=14550, help="0 disables the GCS stream")
    p.add_argument("--remote-host", default="127.0.0.1")
    p.add_argument("--bind-host", default="0.0.0.0")
    p.add_argument("--home", type=_home, default=None, help="lat,lon,alt (no --scenario)")
    for flag, field in _LIMIT_FLAGS.items():
        p.add_argument("--" + flag.replace("_", "-"), type=float, default=None,
                       help=f"limit {field} (overrides the scenario)")
    p.add_argument("--wind", default=None, help="mean wind east,north in m/s")
    p.add_argument("--gust-std", type=float, default=0.0, help="gust std. dev. m/s (seeded)")
    p.add_argument("--physics-hz", type=_positive, default=50.0)
    p.add_argument("--max-lag", type=_positive, default=None, metavar="S",
                   help="drop (not catch up) stalls longer than S mission seconds")
    p.add_argument("--serial", action="append", default=[], metavar="DEV:BAUD",
                   help="serial port instead of UDP for vehicle 0, 1, ... (repeatable)")
    p.add_argument("--signing-key", type=Path, help="32-byte key file: require signed commands")
    p.add_argument("--log-jsonl", type=Path, help="log every command and setpoint received")
    p.add_argument("--duration", type=_positive, default=None, help="mission seconds to run")
    p.add_argument("--no-status", action="store_true", help="no status lines on the terminal")
    return p


def configs_from_args(args: argparse.Namespace) -> list:
    limits = None
    overrides = {f: getattr(args, k) for k, f in _LIMIT_FLAGS.items()
                 if getattr(args, k) is not None}
    if args.scenario is not None:
        sc = load_scenario_starts(args.scenario)
        base, count = sc.limits, args.count or len(sc.starts)
        if args.h_min is not None or args.h_max is not None:
            base = Limits(**{**base.__dict__, "fence": True})
    else:
        base = Limits(fence=args.h_min is not None or args.h_max is not None)
        count = args.count or 1
    if overrides:
        try:
            limits = Limits(**{**base.__dict__, **overrides})
            limits.dynamics(args.airframe)
        except (TypeError, ValueError) as err:
            raise SimConfigError("<args>", "limits", str(err)) from err
    cfgs = create_vehicle_configs(
        count, autopilot=args.autopilot, airframe=args.airframe, base_port=args.base_port,
        api_port=args.api_port or None, gcs_port=args.gcs_port or None,
        remote_host=args.remote_host, bind_host=args.bind_host, home=args.home,
        scenario=args.scenario, limits=limits, parked=args.park)
    from dataclasses import replace

    if len(args.serial) > len(cfgs):
        raise SimConfigError("<args>", "--serial", f"{len(args.serial)} ports for "
                             f"{len(cfgs)} vehicles")
    for i, url in enumerate(args.serial):
        device, _, baud = url.rpartition(":")
        if not device or not baud.isdigit():
            raise SimConfigError("<args>", "--serial", f"expected DEV:BAUD, got {url!r}")
        cfgs[i] = replace(cfgs[i], serial=url)
    if args.wind or args.gust_std:
        try:
            wind = tuple(float(x) for x in args.wind.split(",")) if args.wind else (0.0, 0.0)
            if len(wind) != 2:
                raise ValueError
        except ValueError as err:
            raise SimConfigError("<args>", "--wind", "expected east,north in m/s") from err
        cfgs = [replace(c, wind_mean_enu_mps=wind, wind_gust_std_mps=args.gust_std)
                for c in cfgs]
    return cfgs


def _status_lines(fleet: VehicleSet) -> list[str]:
    lines = []
    for v in fleet.vehicles:
        s, c = v.status(), v.counters
        x, y, z = s["position_enu_m"]
        age = "-" if s["setpoint_age_s"] is None else f"{s['setpoint_age_s']:.1f}s"
        lines.append(
            f"sys{s['sysid']:<3} port {v.port:<5} {s['mode']:<12} "
            f"{'ARMED' if s['armed'] else 'disarmed':<8} ENU ({x:8.1f},{y:8.1f},{z:7.1f}) m "
            f"{s['speed_mps']:5.1f} m/s  sp age {age:<6} in {c.frames_in} out {c.frames_out} "
            f"bad {c.malformed} rej {c.rejected} sp {c.setpoint_rate_hz:4.1f} Hz"
            + ("  CRASHED" if s["crashed"] else "") + ("  PARKED" if s["parked"] else ""))
    return lines


async def _main(args: argparse.Namespace) -> dict:
    cfgs = configs_from_args(args)
    key = None
    if args.signing_key is not None:
        key = args.signing_key.read_bytes().strip()
        if len(key) == 64:
            key = bytes.fromhex(key.decode())
        if len(key) != 32:
            raise SimConfigError(str(args.signing_key), "<file>", "key must be 32 bytes")
    fleet = VehicleSet(cfgs, speed_factor=args.speed_factor, physics_hz=args.physics_hz,
                       log_jsonl=args.log_jsonl, signing_key=key, max_lag_s=args.max_lag)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    tty = sys.stderr.isatty() and not args.no_status
    async with fleet:
        printed = 0
        while not stop.is_set():
            if args.duration is not None and fleet.now_s >= args.duration:
                break
            if tty:
                lines = _status_lines(fleet)
                if printed:
                    sys.stderr.write(f"\x1b[{printed}F")
                sys.stderr.write("".join(line + "\x1b[K\n" for line in lines))
                sys.stderr.flush()
                printed = len(lines)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.5):
                    await stop.wait()
    return fleet.summary()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        summary = asyncio.run(_main(args))
    except SimConfigError as err:
        print(f"sim-vehicle: {err}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"sim-vehicle: cannot bind UDP port: {err}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
