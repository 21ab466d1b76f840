"""The `companion` command line: `sim`, `check` and `plot` (others register alongside).

Each subcommand is one small `register_*` function adding its parser and handler; the
dispatcher turns every `CompanionError` into its message on stderr and exit code 2
(no traceback). Exit codes: 0 success, 1 `check` found a broken constraint, 2 a user
error (bad scenario, bad run folder, bad option).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from companion.errors import CompanionError, ScenarioError

Handler = Callable[[argparse.Namespace], int]


# --------------------------------------------------------------------------- helpers
def _console(stderr: bool = False):
    """A rich console; 130 columns when not a terminal (files, pipes, CI logs)."""
    from rich.console import Console

    console = Console(stderr=stderr, highlight=False)
    if not console.is_terminal:
        console = Console(stderr=stderr, highlight=False, width=130)
    return console


def _fmt_range(r, nd: int = 1) -> str:
    return "–" if not r else f"{r[0]:.{nd}f}…{r[1]:.{nd}f}"


def _fmt(x, nd: int = 1, unit: str = "") -> str:
    return "–" if x is None else f"{x:.{nd}f}{unit}"


def summary_tables(metrics: dict, sc) -> list:
    """Rich tables: one row per UAV, then the team's tracking and planning figures."""
    from rich.table import Table

    buffer_m = sc.avoidance.buffer_m
    lim = sc.limits
    t = Table(title=f"{metrics['scenario']} — {metrics['samples']} samples, "
                    f"horizon {metrics['horizon']}",
              caption=f"limits: clearance ≥ {buffer_m:g} m, γ [{lim.gamma_min_deg:g}, "
                      f"{lim.gamma_max_deg:g}]°, |ψ̇| ≤ {lim.omega_max_dps:g}°/s, "
                      f"v [{lim.v_min_mps:g}, {lim.v_max_mps:g}] m/s, "
                      f"z [{lim.h_min_m:g}, {lim.h_max_m:g}] m, spacing "
                      f"[{sc.cooperation.d_safe_m:g}, {sc.cooperation.d_inf_m:g}] m")
    for col in ("UAV", "min clear m", "spacing m", "γ °", "ψ̇ °/s", "v m/s", "z m",
                "GS/LS °", "feasible"):
        t.add_column(col)
    for uid, u in metrics["uav"].items():
        pairs = [v for k, v in metrics["spacing_m"].items() if uid in k.split("-") and v]
        sp = [min(p[0] for p in pairs), max(p[1] for p in pairs)] if pairs else None
        mc = u["min_clearance_m"]
        clear = "no obstacle" if mc is None else (
            f"{mc:.1f}" if mc >= buffer_m else f"[red]{mc:.1f}[/red]")
        feas = "[green]yes[/green]" if u["feasible"] else f"[red]no ({len(u['violations'])})[/red]"
        t.add_row(uid, clear, _fmt_range(sp, 0), _fmt_range(u["gamma_deg"], 0),
                  _fmt_range(u["turn_rate_dps"], 0), _fmt_range(u["speed_h_mps"], 0),
                  _fmt_range(u["altitude_m"], 0),
                  f"{_fmt(u['global_smoothness_deg'])}/{_fmt(u['local_smoothness_deg'], 2)}",
                  feas)
    tr = metrics["tracking"]
    pm = metrics["planning_ms"]
    t2 = Table(title="team")
    for col in ("settled at", "RMS radius err", "height err", "phase err",
                "plan ms p50/p99/max", "spacing breaches", "feasible"):
        t2.add_column(col)
    t2.add_row(_fmt(tr["settle_time_s"], 0, " s") if tr["settle_time_s"] is not None
               else "not settled",
               _fmt(tr["radius_error_rms_m"], 1, " m"), _fmt(tr["height_error_rms_m"], 1, " m"),
               _fmt(tr["phase_error_rms_rad"], 3, " rad"),
               f"{_fmt(pm['p50'], 1)}/{_fmt(pm['p99'], 1)}/{_fmt(pm['max'], 1)}",
               str(len(metrics.get("spacing_violations", []))),
               "[green]yes[/green]" if metrics["feasible"] else "[red]no[/red]")
    return [t, t2]


def _print_violations(metrics: dict, console, limit: int = 12) -> None:
    rows = [(uid, v) for uid, u in metrics["uav"].items() for v in u["violations"]]
    rows += [("team", v) for v in metrics.get("spacing_violations", [])]
    for uid, v in rows[:limit]:
        console.print(f"  [red]✗[/red] {uid}: {v['what']} by {v['by']:g} "
                      f"(t {v['t_start_s']:g}–{v['t_end_s']:g} s, worst at {v['t_worst_s']:g} s)")
    if len(rows) > limit:
        console.print(f"  … and {len(rows) - limit} more in metrics.json")


def _print_summary(metrics: dict, sc) -> None:
    from companion.guard_log import guard_line

    console = _console()
    for table in summary_tables(metrics, sc):
        console.print(table)
    if "escape_guard" in metrics:
        console.print(guard_line(metrics["escape_guard"]))
    est = metrics.get("tracking", {}).get("estimate_error_m")
    r_r = float(sc.sensing.detect_radius_m)
    if est is not None and est["final"] > r_r:
        console.print(f"  [yellow]![/yellow] the team's target estimate ends "
                      f"{est['final']:.0f} m from the target, beyond the detection radius "
                      f"({r_r:g} m): the team was not watching it (lost, or never "
                      "found; docs/estimation.md)")
        est_cfg = getattr(sc, "estimation", None)
        if (est_cfg is not None and est_cfg.enabled and not est_cfg.brief_velocity
                and not sc.target.known):
            console.print("    the filter was briefed with the target's start position "
                          "only: --set estimation.brief_velocity=true briefs its velocity "
                          "too")
    _print_violations(metrics, console)


