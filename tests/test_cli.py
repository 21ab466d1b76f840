"""The `companion` CLI end to end (subprocesses): sim writes the spec's run folder,
check recomputes it, plot redraws it, bad input gives file/path/reason and exit 2."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from companion import runfiles
from companion.metrics import run_metrics

SMALL = """
[scenario]
name = "cli-small"
duration_s = 40
dt_s = 1.0

[[uav]]
id = "uav1"
start = [0, 0, 600]

[[uav]]
id = "uav2"
start = [300, 200, 650]

[target]
position = [1000, 0, 0]
"""


def _companion(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cli")
    (d / "small.toml").write_text(SMALL)
    p = _companion("sim", "small.toml", "--out", "run", "--set", "limits.v0_mps=45",
                   cwd=d)
    assert p.returncode == 0, p.stderr
    assert "cli-small" in p.stdout and "uav2" in p.stdout  # the summary table
    return d / "run"


def _header(path: Path) -> list[str]:
    with path.open() as f:
        return next(csv.reader(f))


def test_sim_writes_every_spec_file_with_exact_headers(run_dir: Path):
    assert _header(run_dir / "trajectory.csv") == (
        "t,uav,x,y,z,vx,vy,vz,speed_h,heading_deg,gamma_deg,turn_rate_dps,planning_ms"
        .split(","))
    assert _header(run_dir / "target.csv") == "t,x,y,z,est_x,est_y,est_z".split(",")
    assert _header(run_dir / "obstacles.csv") == "t,obstacle,x,y,z".split(",")
    m = json.loads((run_dir / "metrics.json").read_text())
    for key in ("scenario", "horizon", "dt_s", "samples", "planning_ms", "uav", "spacing_m",
                "tracking"):
        assert key in m
    assert m["samples"] == 41 and set(m["uav"]) == {"uav1", "uav2"}
    for key in ("min_clearance_m", "min_clearance_by_obstacle_m", "global_smoothness_deg",
                "local_smoothness_deg", "gamma_deg", "turn_rate_dps", "speed_h_mps",
                "altitude_m", "feasible", "violations"):
        assert key in m["uav"]["uav1"]
    with (run_dir / "trajectory.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 41
    assert rows[0]["planning_ms"] == "" and float(rows[-1]["planning_ms"]) > 0
    # the scenario as run: the override is in it and it loads back
    assert "v0_mps = 45.0" in (run_dir / "scenario.toml").read_text()
    names = {p.stem for p in (run_dir / "plots").glob("*.png")}
    assert {"paths_3d", "top_view", "height", "distance", "phase", "clearance",
            "spacing"} <= names


def test_reading_the_folder_back_gives_the_written_metrics(run_dir: Path):
    written = json.loads((run_dir / "metrics.json").read_text())
    again = run_metrics(runfiles.read_run(run_dir))
    assert again["uav"]["uav1"]["speed_h_mps"] == pytest.approx(
        written["uav"]["uav1"]["speed_h_mps"], rel=1e-9)
    assert again["spacing_m"]["uav1-uav2"] == pytest.approx(written["spacing_m"]["uav1-uav2"])
    assert again["feasible"] == written["feasible"]


def test_check_exits_0_on_a_feasible_run_and_1_on_a_doctored_one(run_dir: Path, tmp_path):
    assert json.loads((run_dir / "metrics.json").read_text())["feasible"]
    ok = _companion("check", str(run_dir), cwd=tmp_path)
    assert ok.returncode == 0, ok.stdout + ok.stderr

    bad = tmp_path / "doctored"
    bad.mkdir()
    for name in ("scenario.toml", "target.csv", "obstacles.csv"):
        (bad / name).write_text((run_dir / name).read_text())
    with (run_dir / "trajectory.csv").open() as f:
        rows = list(csv.reader(f))
    rows[25][4] = "120"  # z = 120 m < h_min = 200 m on one sample
    with (bad / "trajectory.csv").open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    p = _companion("check", str(bad), cwd=tmp_path)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "z < h_min" in p.stdout


def test_plot_redraws_the_figures(run_dir: Path, tmp_path):
    for png in (run_dir / "plots").glob("*.png"):
        png.unlink()
    p = _companion("plot", str(run_dir), cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert len(list((run_dir / "plots").glob("*.png"))) == 7


def test_bad_scenario_prints_file_path_reason_without_traceback(tmp_path):
    (tmp_path / "bad.toml").write_text(SMALL.replace("dt_s = 1.0", "dt_s = 1.0\nspeed = 3"))
    p = _companion("sim", "bad.toml", "--out", "run", cwd=tmp_path)
    assert p.returncode == 2
    assert "bad.toml" in p.stderr and "scenario.speed" in p.stderr
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "run").exists()


def test_bad_override_and_missing_run_folder_exit_2(tmp_path):
    (tmp_path / "s.toml").write_text(SMALL)
    p = _companion("sim", "s.toml", "--out", "run", "--set", "limits.v_max_mps", cwd=tmp_path)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "limits.v_max_mps" in p.stderr
    p = _companion("check", "nowhere", cwd=tmp_path)
    assert p.returncode == 2 and "nowhere" in p.stderr and "Traceback" not in p.stderr


def test_live_run_folder_at_telemetry_rate_is_checked(run_dir: Path, tmp_path):
    """A live run has no truth columns, no planning times and per-UAV sample times."""
    live = tmp_path / "live"
    live.mkdir()
    (live / "scenario.toml").write_text((run_dir / "scenario.toml").read_text())
    with (run_dir / "trajectory.csv").open() as f:
        rows = list(csv.reader(f))
    out = [rows[0]]
    for r in rows[1:]:
        r = list(r)
        if r[1] == "uav2":
            r[0] = repr(float(r[0]) - 0.05)  # its telemetry is stamped 50 ms earlier
        r[12] = ""
        out.append(r)
    out[1:] = sorted(out[1:], key=lambda r: float(r[0]))  # uav2's rows come first
    with (live / "trajectory.csv").open("w", newline="") as f:
        csv.writer(f).writerows(out)
    with (run_dir / "target.csv").open() as f:
        trows = list(csv.reader(f))
    with (live / "target.csv").open("w", newline="") as f:
        csv.writer(f).writerows([trows[0]] + [[r[0], "", "", "", *r[4:]] for r in trows[1:]])
    run = runfiles.read_run(live)
    assert list(run.uavs) == ["uav1", "uav2"]  # scenario order, the leader first
    m = run_metrics(run)
    assert m["planning_ms"]["p50"] is None
    assert all(math.isfinite(v) for v in m["spacing_m"]["uav1-uav2"])
    assert _companion("check", str(live), cwd=tmp_path).returncode == 0


def test_pre_run_check_error_stops_the_run(tmp_path):
    """A UAV starting inside an obstacle is a check_scenario error: exit 2, no run."""
    inside = SMALL + """
