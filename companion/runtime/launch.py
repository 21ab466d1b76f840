"""`companion demo` and `companion run`: start a live run from the command line.

Owns the two live subcommands. `demo` starts the emulated vehicles (`sim-vehicle`, its
own process) for a scenario, writes the run config for them (vehicle i on
udpin://127.0.0.1:api_port+i, sysid i+1), flies the scenario with `TeamRuntime`, and
stops the emulator. `run` reads a field/SITL config and flies the vehicles it names
(all of them, or one with `--vehicle`). Both show a live status board, write the run
folder of `spec/run-output.md` (with `flight.tlog`) and print the metrics summary;
Ctrl-C commands hold before exit.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from companion.errors import CompanionError, VehicleError

DEFAULT_SCENARIO = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / \
    "paper-6.3.toml"

log = logging.getLogger(__name__)

#: the emulator outlives the mission by this much (mission s: bring-up, the final hold),
#: then stops by itself — never an orphan flying on if the companion is killed
EMULATOR_MARGIN_S = 600.0


# ---- the emulator process ------------------------------------------------------------
def start_emulator(scenario: Path, count: int, *, autopilot: str, airframe: str,
                   speed_factor: float, base_port: int, api_port: int, gcs_port: int,
                   log_path: Path | None = None,
                   duration_s: float | None = None) -> subprocess.Popen:
    """`sim-vehicle` for `scenario` as a child process (its output to `log_path`); with
    `duration_s` (mission s) it stops by itself even if its parent dies."""
    cmd = [sys.executable, "-m", "sim_vehicle.cli", "--count", str(count),
           "--autopilot", autopilot, "--airframe", airframe, "--scenario", str(scenario),
           "--speed-factor", repr(float(speed_factor)), "--base-port", str(base_port),
           "--api-port", str(api_port), "--gcs-port", str(gcs_port), "--no-status",
           "--park"]  # the run starts from the scenario's starts (sim-vehicle --help)
    if duration_s is not None:
        cmd += ["--duration", repr(float(duration_s))]
    out = open(log_path, "wb") if log_path is not None else subprocess.DEVNULL  # noqa: SIM115
    try:
        # its own session: a Ctrl-C at the terminal reaches the companion only, which
        # commands hold while the vehicles still fly, then stops the emulator itself
        return subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)
    finally:
        if log_path is not None:
            out.close()  # type: ignore[union-attr]


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGINT (clean shutdown), then SIGKILL after `timeout_s`."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout_s)


def demo_config(scenario: Path, n: int, *, autopilot: str, airframe: str, api_port: int,
                speed_factor: float, bus_url: str = "memory://") -> Any:
    from companion.runtime.config import run_config_from_dict

    data = {"mission": {"scenario": str(scenario), "speed_factor": speed_factor},
            "bus": {"url": bus_url},
            "vehicle": [{"id": f"uav{i + 1}", "url": f"udpin://127.0.0.1:{api_port + i}",
                         "sysid": i + 1, "autopilot": autopilot, "airframe": airframe}
                        for i in range(n)]}
    return run_config_from_dict(data, source="<demo>", base_dir=Path.cwd())


def with_plan_worker(cfg: Any, choice: str | None) -> Any:
    """cfg with `--plan-in-worker` applied (None: the config's own setting)."""
    if choice is None:
        return cfg
    from dataclasses import replace
    return replace(cfg, plan_in_worker=choice == "on")


# ---- the live status board -----------------------------------------------------------
class StatusBoard:
    """A rich Live table refreshed by the runtime (one row per vehicle)."""

    def __init__(self, enabled: bool, title: str, duration_s: float) -> None:
        self.enabled = enabled
        self.title = title
        self.duration_s = duration_s
        self.live = None

    def __enter__(self) -> StatusBoard:
        if self.enabled:
            from rich.live import Live

            from companion.cli import _console
            self.live = Live(console=_console(stderr=True), refresh_per_second=4,
                             transient=True)
            self.live.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.live is not None:
            self.live.__exit__(*exc)

    def __call__(self, rows: list, t_s: float) -> None:
        if self.live is None:
            return
        from rich.table import Table

        def f(x: float | None, nd: int = 0) -> str:
            return "–" if x is None else f"{x:.{nd}f}"

        table = Table(title=f"{self.title} — t = {t_s:.0f} / {self.duration_s:.0f} s")
        for col in ("UAV", "role", "mode", "armed", "link", "z m", "v m/s", "to target m",
                    "nearest clear m", "setpoints Hz", "setpoint age s"):
            table.add_column(col)
        for r in rows:
            table.add_row(r.id, r.role, r.mode, "yes" if r.armed else "no",
                          "ok" if r.alive else "[red]lost[/red]",
                          f(r.position_m[2] if r.position_m else None), f(r.speed_h_mps, 1),
                          f(r.target_distance_m), f(r.nearest_clearance_m),
                          f(r.setpoint_rate_hz, 1), f(r.setpoint_age_s, 2))
        self.live.update(table)


# ---- running ---------------------------------------------------------------------------
def _load(path: Path, sets: list[str], duration: float | None) -> Any:
    from companion.cli import _check_or_stop, parse_sets
    from companion.scenario import load_scenario

    overrides = parse_sets(sets or [])
    if duration is not None:
        overrides["scenario.duration_s"] = repr(float(duration))
    sc = load_scenario(path, overrides=overrides or None)
    _check_or_stop(sc)
    return sc


def _finish(outcome: Any, sc: Any, out: Path, *, plots: bool, quiet: bool) -> dict:
    from companion.cli import _console, _print_summary
    from companion.runfiles import write_run

    run = replace(outcome.run, scenario=sc)
    metrics = write_run(run, out)
    metrics["live"] = outcome.counters
    (out / "metrics.json").write_text(__import__("json").dumps(metrics, indent=2) + "\n")
    if plots:
        from companion.plots import write_plots
        write_plots(run, out)
    if not quiet:
        _print_summary(metrics, sc)
        _console().print(f"run folder: {out}")
    return metrics


async def _run_team(cfg: Any, sc: Any, *, own: list[str] | None, out: Path, quiet: bool,
                    start_at: float | None, duration: float | None) -> Any:
    from companion.runtime.team import TeamRuntime

    dur = duration if duration is not None else sc.duration_s
    with StatusBoard(not quiet, f"{sc.name} ×{cfg.speed_factor:g}", dur) as board:
        rt = TeamRuntime(cfg, sc, own=own, out_dir=out, start_at_unix_s=start_at,
                         duration_s=dur, status=board)
        task = asyncio.current_task()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C: hold, then the run folder
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, lambda: task.cancel() if task else None)
        try:
            return await rt.run()
        except asyncio.CancelledError:
            log.warning("interrupted: vehicles commanded to hold")
            return rt._outcome()
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                with contextlib.suppress(NotImplementedError, RuntimeError):
                    loop.remove_signal_handler(sig)


