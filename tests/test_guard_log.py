"""What a run records of the escape guard (companion/guard_log.py): the accumulation,
and a simulated run's metrics.json "escape_guard" against the planner's own flags."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from companion.guard_log import GuardLog, guard_line
from companion.metrics import run_metrics
from companion.scenario import load_scenario
from companion.sim import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))   # --import-mode=importlib
from worlds import generated_world  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def test_the_log_adds_the_time_each_uav_was_turned_or_gave_way():
    log = GuardLog(["a", "b", "c"])
    log.note({}, ["a", "b", "c"], 0.0, 0.5)                    # no static obstacle: nothing
    log.note({"escape_guard": np.array([True, False, False]),
              "guard_gave_way": np.array([False, True, False])}, ["a", "b", "c"], 1.0, 0.5)
    log.note({"escape_guard": np.array([True, True]),
              "guard_gave_way": np.array([False, False])}, ["a", ""], 2.0, 0.25)  # "" not ours
    s = log.summary()
    assert s["a"] == {"turned_s": 0.75, "gave_way_s": 0.0, "first_turned_t_s": 1.0}
    assert s["b"] == {"turned_s": 0.0, "gave_way_s": 0.5, "first_turned_t_s": None}
    assert s["c"] == {"turned_s": 0.0, "gave_way_s": 0.0, "first_turned_t_s": None}
    line = guard_line(s)
    assert "a turned 0.8 s (first at t = 1 s)" in line and "b turned 0.0 s" in line
    assert "c turned" not in line
    assert guard_line(GuardLog(["a"]).summary()) == "escape guard: on, never changed a command"


def test_a_simulated_run_records_what_the_guard_did():
    """World 2 (rolling off), where the paper's planner enters random8: the guard turns
    UAVs there, and the metrics say which and from when; the same run with the paper's
    planner records nothing; on paper-6.3 the guard never changes a command."""
    sc = generated_world(2, rolling=False)[0]
    m = run_metrics(simulate(sc))
    guard = m["escape_guard"]
    assert set(guard) == set(m["uav"])
    turned = {u: a for u, a in guard.items() if a["turned_s"] > 0}
    assert turned, guard
    for a in turned.values():
        assert 0.0 <= a["first_turned_t_s"] <= sc.duration_s
        assert a["turned_s"] <= sc.duration_s - a["first_turned_t_s"] + sc.dt_s
    paper = generated_world(2, rolling=False, overrides={"avoidance.escape_guard": False})[0]
    assert "escape_guard" not in run_metrics(simulate(paper))
    m63 = run_metrics(simulate(load_scenario(ROOT / "configs" / "scenarios" / "paper-6.3.toml")))
    assert all(a == {"turned_s": 0.0, "gave_way_s": 0.0, "first_turned_t_s": None}
               for a in m63["escape_guard"].values()), m63["escape_guard"]
