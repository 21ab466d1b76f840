"""The trap of section 6.2 (Fig. 14): IFDS, fixed-θ IIFDS and rolling IIFDS side by side.

Owns `trap_runs` (the three runs of a trap scenario, with the θ the rolling search chose
for every obstacle at every ΔT), `trap_summary` (reached the goal? clearance, time),
`approach_mask` (the samples of the approach to the trap-forming obstacle),
`plot_trap` (Fig. 14: top and side views of the three paths, and θ of the
trap-forming obstacle against time, Fig. 14(b)) and `register(sub)`, which adds
`companion trap SCENARIO --out DIR [--seed S] [--obstacle ID]` to the CLI.
The one-step vs rolling paths of Figs. 20–21 are drawn by `companion table3`.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.metrics import RunData, run_metrics

#: The three planners compared in Fig. 14: label -> (avoidance method, rolling on?).
PLANNERS = {"IFDS": ("ifds", False), "IIFDS θ=0": ("iifds", False),
            "rolling IIFDS": ("iifds", True)}
#: Reached the goal: within this distance of it at some sample (m).
REACH_M = 100.0


@dataclass
class TrapRun:
    """One run; theta_rad: obstacle id -> (t_s list, θ list) chosen by the rolling search
    for the (only / first) UAV (empty without rolling)."""

    run: RunData
    theta_t_s: list[float] = field(default_factory=list)
    theta_rad: dict[str, list[float]] = field(default_factory=dict)


def trap_runs(sc: Any, seed: int = 0, labels: tuple[str, ...] = tuple(PLANNERS)
              ) -> dict[str, TrapRun]:
    """Fly `sc` with each planner of `labels` (PLANNERS); the rolling one with the
    scenario's horizon and `scenario_config(s, seed=seed)`. These are the paper's three
    planners, so the escape guard (on by default, which keeps any planner's UAV out of
    the static buffers and so hides what Fig. 14 shows) and its crease closing are off."""
    from companion.planner.rolling import make_settings_fn, scenario_config
    from companion.sim import simulate

    out: dict[str, TrapRun] = {}
    for label in labels:
        method, rolling = PLANNERS[label]
        s = replace(sc, avoidance=replace(sc.avoidance, method=method, escape_guard=False,
                                          close_creases=False),
                    rolling=replace(sc.rolling, enabled=rolling))
        if not rolling:
            out[label] = TrapRun(simulate(s, settings_fn=None))
            continue
        rec = TrapRun(run=None)  # type: ignore[arg-type]
        inner = make_settings_fn(s, config=scenario_config(s, seed=seed))

        def settings_fn(snap: Any, inner: Any = inner, rec: TrapRun = rec) -> Any:
            got = inner(snap)
            if rec.theta_t_s and rec.theta_t_s[-1] == float(snap.t_s):
                return got   # called again within the ΔT: keep the first choice
            rec.theta_t_s.append(float(snap.t_s))
            th = np.asarray(got.theta_rad, dtype=float)[0]
            for k, o in enumerate(snap.obstacles):
                rec.theta_rad.setdefault(o.id, []).append(float(th[k]))
            return got

        rec.run = simulate(s, settings_fn=settings_fn)
        out[label] = rec
    return out


def _goal_m(sc: Any) -> np.ndarray:
    return np.asarray(sc.target.motion.position_m(0.0), dtype=float).reshape(3)


def trap_summary(sc: Any, runs: dict[str, TrapRun]) -> dict[str, dict]:
    """Per planner: reached (within REACH_M of the goal), t_reach_s, min clearance to
    every true surface, feasible (eq. 3 and clearance ≥ buffer at every sample),
    escaped = reached and feasible."""
    goal = _goal_m(sc)
    res = {}
    for label, tr in runs.items():
        m = run_metrics(tr.run)
        uid = next(iter(tr.run.uavs))
        u = tr.run.uavs[uid]
        d = np.linalg.norm(u.position_m - goal, axis=1)
        hit = np.nonzero(d <= REACH_M)[0]
        clear = m["uav"][uid]["min_clearance_m"]
        res[label] = {"reached": bool(hit.size), "t_reach_s":
                      float(u.t_s[hit[0]]) if hit.size else None,
                      "min_clearance_m": clear, "feasible": bool(m["feasible"]),
                      "escaped": bool(hit.size) and bool(m["feasible"]),
                      "max_height_m": float(u.position_m[:, 2].max())}
    return res


def trap_obstacle(sc: Any) -> str:
    """The trap-forming obstacle of Fig. 14(b): the one nearest the straight route's
    far end inside the cup, i.e. nearest the straight line start → goal (the back
    wall), ties to the first."""
    start = np.asarray(sc.uavs[0].start_m, dtype=float)
    goal = _goal_m(sc)
    d_line = []
    for o in sc.obstacles:
        c = np.asarray(o.motion.position_m(0.0), dtype=float).reshape(3)
        a = np.clip(np.dot(c - start, goal - start) / np.dot(goal - start, goal - start), 0, 1)
        d_line.append(float(np.linalg.norm(start + a * (goal - start) - c)))
    return sc.obstacles[int(np.argmin(d_line))].id


def approach_mask(sc: Any, roll: TrapRun, obstacle_id: str,
                  within_m: float = 1500.0) -> np.ndarray:
    """Per θ sample of `roll`: the UAV is within `within_m` (horizontally) of the
    obstacle's surface and has not yet flown over it (the approach to the back wall)."""
    spec = next(o for o in sc.obstacles if o.id == obstacle_id)
    c = np.asarray(spec.motion.position_m(0.0), dtype=float).reshape(3)
    uav = next(iter(roll.run.uavs.values()))
    k = np.clip(np.searchsorted(uav.t_s, roll.theta_t_s), 0, len(uav.t_s) - 1)
    d = np.hypot(*(uav.position_m[k, :2] - c[:2]).T) - float(spec.radius_m or 0.0)
    over = np.nonzero(d < 0)[0]
    before = np.arange(len(k)) < (over[0] if over.size else len(k))
    return before & (d <= within_m)