def _default_out(name: str) -> Path:
    return Path("runs") / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"


def _unwrap(err: BaseException) -> BaseException:
    """The first CompanionError inside a TaskGroup's ExceptionGroup, else `err`."""
    if isinstance(err, BaseExceptionGroup):
        for inner in err.exceptions:
            found = _unwrap(inner)
            if isinstance(found, CompanionError):
                return found
    return err


def emulator_scenario(sc: Any, out: Path) -> Path:
    """The scenario as the companion flies it (file, `--set` and `--duration`), written
    to the run folder for the emulators, so that they start and fly the same limits."""
    from companion.runfiles import SCENARIO_FILE
    from companion.scenario import scenario_to_toml

    path = out / SCENARIO_FILE
    path.write_text(scenario_to_toml(sc))
    return path


def airframe_warning(sc: Any, airframe: str) -> str | None:
    """Why the bundled `airframe` cannot fly `sc` within eq. (3), or None."""
    from sim_vehicle.config import MULTIROTOR_V_MAX_MPS

    v_min = sc.limits.v_min_mps
    if airframe == "multirotor" and v_min > MULTIROTOR_V_MAX_MPS:
        return (f"--airframe multirotor: the emulated multirotor flies at most "
                f"{MULTIROTOR_V_MAX_MPS:g} m/s, and the scenario's limits.v_min_mps is "
                f"{v_min:g} m/s: the run will break eq. (3) (speed_h < v_min) from its "
                f"start; fly a scenario whose [limits] a multirotor can keep")
    return None


