"""`companion demo`'s set-up before any vehicle flies: the scenario its emulators are
given, and the warning for an airframe that cannot keep the scenario's limits."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.runtime.launch import _load, airframe_warning, emulator_scenario
from sim_vehicle.config import MULTIROTOR_V_MAX_MPS, load_scenario_starts

ROOT = Path(__file__).resolve().parents[2]
PAPER_63 = ROOT / "configs" / "scenarios" / "paper-6.3.toml"


def test_the_emulators_fly_the_scenario_as_overridden(tmp_path: Path) -> None:
    # `--set limits.v_max_mps=60` once reached the planner only: the emulators read the
    # file and flew up to 70 m/s
    sc = _load(PAPER_63, ["limits.v_max_mps=60", "limits.v_min_mps=35"], 50.0)
    path = emulator_scenario(sc, tmp_path)
    starts = load_scenario_starts(path)
    assert starts.limits.v_max_mps == 60.0 and starts.limits.v_min_mps == 35.0
    assert [s.position_enu_m for s in starts.starts] == [u.start_m for u in sc.uavs]
    assert [s.heading_deg for s in starts.starts] == pytest.approx(
        [u.heading_deg for u in sc.uavs])


def test_a_multirotor_on_fixed_wing_limits_is_warned_of() -> None:
    sc = _load(PAPER_63, [], None)
    assert sc.limits.v_min_mps > MULTIROTOR_V_MAX_MPS
    warning = airframe_warning(sc, "multirotor")
    assert warning is not None and "limits.v_min_mps" in warning and "eq. (3)" in warning
    assert airframe_warning(sc, "fixed-wing") is None
    slow = _load(PAPER_63, [f"limits.v_min_mps={MULTIROTOR_V_MAX_MPS / 2}",
                            "limits.v0_mps=15", "limits.v_max_mps=20"], None)
    assert airframe_warning(slow, "multirotor") is None
