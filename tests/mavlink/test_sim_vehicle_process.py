"""Three fixed-wing PX4 vehicles from `sim-vehicle` in its own process (as `companion
demo` runs it) at 10x: PX4's port convention (the vehicles send to 14540+i-style
consecutive ports where the links listen with udpin), bring-up of the airborne team,
and every one-second mission window at >= 10 setpoints per vehicle, measured from the
emulator's own JSONL log of what it received."""

import asyncio
import contextlib
import json
import signal
import socket
import sys
from collections import Counter

import pytest

from companion.mavlink import (
    Geodetic,
    MissionClock,
    SetpointStreamer,
    VecEnu,
    VehicleLink,
    bring_up,
    dialect_for,
    running,
)

pytest.importorskip("sim_vehicle.cli")
pytestmark = pytest.mark.integration
K = 10.0
N = 3
SCENARIO = "configs/scenarios/paper-6.3.toml"


def consecutive_udp_ports(n: int) -> int:
    """A base port with n free consecutive UDP ports on 127.0.0.1 (bounded tries)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + n > 65535:
            continue
        socks = []
        try:
            for i in range(n):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(t)
                t.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise RuntimeError("no consecutive free UDP ports")


async def test_demo_shaped_run_at_10x(tmp_path):
    from companion.scenario import load_scenario

    sc = load_scenario(SCENARIO)
    origin = Geodetic(sc.origin.lat_deg, sc.origin.lon_deg, sc.origin.alt_m)
    api = consecutive_udp_ports(N)
    log = tmp_path / "vehicles.jsonl"
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "sim_vehicle.cli", "--count", str(N), "--autopilot", "px4",
        "--airframe", "fixed-wing", "--scenario", SCENARIO, "--speed-factor", str(K),
        "--base-port", "0", "--api-port", str(api), "--gcs-port", "0",
        "--bind-host", "127.0.0.1", "--no-status", "--log-jsonl", str(log),
        "--duration", "120", stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    clock = MissionClock(K)
    try:
        async with contextlib.AsyncExitStack() as stack:
            links = [await stack.enter_async_context(running(VehicleLink(
                f"udpin://127.0.0.1:{api + i}", vehicle_sysid=i + 1,
                dialect=dialect_for("px4"), origin=origin, clock=clock)))
                for i in range(N)]
            results = await asyncio.gather(*(bring_up(link) for link in links))
            assert [r.path for r in results] == ["takeover"] * N
            t_start = clock.now()
            streamers = [SetpointStreamer(link) for link in links]
            tasks = [asyncio.create_task(s.run()) for s in streamers]
            for _ in range(10):  # a 1 Hz planner for 10 mission seconds
                for s in streamers:
                    s.submit(VecEnu(0.0, 50.0, 0.0), valid_for_s=1.5)
                await clock.sleep(1.0)
            for t in tasks:
                t.cancel()
            assert all(link.telemetry.mode == "OFFBOARD" for link in links)
            assert all(link.telemetry.velocity_enu_mps.north > 45.0 for link in links)
            assert clock.now() - t_start >= 10.0
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = await asyncio.wait_for(proc.communicate(), 20)
    summary = json.loads(out)
    assert all(v["counters"]["setpoints_rejected"] == 0 for v in summary["vehicles"])
    times: dict[int, list[float]] = {}
    for line in log.read_text().splitlines():
        rec = json.loads(line)
        if rec.get("kind") == "setpoint":
            times.setdefault(rec["sysid"], []).append(rec["t_s"])
    assert set(times) == {1, 2, 3}
    for sysid, ts in times.items():
        # every whole mission second of the streaming phase (after the pre-stream)
        windows = Counter(int(t) for t in ts)
        full = sorted(windows)[2:-1]  # drop partial first/last seconds and the pre-stream
        assert len(full) >= 7, (sysid, windows)
        assert min(windows[w] for w in full) >= 10, (sysid, windows)
        print(f"sys{sysid} setpoints per mission second: {[windows[w] for w in full]}")