def cmd_demo(args: argparse.Namespace) -> int:
    sc = _load(Path(args.scenario), args.set, args.duration)
    out = Path(args.out) if args.out else _default_out(f"demo-{sc.name}")
    out.mkdir(parents=True, exist_ok=True)
    warning = airframe_warning(sc, args.airframe)
    if warning is not None:
        print(f"warning: {warning}", file=sys.stderr)
    scenario = emulator_scenario(sc, out)
    n = len(sc.uavs)
    cfg = demo_config(scenario, n, autopilot=args.autopilot, airframe=args.airframe,
                      api_port=args.api_port, speed_factor=args.speed_factor)
    cfg = with_plan_worker(cfg, args.plan_in_worker)
    proc = start_emulator(scenario, n, autopilot=args.autopilot, airframe=args.airframe,
                          speed_factor=args.speed_factor, base_port=args.base_port,
                          api_port=args.api_port, gcs_port=args.gcs_port,
                          log_path=out / "sim-vehicle.log",
                          duration_s=sc.duration_s + EMULATOR_MARGIN_S)
    try:
        outcome = asyncio.run(_run_team(cfg, sc, own=None, out=out, quiet=args.quiet,
                                        start_at=None, duration=args.duration))
    except BaseException as err:  # noqa: BLE001 - unwrap TaskGroup errors for the user
        inner = _unwrap(err)
        if inner is not err and isinstance(inner, CompanionError):
            raise inner from None
        raise
    finally:
        stop_process(proc)
    if proc.returncode not in (0, None, -signal.SIGINT, 130):
        raise VehicleError(f"sim-vehicle exited with {proc.returncode}: see "
                           f"{out / 'sim-vehicle.log'}")
    _finish(outcome, sc, out, plots=not args.no_plots, quiet=args.quiet)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from companion.runtime.config import load_run_config

    cfg = load_run_config(args.config)
    if args.speed_factor is not None:
        cfg = replace(cfg, speed_factor=args.speed_factor)
    cfg = with_plan_worker(cfg, args.plan_in_worker)
    if args.bus is not None:
        cfg = replace(cfg, bus=replace(cfg.bus, url=args.bus))
    sc = _load(cfg.scenario_path, args.set, args.duration or cfg.duration_s)
    own = [args.vehicle] if args.vehicle else None
    if own:
        cfg.vehicle(args.vehicle)
    name = f"{sc.name}-{args.vehicle}" if args.vehicle else sc.name
    out = Path(args.out or cfg.out or _default_out(name))
    try:
        outcome = asyncio.run(_run_team(cfg, sc, own=own, out=out, quiet=args.quiet,
                                        start_at=args.start_at,
                                        duration=args.duration or cfg.duration_s))
    except BaseException as err:  # noqa: BLE001
        inner = _unwrap(err)
        if inner is not err and isinstance(inner, CompanionError):
            raise inner from None
        raise
    _finish(outcome, sc, out, plots=not args.no_plots, quiet=args.quiet)
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", help="run folder (default runs/<name>-<time>)")
    p.add_argument("--duration", type=float, help="mission seconds to fly")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a scenario key (repeatable)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--plan-in-worker", choices=("on", "off"), default=None,
                   help="the planner step in a worker process (default: the run config's "
                        "companion.plan_in_worker, off; docs/runtime.md)")
    p.add_argument("--quiet", action="store_true", help="no status board, no summary")
    p.add_argument("-v", "--verbose", action="store_true", help="log to stderr")


def register_demo(sub: Any) -> None:
    p = sub.add_parser("demo", help="fly a scenario on emulated vehicles (sim-vehicle) over "
                       "real UDP MAVLink, in-process bus")
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO))
    p.add_argument("--speed-factor", type=float, default=10.0)
    p.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4")
    p.add_argument("--airframe", choices=("fixed-wing", "multirotor"), default="fixed-wing")
    p.add_argument("--base-port", type=int, default=14580, help="vehicle i binds base+i")
    p.add_argument("--api-port", type=int, default=14540, help="vehicle i streams to api+i")
    p.add_argument("--gcs-port", type=int, default=14550, help="0: no ground-station stream")
    _common(p)
    p.set_defaults(func=_logged(cmd_demo))


def register_run(sub: Any) -> None:
    p = sub.add_parser("run", help="fly the vehicles of a field/SITL config")
    p.add_argument("config")
    p.add_argument("--vehicle", help="fly only this vehicle (one process per airframe)")
    p.add_argument("--speed-factor", type=float, help="override mission.speed_factor")
    p.add_argument("--bus", help="override bus.url (memory:// or mqtt://host:port)")
    p.add_argument("--start-at", type=float, metavar="UNIX_S",
                   help="shared mission start (wall clock), so separate processes agree on t")
    _common(p)
    p.set_defaults(func=_logged(cmd_run))


def _logged(fn: Any) -> Any:
    def run(args: argparse.Namespace) -> int:
        level = logging.INFO if args.verbose else logging.WARNING
        logging.basicConfig(level=level, stream=sys.stderr,
                            format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        if os.environ.get("COMPANION_DEBUG"):
            logging.getLogger().setLevel(logging.DEBUG)
        return fn(args)
    return run
