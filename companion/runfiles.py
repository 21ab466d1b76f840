"""The run folder (spec/run-output.md): writing and reading its files.

Owns the exact file names and CSV headers: `scenario.toml` (via scenario_to_toml, every
default filled in), `trajectory.csv`, `target.csv`, `obstacles.csv` and `metrics.json`.
Reading accepts any run folder that follows the spec — a simulation (one shared time
grid) or a live run (per-UAV telemetry-rate samples, empty truth columns) — and returns
the `companion.metrics.RunData` the metrics and plots take.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from companion.errors import CompanionError
from companion.metrics import (
    MAVLINK_TELEMETRY,
    ObstacleTrack,
    RunData,
    TargetTrack,
    UavTrack,
    derived_columns,
)

SCENARIO_FILE = "scenario.toml"
TRAJECTORY_FILE = "trajectory.csv"
TARGET_FILE = "target.csv"
OBSTACLES_FILE = "obstacles.csv"
METRICS_FILE = "metrics.json"
TLOG_FILE = "flight.tlog"  # live runs only
PLOTS_DIR = "plots"

TRAJECTORY_HEADER = ("t", "uav", "x", "y", "z", "vx", "vy", "vz", "speed_h", "heading_deg",
                     "gamma_deg", "turn_rate_dps", "planning_ms")
TARGET_HEADER = ("t", "x", "y", "z", "est_x", "est_y", "est_z")
OBSTACLES_HEADER = ("t", "obstacle", "x", "y", "z")


class RunFolderError(CompanionError):
    """A run folder is missing a file or a file does not follow spec/run-output.md."""


def _fmt(x: float) -> str:
    """A number as CSV text: empty for NaN, 12 significant digits otherwise."""
    x = float(x)
    return "" if not math.isfinite(x) else format(x, ".12g")


def write_trajectory(path: Path, uavs: dict[str, UavTrack]) -> None:
    """trajectory.csv: rows ordered by time, then by UAV in scenario order."""
    rows = []
    for order, (uid, tr) in enumerate(uavs.items()):
        d = derived_columns(tr)
        for k in range(len(tr.t_s)):
            p, v = tr.position_m[k], tr.velocity_mps[k]
            rows.append((float(tr.t_s[k]), order, [
                _fmt(tr.t_s[k]), uid, *map(_fmt, p), *map(_fmt, v), _fmt(d["speed_h"][k]),
                _fmt(d["heading_deg"][k]), _fmt(d["gamma_deg"][k]),
                _fmt(d["turn_rate_dps"][k]), _fmt(tr.planning_ms[k])]))
    rows.sort(key=lambda r: (r[0], r[1]))
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TRAJECTORY_HEADER)
        w.writerows(r[2] for r in rows)


def write_target(path: Path, target: TargetTrack) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TARGET_HEADER)
        for k in range(len(target.t_s)):
            w.writerow([_fmt(target.t_s[k]), *map(_fmt, target.true_m[k]),
                        *map(_fmt, target.estimate_m[k])])


def write_obstacles(path: Path, obstacles: dict[str, ObstacleTrack]) -> None:
    rows = []
    for order, (oid, tr) in enumerate(obstacles.items()):
        for k in range(len(tr.t_s)):
            rows.append((float(tr.t_s[k]), order,
                         [_fmt(tr.t_s[k]), oid, *map(_fmt, tr.position_m[k])]))
    rows.sort(key=lambda r: (r[0], r[1]))
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(OBSTACLES_HEADER)
        w.writerows(r[2] for r in rows)


def write_metrics(path: Path, metrics: dict) -> None:
    path.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")


def prepare_run_dir(out_dir: str | Path) -> Path:
    """Create the run folder (and parents); a RunFolderError says why it cannot be."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunFolderError(f"{out}: cannot create the run folder: {e.strerror}") from e
    return out


def write_run(run: RunData, out_dir: str | Path, metrics: dict | None = None) -> dict:
    """Write every file of the run folder (plots excepted) and return the metrics."""
    from companion.metrics import run_metrics
    from companion.scenario import scenario_to_toml

    out = prepare_run_dir(out_dir)
    if metrics is None:
        metrics = run_metrics(run)
    try:
        (out / SCENARIO_FILE).write_text(scenario_to_toml(run.scenario))
        write_trajectory(out / TRAJECTORY_FILE, dict(run.uavs))
        write_target(out / TARGET_FILE, run.target)
        write_obstacles(out / OBSTACLES_FILE, dict(run.obstacles))
        write_metrics(out / METRICS_FILE, metrics)
    except OSError as e:
        raise RunFolderError(f"{e.filename or out}: cannot write: {e.strerror}") from e
    return metrics