def parse_sets(items: Sequence[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ScenarioError("<override>", item, "expected --set key.path=value")
        out[key.strip()] = value.strip()
    return out


def _check_or_stop(sc) -> None:
    """companion.scenario.checks: errors stop the run (exit 2), warnings go to stderr."""
    from rich.markup import escape

    from companion.scenario.checks import check_scenario

    src = getattr(sc, "source", "<scenario>")
    findings = check_scenario(sc)
    errors = [f for f in findings if f.level == "error"]
    err = _console(stderr=True)
    for f in findings:
        if f.level != "error":
            err.print(f"[yellow]warning:[/yellow] {escape(f'{src}: {f.path}: {f.message}')}")
    if errors:
        raise ScenarioError(src, errors[0].path, "; ".join(
            [errors[0].message] + [f"{f.path}: {f.message}" for f in errors[1:]]))


class _LazyProgress:
    """A rich progress bar that appears only when the run looks longer than ~2 s."""

    def __init__(self, enabled: bool, label: str) -> None:
        self.enabled = enabled
        self.label = label
        self.start = time.perf_counter()
        self.bar: Any = None
        self.task: Any = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or total <= 0:
            return
        if self.bar is None:
            elapsed = time.perf_counter() - self.start
            if done == 0 or elapsed < 0.3 or elapsed / done * total < 2.0:
                return
            from rich.progress import Progress

            self.bar = Progress(console=_console(stderr=True), transient=True)
            self.bar.start()
            self.task = self.bar.add_task(self.label, total=total)
        self.bar.update(self.task, completed=done)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


# --------------------------------------------------------------------------- commands
def cmd_sim(args: argparse.Namespace) -> int:
    from companion.plots import write_plots
    from companion.runfiles import prepare_run_dir, write_run
    from companion.scenario import load_scenario
    from companion.sim import simulate

    overrides = parse_sets(args.set or [])
    if args.duration is not None:
        overrides["scenario.duration_s"] = repr(float(args.duration))
    if args.horizon is not None:
        overrides["rolling.horizon"] = str(int(args.horizon))
    sc = load_scenario(args.scenario, overrides=overrides or None)
    _check_or_stop(sc)
    prepare_run_dir(args.out)  # fail before flying, not after
    progress = _LazyProgress(not args.quiet, f"simulating {sc.name}")
    try:
        result = simulate(sc, progress=progress)
    finally:
        progress.close()
    metrics = write_run(result, args.out)
    if not args.no_plots:
        write_plots(result, args.out)
    if not args.quiet:
        _print_summary(metrics, result.scenario)
        _console().print(f"run folder: {Path(args.out)}")
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from companion.metrics import run_metrics
    from companion.runfiles import read_run

    run = read_run(args.run_dir)
    metrics = run_metrics(run)
    if not args.quiet:
        _print_summary(metrics, run.scenario)
    return 0 if metrics["feasible"] else 1


def cmd_plot(args: argparse.Namespace) -> int:
    from companion.plots import write_plots
    from companion.runfiles import read_run

    written = write_plots(read_run(args.run_dir), args.run_dir)
    if not args.quiet:
        _console().print(f"wrote {len(written)} figures to {Path(args.run_dir) / 'plots'}")
    return 0


def register_sim(sub) -> None:
    p = sub.add_parser("sim", help="headless lockstep simulation of a scenario")
    p.add_argument("scenario", help="scenario TOML file")
    p.add_argument("--out", required=True, help="run folder to write")
    p.add_argument("--horizon", type=int, help="rolling horizon N (overrides rolling.horizon)")
    p.add_argument("--duration", type=float, help="mission duration in s (overrides "
                                                  "scenario.duration_s)")
    p.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="override a scenario key (repeatable), e.g. --set limits.v0_mps=45")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.set_defaults(func=cmd_sim)


def register_check(sub) -> None:
    p = sub.add_parser("check", help="recompute a run folder's metrics; exit 1 if infeasible")
    p.add_argument("run_dir", help="run folder (scenario.toml + CSVs)")
    p.add_argument("--quiet", action="store_true", help="no table, exit code only")
    p.set_defaults(func=cmd_check)


def register_plot(sub) -> None:
    p = sub.add_parser("plot", help="redraw a run folder's figures into RUN/plots/")
    p.add_argument("run_dir", help="run folder (scenario.toml + CSVs)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_plot)


def register_live(sub) -> None:
    """`demo` and `run` (companion.runtime.launch), imported only when used."""
    from companion.runtime.launch import register_demo, register_run

    register_demo(sub)
    register_run(sub)


def register_table3(sub) -> None:
    from companion.table3 import register

    register(sub)


def register_trap(sub) -> None:
    from companion.plots_rolling import register

    register(sub)


# Subcommands; other modules' register functions are appended here.
REGISTRARS: list[Callable] = [register_sim, register_check, register_plot, register_live,
                              register_table3, register_trap]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description="UAV team planner (LGVF + IIFDS, Yao/Wang/Su 2016).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for register in REGISTRARS:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except CompanionError as e:
        print(f"companion {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"companion {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
