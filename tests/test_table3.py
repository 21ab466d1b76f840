"""`companion table3`: the table's layout, files and errors (a short real run)."""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
import pytest

from companion.errors import CompanionError
from companion.table3 import (
    PAPER,
    ROWS,
    SEED_COLS,
    cells,
    register,
    render_markdown,
    render_seeds,
    row_values,
)

ROOT = Path(__file__).resolve().parents[1]
SC64 = ROOT / "configs" / "scenarios" / "paper-6.4.toml"


def parse(argv):
    ap = argparse.ArgumentParser()
    register(ap.add_subparsers(dest="command"))
    return ap.parse_args(argv)


def fake_result(gs: float) -> dict:
    uav = {"min_clearance_m": 80.0, "min_clearance_by_obstacle_m": {"threat": 120.0},
           "global_smoothness_deg": gs, "local_smoothness_deg": 4.5,
           "gamma_deg": [-10.0, 9.0], "turn_rate_dps": [-20.0, 19.0],
           "speed_h_mps": [31.0, 69.0]}
    return {"metrics": {"uav": {"uav2": uav}, "feasible": True},
            "tp_ms": np.array([0.5, 1.0, 12.0]), "tp_search_ms": np.array([1.0, 12.0])}


def test_markdown_has_every_row_with_ours_beside_the_papers():
    results = {n: row_values(fake_result(30.0 - n), "uav2", "threat") for n in (1, 3, 5, 7)}
    text = render_markdown("paper-6.4", "uav2", results)
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    assert len(lines) == 1 + len(ROWS)
    assert "N=5 ours | N=5 paper" in lines[0]
    gs_row = next(ln for ln in lines if ln.startswith("| GS"))
    assert "25.0" in gs_row and str(PAPER[5]["gs"]) in gs_row
    threat_row = next(ln for ln in lines if ln.startswith("| min d_UAV-threat"))
    assert "120.0" in threat_row  # the threat's own clearance, not the minimum over all
    assert len(cells(results[5], PAPER[5])) == len(ROWS)


def test_missing_threat_falls_back_to_the_minimum_clearance():
    v = row_values(fake_result(20.0), "uav2", "no-such-threat")
    assert v["min_d_m"] == 80.0


def test_seed_section_lists_every_run_and_the_mean_over_seeds():
    per_seed = {(sd, n): row_values(fake_result(30.0 - n + sd), "uav2", "threat")
                for sd in (0, 1) for n in (1, 5)}
    per_seed[(1, 5)]["feasible"] = False
    text = render_seeds("uav2", per_seed)
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert rows[0] == "| " + " | ".join(SEED_COLS) + " |"
    assert len(rows) == 1 + 4 + 1 + 2           # header, 4 runs, summary header, 2 N
    n5 = next(r for r in rows if r.startswith("| 5 |"))
    # GS 25 and 26: mean 25.5, standard error (s.d. 0.707) / √2 = 0.5
    assert "1/2" in n5 and "25.5 ± 0.5 / 25.5 [25.0, 26.0]" in n5
    one = render_seeds("uav2", {(0, 5): per_seed[(0, 5)]})   # one seed: no standard error
    assert "±" not in next(r for r in one.splitlines() if r.startswith("| 5 |"))


def test_bad_seeds_are_a_clear_error(tmp_path):
    args = parse(["table3", str(SC64), "--out", str(tmp_path), "--seeds", "0,x", "--quiet"])
    with pytest.raises(CompanionError, match="--seeds"):
        args.func(args)


def test_unknown_uav_is_a_clear_error(tmp_path):
    args = parse(["table3", str(SC64), "--out", str(tmp_path), "--uav", "uav9", "--quiet"])
    with pytest.raises(CompanionError, match="uav9"):
        args.func(args)


@pytest.mark.slow
def test_short_run_writes_markdown_csv_and_run_folders(tmp_path):
    doc = tmp_path / "doc" / "table3.md"
    args = parse(["table3", str(SC64), "--out", str(tmp_path / "t3"), "--horizons", "1,3",
                  "--duration", "40", "--doc", str(doc), "--seeds", "0,1", "--quiet"])
    assert args.func(args) == 0
    out = tmp_path / "t3"
    for n in (1, 3):
        assert (out / f"N{n}" / "trajectory.csv").is_file()
        assert (out / f"N{n}" / "metrics.json").is_file()
        assert (out / "seed1" / f"N{n}" / "metrics.json").is_file()
    assert (out / "paths_one_step_vs_rolling.png").stat().st_size > 10_000
    md = (out / "table3.md").read_text()
    assert "Over rolling-search seeds 0, 1" in md
    seed_rows = list(csv.reader((out / "table3_seeds.csv").open()))
    assert [r[:2] for r in seed_rows[1:]] == [["0", "1"], ["1", "1"], ["0", "3"], ["1", "3"]]
    assert doc.read_text() == md
    rows = list(csv.reader((out / "table3.csv").open()))
    assert rows[0] == ["performance", "uav", "N=1 ours", "N=1 paper", "N=3 ours", "N=3 paper"]
    assert [r[0] for r in rows[1:]] == list(ROWS)


def test_rolling_overrides_are_typed_and_bad_ones_are_clear_errors():
    from companion.table3 import parse_rolling

    got = parse_rolling(["speed_scale_range=0.8,1.2", "w_near_limits=1", "blockwise=false",
                         "margin_soft=2.5"])
    assert got == {"speed_scale_range": (0.8, 1.2), "w_near_limits": 1,
                   "blockwise": False, "margin_soft": 2.5}
    assert parse_rolling(None) == {}
    for bad, why in (("no_such_field=1", "KEY=VALUE"), ("w_near_limits", "KEY=VALUE"),
                     ("w_near_limits=abc", "not a number"), ("seed=3", "KEY=VALUE")):
        with pytest.raises(CompanionError, match=why):
            parse_rolling([bad])


def test_scenario_overrides_reach_every_run(tmp_path):
    """--set KEY.PATH=VALUE changes the scenario of every run (here the speed limit)."""
    args = parse(["table3", str(SC64), "--out", str(tmp_path / "t3"), "--horizons", "1",
                  "--duration", "30", "--set", "limits.v_max_mps=60", "--quiet"])
    assert args.func(args) == 0
    rows = {r[0]: r for r in csv.reader((tmp_path / "t3" / "table3.csv").open())}
    v_lo, v_hi = (float(x) for x in rows["v (m/s)"][2].strip("[]").split(","))
    assert v_hi <= 60.0 + 1e-6        # 69.8 m/s in these 30 s without the override
    md = (tmp_path / "t3" / "table3.md").read_text()
    assert "Scenario overrides: `limits.v_max_mps=60`" in md


def test_bad_scenario_override_names_the_key(tmp_path):
    from companion.errors import ScenarioError

    for bad in ("limits.v_max_mps", "limits.no_such_key=3"):
        args = parse(["table3", str(SC64), "--out", str(tmp_path), "--set", bad, "--quiet"])
        with pytest.raises(ScenarioError, match=bad.split("=")[0].split(".")[-1]):
            args.func(args)