def _read_rows(path: Path, header: tuple[str, ...]) -> list[list[str]]:
    if not path.is_file():
        raise RunFolderError(f"{path}: missing (a run folder needs it, see spec/run-output.md)")
    with path.open(newline="") as f:
        reader = csv.reader(f)
        got = next(reader, None)
        if got is None or tuple(c.strip() for c in got) != header:
            raise RunFolderError(f"{path}: header must be {','.join(header)!r}, got "
                                 f"{','.join(got or [])!r}")
        rows = []
        for lineno, row in enumerate(reader, start=2):
            if not row:
                continue
            if len(row) != len(header):
                raise RunFolderError(f"{path}: line {lineno}: {len(row)} columns, "
                                     f"expected {len(header)}")
            rows.append(row)
    return rows


def _num(path: Path, lineno: int, col: str, text: str) -> float:
    if text.strip() == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise RunFolderError(f"{path}: line {lineno}: column {col!r}: not a number: "
                             f"{text!r}") from None


def _numbers(path: Path, rows: list[list[str]], header: tuple[str, ...], skip: set[int]
             ) -> np.ndarray:
    out = np.full((len(rows), len(header)), np.nan)
    for i, row in enumerate(rows):
        for j, text in enumerate(row):
            if j not in skip:
                out[i, j] = _num(path, i + 2, header[j], text)
    return out


def read_trajectory(path: Path) -> dict[str, UavTrack]:
    """UAV tracks in the order of first appearance (read_run puts them in scenario
    order); rows of a UAV sorted by t."""
    rows = _read_rows(path, TRAJECTORY_HEADER)
    vals = _numbers(path, rows, TRAJECTORY_HEADER, skip={1})
    for name, j in (("t", 0), ("x", 2), ("y", 3), ("z", 4), ("vx", 5), ("vy", 6), ("vz", 7)):
        bad = np.flatnonzero(~np.isfinite(vals[:, j]))
        if bad.size:
            raise RunFolderError(f"{path}: line {bad[0] + 2}: column {name!r} is empty")
    ids = list(dict.fromkeys(r[1] for r in rows))
    if not ids:
        raise RunFolderError(f"{path}: no samples")
    uav_col = np.array([r[1] for r in rows])
    out = {}
    for uid in ids:
        sel = vals[uav_col == uid]
        sel = sel[np.argsort(sel[:, 0], kind="stable")]
        out[uid] = UavTrack(t_s=sel[:, 0], position_m=sel[:, 2:5], velocity_mps=sel[:, 5:8],
                            planning_ms=sel[:, 12])
    return out


def read_target(path: Path) -> TargetTrack:
    rows = _read_rows(path, TARGET_HEADER)
    vals = _numbers(path, rows, TARGET_HEADER, skip=set())
    vals = vals[np.argsort(vals[:, 0], kind="stable")]
    return TargetTrack(t_s=vals[:, 0], true_m=vals[:, 1:4], estimate_m=vals[:, 4:7])


def read_obstacles(path: Path) -> dict[str, ObstacleTrack]:
    """Obstacle tracks; an absent obstacles.csv reads as no recorded obstacles."""
    if not path.is_file():
        return {}
    rows = _read_rows(path, OBSTACLES_HEADER)
    vals = _numbers(path, rows, OBSTACLES_HEADER, skip={1})
    col = np.array([r[1] for r in rows])
    out = {}
    for oid in dict.fromkeys(r[1] for r in rows):
        sel = vals[col == oid]
        sel = sel[np.argsort(sel[:, 0], kind="stable")]
        out[oid] = ObstacleTrack(t_s=sel[:, 0], position_m=sel[:, 2:5])
    return out


def read_run(run_dir: str | Path) -> RunData:
    """Read a run folder (scenario.toml + the CSVs) into a RunData."""
    from companion.scenario import load_scenario

    d = Path(run_dir)
    if not d.is_dir():
        raise RunFolderError(f"{d}: not a run folder (no such directory)")
    if not (d / SCENARIO_FILE).is_file():
        raise RunFolderError(f"{d / SCENARIO_FILE}: missing (a run folder needs it)")
    sc = load_scenario(d / SCENARIO_FILE)
    found = read_trajectory(d / TRAJECTORY_FILE)
    # scenario order (the leader first: phases and spacing pairs depend on it), then any
    # vehicle the scenario does not list
    order = [u.id for u in sc.uavs if u.id in found] + [u for u in found
                                                         if u not in {v.id for v in sc.uavs}]
    uavs = {uid: found[uid] for uid in order}
    target = read_target(d / TARGET_FILE)
    obstacles = read_obstacles(d / OBSTACLES_FILE)
    # a live run (it has a flight.tlog) was sampled from MAVLink integers: judge eq. (3)
    # net of their rounding, as when the run was recorded (metrics.Quantisation)
    quantisation = MAVLINK_TELEMETRY if (d / TLOG_FILE).is_file() else None
    return RunData(scenario=sc, uavs=uavs, target=target, obstacles=obstacles,
                   quantisation=quantisation)


def read_metrics(run_dir: str | Path) -> dict:
    p = Path(run_dir) / METRICS_FILE
    if not p.is_file():
        raise RunFolderError(f"{p}: missing")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise RunFolderError(f"{p}: not valid JSON: {e}") from None
