"""Section 6.2's trap (Fig. 14): IFDS and one-step IIFDS with fixed θ = 0 get pushed
through the five overlapping spheres; rolling IIFDS (N = 5) escapes, reaches the goal
with clearance ≥ buffer everywhere, on every seed tried and on a shifted/rotated trap
with a moved goal; θ of the back-wall sphere turns towards π/2 while the UAV is in front
of it."""

from __future__ import annotations

import math
import re
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from companion.plots_rolling import (
    approach_mask,
    plot_trap,
    trap_obstacle,
    trap_runs,
    trap_summary,
)
from companion.scenario import load_scenario

pytestmark = pytest.mark.slow

TRAP = Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "paper-6.2-trap.toml"


def moved_trap(tmp: Path, rot_deg: float, shift_m: tuple[float, float],
               goal_m: tuple[float, float, float]) -> Path:
    """The trap's spheres rotated by rot_deg about (2000, 2000) and shifted; goal moved."""
    a = math.radians(rot_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    f = np.array([2000.0, 2000.0])

    def centre(m: re.Match) -> str:
        x, y, z = (float(v) for v in m.group(1).split(","))
        xy = rot @ (np.array([x, y]) - f) + f + np.array(shift_m)
        return f"center = [{xy[0]:.1f}, {xy[1]:.1f}, {z}]"

    text = re.sub(r"^center = \[([^\]]*)\]", centre, TRAP.read_text(), flags=re.M)
    goal = "position = [{}, {}, {}]".format(*goal_m)
    text = re.sub(r"^position = \[[^\]]*\]", goal, text, flags=re.M)
    path = tmp / "trap-moved.toml"
    path.write_text(text)
    return path


@cache
def _runs(path: str, seed: int, labels: tuple[str, ...]):
    sc = load_scenario(path)
    runs = trap_runs(sc, seed=seed, labels=labels)
    return sc, runs, trap_summary(sc, runs)


def _buffer(sc) -> float:
    return float(sc.avoidance.buffer_m)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_rolling_iifds_escapes_the_trap_on_every_seed(seed):
    sc, runs, s = _runs(str(TRAP), seed, ("rolling IIFDS",))
    r = s["rolling IIFDS"]
    assert r["reached"], r
    assert r["min_clearance_m"] >= _buffer(sc), r
    assert r["feasible"], r   # eq. (3) at every sample too


def test_ifds_and_fixed_theta_iifds_do_not_escape():
    sc, runs, s = _runs(str(TRAP), 0, ("IFDS", "IIFDS θ=0"))
    for label in ("IFDS", "IIFDS θ=0"):
        assert not s[label]["escaped"], (label, s[label])
        assert s[label]["min_clearance_m"] < _buffer(sc), (label, s[label])


def test_theta_of_the_back_wall_turns_towards_pi_over_2_in_front_of_it():
    sc, runs, _ = _runs(str(TRAP), 0, ("rolling IIFDS",))
    oid = trap_obstacle(sc)
    assert oid == "trap3"
    roll = runs["rolling IIFDS"]
    th = np.array(roll.theta_rad[oid])
    # in front of the back wall: within 1.5 km of its surface, before flying over it
    front = approach_mask(sc, roll, oid)
    assert front.sum() >= 10
    mean = math.atan2(np.sin(th[front]).mean(), np.cos(th[front]).mean())
    assert abs(mean - math.pi / 2) < math.pi / 4, mean     # default θ = 0 is π/2 away


@pytest.mark.parametrize("rot_deg, shift_m, goal_m, seed", [
    (20.0, (0.0, 0.0), (4000, 4000, 500), 0),
    (-25.0, (250.0, -250.0), (4000, 4000, 500), 1),
    (0.0, (-300.0, -300.0), (4600, 3400, 700), 2),
])
def test_rolling_escapes_a_moved_trap(tmp_path, rot_deg, shift_m, goal_m, seed):
    path = moved_trap(tmp_path, rot_deg, shift_m, goal_m)
    sc = load_scenario(path)
    runs = trap_runs(sc, seed=seed)
    s = trap_summary(sc, runs)
    assert s["rolling IIFDS"]["escaped"], s["rolling IIFDS"]
    assert s["rolling IIFDS"]["min_clearance_m"] >= _buffer(sc)
    assert not s["IFDS"]["escaped"], s["IFDS"]


def test_figure_14_is_written(tmp_path):
    sc, runs, _ = _runs(str(TRAP), 0, ("IFDS", "IIFDS θ=0"))
    sc, roll, _ = _runs(str(TRAP), 0, ("rolling IIFDS",))
    png = plot_trap(sc, {**runs, **roll}, tmp_path / "fig14.png")
    assert png.stat().st_size > 10_000


def test_trap_subcommand_writes_summary_theta_and_figure(tmp_path, capsys):
    import argparse
    import json

    from companion.plots_rolling import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(["trap", str(TRAP), "--out", str(tmp_path)])
    assert args.func(args) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["rolling IIFDS"]["escaped"] and not summary["IFDS"]["escaped"]
    theta = json.loads((tmp_path / "theta.json").read_text())
    assert len(theta["theta_rad"]["trap3"]) == len(theta["t_s"]) > 100
    assert (tmp_path / "fig14_trap.png").stat().st_size > 10_000
    assert "rolling IIFDS  escaped=True" in capsys.readouterr().out
