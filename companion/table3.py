"""`companion table3`: the paper's Table 3 (section 6.4) reproduced at N = 1, 3, 5, 7.

Owns the subcommand (`register(subparsers)`), the runs behind it and the table: for each
horizon N the scenario is simulated with the rolling optimisation
(`companion.planner.rolling.make_settings_fn`), its run folder written to OUT/N{N}/, and
the UAV's (default uav2) row values collected — T_p (the optimisation time per ΔT,
measured here with `time.perf_counter` around the settings hook; the core never reads a
clock), min distance to the threat's true surface, GS, LS and the γ, ψ̇, v ranges — next
to the paper's figures. The table is printed and written as OUT/table3.md and
OUT/table3.csv (and to `--doc PATH`, e.g. docs/results/table3.md), with the top views
of N = 1 and N = 5 side by side in OUT/paths_one_step_vs_rolling.png (Figs. 20–21).
`--seeds S0,S1,…` repeats the runs for each rolling-search seed (`RollingConfig.seed`):
the table is the first seed's, followed by every (seed, N) row and per N the feasible
share and GS / LS over the seeds (OUT/table3_seeds.csv; runs in OUT/seed{S}/N{n}/).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path
from typing import Any

import numpy as np

#: Table 3 of the paper (UAV2 in 6.4; MATLAB R2011a, 2.5 GHz Core i5), by N.
PAPER: dict[int, dict[str, Any]] = {
    1: {"tp_s": (0.01, 0.12), "min_d_m": 65, "gs": 106.7, "ls": 5.87,
        "gamma": (-55.8, 52.6), "psi_dot": (-79.3, 80.2), "v": (15.2, 310.0)},
    3: {"tp_s": (0.20, 0.48), "min_d_m": 72, "gs": 28.6, "ls": 5.44,
        "gamma": (-21.0, 19.1), "psi_dot": (-26.3, 24.8), "v": (31.1, 65.9)},
    5: {"tp_s": (0.67, 0.89), "min_d_m": 70, "gs": 24.8, "ls": 4.88,
        "gamma": (-18.8, 17.2), "psi_dot": (-20.6, 19.3), "v": (33.2, 69.5)},
    7: {"tp_s": (0.97, 1.34), "min_d_m": 67, "gs": 24.5, "ls": 4.76,
        "gamma": (-15.8, 16.5), "psi_dot": (-16.6, 17.5), "v": (30.2, 68.9)},
}
ROWS = ("T_p (ms) p50 / p99 / max", "T_p range when searching (ms)", "min d_UAV-threat (m)",
        "min clearance, any obstacle (m)", "GS (°)", "LS (°)", "γ (°)", "ψ̇ (°/s)",
        "v (m/s)", "feasible (whole team)")


def _target_predictor(sc: Any, estimator: Any) -> Any:
    """The horizon prediction of the target that `companion sim` uses (sim.py's rule)."""
    from companion.estimation import known_motion_path
    from companion.sim import EkfTarget, KnownTarget

    if isinstance(estimator, KnownTarget):
        return lambda t_s, steps, dt_s: known_motion_path(sc.target.motion, t_s, steps, dt_s)
    if isinstance(estimator, EkfTarget):
        return lambda t_s, steps, dt_s: estimator.tracker.predict_path(steps, dt_s)
    return None


def run_horizon(sc: Any, n: int, out_dir: Path | None, mode: str | None = None,
                seed: int | None = None, rolling: dict[str, Any] | None = None) -> dict:
    """Simulate `sc` at horizon n with rolling optimisation, as `companion sim --horizon n`
    does (same estimator, same target prediction); the row values (all UAVs). seed: the
    rolling search's `RollingConfig.seed` (None: its default, as `companion sim`);
    rolling: other `RollingConfig` fields to override (`--rolling KEY=VALUE`)."""
    from dataclasses import replace

    from companion.metrics import run_metrics
    from companion.planner.rolling import make_settings_fn, scenario_config
    from companion.runfiles import write_run
    from companion.sim import default_target_estimator, simulate

    sc = replace(sc, rolling=replace(sc.rolling, horizon=int(n), enabled=True))
    rng = np.random.default_rng(sc.sensing.seed)
    estimator = default_target_estimator(sc, rng)
    cfg = scenario_config(sc, n)
    if mode is not None:
        cfg = replace(cfg, mode=mode)
    if seed is not None:
        cfg = replace(cfg, seed=int(seed))
    if rolling:
        cfg = replace(cfg, **rolling)
    fn = make_settings_fn(sc, horizon=n, config=cfg,
                          target_predictor=_target_predictor(sc, estimator))
    times: list[float] = []
    searched: list[bool] = []

    def timed(snap: Any) -> Any:
        t0 = time.perf_counter()
        out = fn(snap)
        times.append(time.perf_counter() - t0)
        searched.append(bool(fn.optimizer.last_info.get("searched")))  # type: ignore[attr-defined]
        return out

    run = simulate(sc, horizon=n, rng=rng, target_estimator=estimator, settings_fn=timed)
    metrics = write_run(run, out_dir) if out_dir is not None else run_metrics(run)
    tp = np.array(times) * 1e3
    hit = tp[np.array(searched, dtype=bool)] if tp.size else tp
    return {"metrics": metrics, "tp_ms": tp, "tp_search_ms": hit}


def row_values(res: dict, uav: str, threat: str) -> dict[str, Any]:
    m = res["metrics"]
    u = m["uav"][uav]
    by = u["min_clearance_by_obstacle_m"]
    tp, hit = res["tp_ms"], res["tp_search_ms"]
    return {
        "tp": tuple(np.percentile(tp, [50, 99, 100])) if tp.size else None,
        "tp_range": (float(hit.min()), float(hit.max())) if hit.size else None,
        "min_d_m": by.get(threat) if threat in by else u["min_clearance_m"],
        "min_any_m": u["min_clearance_m"],
        "gs": u["global_smoothness_deg"], "ls": u["local_smoothness_deg"],
        "gamma": u["gamma_deg"], "psi_dot": u["turn_rate_dps"], "v": u["speed_h_mps"],
        "feasible": bool(m["feasible"]),
    }


def _r(x: Any, nd: int = 1) -> str:
    return "–" if not x else f"[{x[0]:.{nd}f}, {x[1]:.{nd}f}]"


def _n(x: Any, nd: int = 1) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def cells(v: dict[str, Any], paper: dict[str, Any] | None) -> list[tuple[str, str]]:
    """(ours, paper) text per row of ROWS."""
    p = paper or {}
    tp_p = p.get("tp_s")
    return [
        ("–" if v["tp"] is None else "{:.1f} / {:.1f} / {:.1f}".format(*v["tp"]),
         "–" if not tp_p else f"[{tp_p[0] * 1e3:.0f}, {tp_p[1] * 1e3:.0f}]"),
        (_r(v["tp_range"]), "–"),
        (_n(v["min_d_m"]), _n(p.get("min_d_m"), 0)),
        (_n(v["min_any_m"]), "–"),
        (_n(v["gs"]), _n(p.get("gs"))), (_n(v["ls"], 2), _n(p.get("ls"), 2)),
        (_r(v["gamma"]), _r(p.get("gamma"))), (_r(v["psi_dot"]), _r(p.get("psi_dot"))),
        (_r(v["v"]), _r(p.get("v"))),
        ("yes" if v["feasible"] else "no", "only N ≥ 3"),
    ]


def render_markdown(sc_name: str, uav: str, results: dict[int, dict[str, Any]]) -> str:
    ns = sorted(results)
    head = "| Performance (" + uav + ") | " + " | ".join(
        f"N={n} ours | N={n} paper" for n in ns) + " |"
    sep = "|---" * (1 + 2 * len(ns)) + "|"
    table = {n: cells(results[n], PAPER.get(n)) for n in ns}
    lines = [f"# Table 3 — {sc_name}", "",
             "Ours: this project (`companion table3`, one core shared with other work); "
             "paper: Yao, Wang, Su 2016, Table 3 (MATLAB R2011a, 2.5 GHz Core i5). T_p is "
             "the rolling optimisation per ΔT (ms); the paper's range is in ms too.", "",
             head, sep]
    for k, name in enumerate(ROWS):
        lines.append(f"| {name} | " + " | ".join(f"{table[n][k][0]} | {table[n][k][1]}"
                                                for n in ns) + " |")
    return "\n".join(lines) + "\n"


SEED_COLS = ("seed", "N", "feasible", "GS (°)", "LS (°)", "γ (°)", "ψ̇ (°/s)", "v (m/s)",
             "min clearance (m)", "T_p p99 (ms)")


def seed_rows(per_seed: dict[tuple[int, int], dict[str, Any]]) -> list[list[str]]:
    """One row per (seed, N) of the UAV's values, in SEED_COLS order."""
    return [[str(sd), str(n), "yes" if v["feasible"] else "no", _n(v["gs"]), _n(v["ls"], 2),
             _r(v["gamma"]), _r(v["psi_dot"]), _r(v["v"]), _n(v["min_any_m"]),
             "–" if v["tp"] is None else f"{v['tp'][1]:.1f}"]
            for (sd, n), v in sorted(per_seed.items(), key=lambda kv: (kv[0][1], kv[0][0]))]


def _se(x: np.ndarray, digits: int) -> str:
    """" ± s" with s the standard error of the mean (sample s.d. / √n); "" for one value."""
    if x.size < 2:
        return ""
    return f" ± {x.std(ddof=1) / np.sqrt(x.size):.{digits}f}"


def render_seeds(uav: str, per_seed: dict[tuple[int, int], dict[str, Any]]) -> str:
    """Markdown: the UAV's values for every rolling-search seed and N, then per N the
    share of feasible runs and GS / LS over the seeds (the claims are judged on these)."""
    seeds = sorted({sd for sd, _ in per_seed})
    ns = sorted({n for _, n in per_seed})
    lines = ["", f"## Over rolling-search seeds {', '.join(map(str, seeds))} ({uav})", "",
             "The search is random (`RollingConfig.seed`); single runs move by several "
             "degrees with the seed, so the claims are judged over the seeds.", "",
             "| " + " | ".join(SEED_COLS) + " |", "|---" * len(SEED_COLS) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in seed_rows(per_seed)]
    lines += ["", "| N | feasible | GS mean ± s.e. / median [min, max] (°) "
              "| LS mean ± s.e. [min, max] (°) |", "|---|---|---|---|"]
    for n in ns:
        vs = [per_seed[(sd, n)] for sd in seeds if (sd, n) in per_seed]
        gs = np.array([v["gs"] for v in vs])
        ls = np.array([v["ls"] for v in vs])
        lines.append(f"| {n} | {sum(v['feasible'] for v in vs)}/{len(vs)} | "
                     f"{gs.mean():.1f}{_se(gs, 1)} / {np.median(gs):.1f} "
                     f"[{gs.min():.1f}, {gs.max():.1f}] | "
                     f"{ls.mean():.2f}{_se(ls, 2)} [{ls.min():.2f}, {ls.max():.2f}] |")
    return "\n".join(lines) + "\n"


def write_csv(path: Path, uav: str, results: dict[int, dict[str, Any]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["performance", "uav"] + [f"N={n} {who}" for n in sorted(results)
                                             for who in ("ours", "paper")])
        table = {n: cells(results[n], PAPER.get(n)) for n in sorted(results)}
        for k, name in enumerate(ROWS):
            w.writerow([name, uav] + [c for n in sorted(results) for c in table[n][k]])


def plot_paths(sc: Any, runs: dict[int, Path], out_png: Path) -> Path:
    """Top views of the team's paths, one panel per horizon (Figs. 20–21 side by side)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from companion.runfiles import read_run

    ns = sorted(runs)
    fig, axes = plt.subplots(1, len(ns), figsize=(5.5 * len(ns), 5.5), squeeze=False)
    for ax, n in zip(axes[0], ns, strict=True):
        run = read_run(runs[n])
        for spec in sc.obstacles:
            ref = np.asarray(spec.motion.position_m(np.asarray(run.target.t_s)))
            r = spec.radius_m or (max(spec.size_m[:2]) if spec.size_m else 0.0)
            step = max(1, len(ref) // 8) if not spec.is_static else len(ref)
            for c in ref[::step]:
                ax.add_patch(plt.Circle((c[0], c[1]), r, color="grey", alpha=0.25, lw=0))
        ax.plot(run.target.true_m[:, 0], run.target.true_m[:, 1], "k--", lw=1, label="target")
        for uid, tr in run.uavs.items():
            ax.plot(tr.position_m[:, 0], tr.position_m[:, 1], lw=1.2, label=uid)
        ax.set_title(f"N = {n}" + (" (one-step)" if n == 1 else " (rolling)"))
        ax.set_aspect("equal")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def parse_rolling(items: list[str] | None) -> dict[str, Any]:
    """`--rolling KEY=VALUE` items → RollingConfig overrides: "a,b" a tuple of floats,
    true/false a bool, else an int or a float."""
    from dataclasses import fields

    from companion.errors import CompanionError
    from companion.planner.rolling import RollingConfig

    known = {f.name for f in fields(RollingConfig)} - {"horizon", "seed", "mode"}
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, val = item.partition("=")
        if not sep or key not in known:
            raise CompanionError(f"table3: --rolling {item!r}: expected KEY=VALUE with KEY "
                                 f"one of {sorted(known)}")
        try:
            if "," in val:
                out[key] = tuple(float(x) for x in val.split(","))
            elif val.lower() in ("true", "false"):
                out[key] = val.lower() == "true"
            else:
                out[key] = int(val) if val.lstrip("-").isdigit() else float(val)
        except ValueError as exc:
            raise CompanionError(f"table3: --rolling {item!r}: not a number") from exc
    return out


def cmd_table3(args: argparse.Namespace) -> int:
    from companion.cli import parse_sets
    from companion.errors import CompanionError
    from companion.scenario import load_scenario

    overrides = parse_sets(args.set or [])
    if args.duration is not None:
        overrides["scenario.duration_s"] = repr(float(args.duration))
    sc = load_scenario(args.scenario, overrides=overrides or None)
    uav_ids = [u.id for u in sc.uavs]
    if args.uav not in uav_ids:
        raise CompanionError(f"table3: --uav {args.uav!r} is not in the scenario ({uav_ids})")
    ns = sorted({int(x) for x in args.horizons.split(",")})
    if any(n < 1 for n in ns):
        raise CompanionError(f"table3: horizons must be ≥ 1, got {args.horizons!r}")
    try:
        seeds = [int(x) for x in args.seeds.split(",")] if args.seeds else [None]
    except ValueError as exc:
        raise CompanionError(f"table3: --seeds must be comma-separated integers, "
                             f"got {args.seeds!r}") from exc
    rolling = parse_rolling(args.rolling)
    try:
        from companion.planner.rolling import RollingConfig
        RollingConfig(**rolling)
    except (TypeError, ValueError) as exc:
        raise CompanionError(f"table3: --rolling: {exc}") from exc
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[int, dict[str, Any]] = {}
    per_seed: dict[tuple[int, int], dict[str, Any]] = {}
    for k, sd in enumerate(seeds):
        for n in ns:
            if not args.quiet:
                print(f"table3: N = {n}" + ("" if sd is None else f", seed {sd}") + " …",
                      flush=True)
            folder = out / f"N{n}" if k == 0 else out / f"seed{sd}" / f"N{n}"
            v = row_values(run_horizon(sc, n, folder, args.mode, sd, rolling), args.uav,
                           args.threat)
            if k == 0:
                results[n] = v
            if sd is not None:
                per_seed[(sd, n)] = v
    pair = [n for n in (1, 5) if n in ns] if {1, 5} <= set(ns) else ns[:2]
    if len(pair) == 2:
        plot_paths(sc, {n: out / f"N{n}" for n in pair}, out / "paths_one_step_vs_rolling.png")
    text = render_markdown(sc.name, args.uav, results)
    if args.set:
        text = text.replace("\n\n", "\n\nScenario overrides: " + ", ".join(
            f"`{s}`" for s in args.set) + ".\n\n", 1)
    if per_seed:
        text = text.replace("T_p is the", f"Main table: search seed {seeds[0]}. T_p is the")
        text += render_seeds(args.uav, per_seed)
        with (out / "table3_seeds.csv").open("w", newline="") as fh:
            csv.writer(fh).writerows([list(SEED_COLS)] + seed_rows(per_seed))
    (out / "table3.md").write_text(text)
    write_csv(out / "table3.csv", args.uav, results)
    if args.doc:
        Path(args.doc).parent.mkdir(parents=True, exist_ok=True)
        Path(args.doc).write_text(text)
    if not args.quiet:
        print(text)
    return 0


def register(sub: Any) -> None:
    """Add `companion table3 SCENARIO --out DIR` to the CLI's subparsers."""
    p = sub.add_parser("table3", help="run N = 1, 3, 5, 7 and print the paper's Table 3")
    p.add_argument("scenario", help="scenario TOML file (the paper's: paper-6.4.toml)")
    p.add_argument("--out", required=True, help="folder for table3.md/.csv and N*/ runs")
    p.add_argument("--horizons", default="1,3,5,7", help="comma-separated N (default 1,3,5,7)")
    p.add_argument("--uav", default="uav2", help="the UAV whose path is tabulated (uav2)")
    p.add_argument("--threat", default="threat", help="obstacle id of the moving threat")
    p.add_argument("--mode", choices=("joint", "leader_first"), default=None,
                   help="rolling search mode (default: RollingConfig's)")
    p.add_argument("--duration", type=float, help="mission duration in s (overrides "
                                                  "scenario.duration_s)")
    p.add_argument("--set", action="append", metavar="KEY.PATH=VALUE",
                   help="override a scenario key for every run (repeatable), e.g. "
                        "--set avoidance.approach_floor=0.1")
    p.add_argument("--doc", help="also write the Markdown table here "
                                 "(e.g. docs/results/table3.md)")
    p.add_argument("--seeds", help="comma-separated rolling-search seeds (RollingConfig.seed): "
                                   "the main table is the first; all are tabulated after it")
    p.add_argument("--rolling", action="append", metavar="KEY=VALUE",
                   help="override a RollingConfig field, e.g. speed_scale_range=0.8,1.2 "
                        "or w_near_limits=1 (repeatable)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_table3)