[[obstacle]]
id = "ball"
shape = "sphere"
center = [0, 0, 600]
radius_m = 200
"""
    (tmp_path / "inside.toml").write_text(inside)
    p = _companion("sim", "inside.toml", "--out", "run", cwd=tmp_path)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "inside.toml" in p.stderr and "uav[0]" in p.stderr
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "run").exists()


def test_pre_run_check_warning_is_printed_and_the_run_goes_on(tmp_path):
    close = SMALL.replace("start = [300, 200, 650]", "start = [50, 0, 600]")
    (tmp_path / "close.toml").write_text(close)
    p = _companion("sim", "close.toml", "--out", "run", "--quiet", "--no-plots",
                   "--duration", "5", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "warning" in p.stderr and "uav[1]" in p.stderr
    assert (tmp_path / "run" / "metrics.json").is_file()
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["samples"] == 6


def test_a_run_folders_scenario_reruns_with_the_papers_planner(run_dir: Path, tmp_path):
    """The written scenario.toml holds every default, the guard's closing of creases too;
    re-run with `--set avoidance.escape_guard=false` it flies the paper's planner (the
    closing, set but inert without the guard, is warned of), and records no guard."""
    written = (run_dir / "scenario.toml").read_text()
    assert "escape_guard = true" in written and "close_creases = true" in written
    p = _companion("sim", str(run_dir / "scenario.toml"), "--out", "paper", "--no-plots",
                   "--set", "avoidance.escape_guard=false", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert "avoidance.close_creases" in p.stderr and "does nothing" in p.stderr
    assert "escape guard" not in p.stdout
    m = json.loads((tmp_path / "paper" / "metrics.json").read_text())
    assert "escape_guard" not in m
    assert "escape guard: on" in _companion("sim", str(run_dir / "scenario.toml"), "--out",
                                            "again", "--no-plots", cwd=tmp_path).stdout
