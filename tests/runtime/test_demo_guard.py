"""`companion demo` with the escape guard live: the guard models the emulators' lag,
acceleration limit and latency (companion/planner/escape_lagged.py, run config
`[response]`), and with it five lagging PX4 emulators keep every static obstacle's
buffer through a field whose models overlap (generated world 59, rolling off), in real
time, and the team keeps its spacing there. (With the instant escapes of the headless
model the same flight went up to 263 m inside a cylinder: docs/runtime.md, "Known
limits".)"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from livetools import companion, free_udp_block, tail, wait

from companion.scenario.writer import scenario_to_toml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # --import-mode=importlib
from worlds import generated_world  # noqa: E402

pytestmark = [pytest.mark.integration, pytest.mark.slow]

# the team meets the field from t ≈ 13 s; without the guard uav4 and uav5 dipped 2.6 m
# into random6's buffer at t ≈ 22 and 31 s (measured, one run)
DURATION_S = 60.0


def test_the_guard_live_keeps_the_static_buffers_of_world_59(tmp_path: Path) -> None:
    sc, _, _ = generated_world(59, rolling=False)
    scenario = tmp_path / "world59.toml"
    scenario.write_text(scenario_to_toml(sc))
    out = tmp_path / "demo"
    base, api = free_udp_block(5), free_udp_block(5)
    proc = companion("demo", "--scenario", str(scenario), "--duration", str(DURATION_S),
                     "--speed-factor", "1", "--set", "avoidance.escape_guard=true",
                     "--out", str(out), "--quiet", "--no-plots", "--base-port", str(base),
                     "--api-port", str(api), "--gcs-port", "0", log=tmp_path / "demo.log")
    rc = wait(proc, DURATION_S + 120)
    assert rc == 0, tail(tmp_path / "demo.log") + "\n" + tail(out / "sim-vehicle.log")
    metrics = json.loads((out / "metrics.json").read_text())
    static = [o.id for o in sc.obstacles if o.motion.is_static]
    assert len(static) >= 4
    for uid, m in metrics["uav"].items():
        near = {k: m["min_clearance_by_obstacle_m"][k] for k in static}
        assert min(near.values()) >= sc.avoidance.buffer_m, (uid, near)
    # the guard keeps the team's spacing too (avoidance.guard_spacing, on with the guard):
    # measured 101.5 and 102.3 m least spacing in two runs of these 60 s, against 69.9 m with
    # guard_spacing = false (uav4–uav5 at t ≈ 31.6 s); asserted with a tenth of d_safe
    # for the live timing's spread
    d_safe = sc.cooperation.d_safe_m
    least = min(lo for lo, _ in metrics["spacing_m"].values())
    assert least >= 0.9 * d_safe, (least, metrics["spacing_violations"])
    # and the run says what the guard did (companion/guard_log.py): world 59's seam
    guard = metrics["escape_guard"]
    assert set(guard) == set(metrics["uav"])
    assert max(a["turned_s"] for a in guard.values()) > 0.0, guard
    live = metrics["live"]
    assert not [e for e in live["events"] if e[1].startswith("mode ")], live["events"]
    assert "lost" not in (tmp_path / "demo.log").read_text()