def plot_trap(sc: Any, runs: dict[str, TrapRun], out_png: Path,
              obstacle_id: str | None = None) -> Path:
    """Fig. 14: top view, side view (height against distance along start → goal) and
    θ of the trap-forming obstacle against time (rolling run)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    oid = obstacle_id or trap_obstacle(sc)
    start = np.asarray(sc.uavs[0].start_m, dtype=float)
    goal = _goal_m(sc)
    axis = (goal - start)[:2] / np.linalg.norm((goal - start)[:2])
    fig, (top, side, th) = plt.subplots(1, 3, figsize=(17, 5.5))
    for o in sc.obstacles:
        c = np.asarray(o.motion.position_m(0.0), dtype=float).reshape(3)
        r = float(o.radius_m or 0.0)
        top.add_patch(plt.Circle((c[0], c[1]), r, color="red" if o.id == oid else "grey",
                                 alpha=0.3, lw=0))
        s = float(np.dot(c[:2] - start[:2], axis))
        side.add_patch(plt.Circle((s, c[2]), r, color="grey", alpha=0.15, lw=0))
    for label, tr in runs.items():
        p = next(iter(tr.run.uavs.values())).position_m
        top.plot(p[:, 0], p[:, 1], lw=1.4, label=label)
        side.plot((p[:, :2] - start[:2]) @ axis, p[:, 2], lw=1.4, label=label)
    top.plot(*goal[:2], "k*", ms=12, label="goal")
    top.plot(*start[:2], "ko", ms=5)
    top.set_aspect("equal")
    top.set_xlabel("x east (m)")
    top.set_ylabel("y north (m)")
    top.set_title(f"{sc.name}: paths (top view; {oid} in red)")
    top.legend(fontsize=8, loc="upper left")
    side.set_xlabel("distance along start → goal (m)")
    side.set_ylabel("height (m)")
    side.set_title("side view (spheres cut through their centres)")
    side.set_aspect("equal")
    roll = next((tr for tr in runs.values() if tr.theta_t_s), None)
    if roll is not None and oid in roll.theta_rad:
        front = approach_mask(sc, roll, oid)
        t = np.asarray(roll.theta_t_s)
        if front.any():
            th.axvspan(t[front][0], t[front][-1], color="orange", alpha=0.15,
                       label=f"at the cup: ≤ 1.5 km in front of {oid}")
        th.plot(t, roll.theta_rad[oid], ".-", lw=0.8, ms=3)
        th.axhline(np.pi / 2, color="k", ls="--", lw=0.8, label="π/2")
        th.legend(fontsize=8)
    th.set_ylim(-np.pi - 0.1, np.pi + 0.1)
    th.set_xlabel("t (s)")
    th.set_ylabel(f"θ of {oid} (rad)")
    th.set_title("Fig. 14(b): θ chosen by the rolling search")
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png


def cmd_trap(args: argparse.Namespace) -> int:
    from companion.runfiles import write_run
    from companion.scenario import load_scenario

    sc = load_scenario(args.scenario)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = trap_runs(sc, seed=args.seed)
    for label, tr in runs.items():
        write_run(tr.run, out / label.replace(" ", "_").replace("θ=", "theta"))
    summary = trap_summary(sc, runs)
    oid = args.obstacle or trap_obstacle(sc)
    roll = runs["rolling IIFDS"]
    (out / "theta.json").write_text(json.dumps(
        {"t_s": roll.theta_t_s, "theta_rad": roll.theta_rad}, indent=1))
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    png = plot_trap(sc, runs, out / "fig14_trap.png", oid)
    for label, s in summary.items():
        clr = s["min_clearance_m"]
        print(f"{label:14s} escaped={s['escaped']!s:5s} reached={s['reached']!s:5s} "
              f"t_reach={s['t_reach_s']} min_clearance={clr:.0f} m "
              f"max_height={s['max_height_m']:.0f} m")
    print(f"figure: {png}")
    return 0


def register(sub: Any) -> None:
    """Add `companion trap SCENARIO --out DIR` to the CLI's subparsers."""
    p = sub.add_parser("trap", help="the 6.2 trap: IFDS, IIFDS θ=0 and rolling IIFDS, "
                                    "Fig. 14 (the paper's planners: escape guard off)")
    p.add_argument("scenario", help="scenario TOML (configs/scenarios/paper-6.2-trap.toml)")
    p.add_argument("--out", required=True, help="folder for the runs, summary and figure")
    p.add_argument("--seed", type=int, default=0, help="rolling search seed (0)")
    p.add_argument("--obstacle", help="obstacle whose θ is plotted (default: the one on "
                                      "the straight route, the back wall)")
    p.set_defaults(func=cmd_trap)
