"""The `sim-vehicle` command as a subprocess: streams, logs, summary, signals, config errors."""

import asyncio
import json
import math
import signal
import sys

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.config import SimConfigError, load_scenario_starts

CMD = [sys.executable, "-m", "sim_vehicle.cli"]
SCENARIO = """
[scenario]
name = "t"
origin = { lat_deg = 47.0, lon_deg = 8.0, alt_m = 400.0 }
[limits]
v0_mps = 40
v_min_mps = 25
[[uav]]
id = "uav1"
start = [0, 0, 1000]
heading_deg = 90
[[uav]]
id = "uav2"
start = [300, 200, 1500]
[target]
position = ["1000 + 20*t", "0", "0"]
"""


async def run(*args, timeout_s=20.0):
    proc = await asyncio.create_subprocess_exec(*CMD, *args, stdout=asyncio.subprocess.PIPE,
                                                stderr=asyncio.subprocess.PIPE)
    async with asyncio.timeout(timeout_s):
        out, err = await proc.communicate()
    return proc.returncode, out.decode(), err.decode()


def test_scenario_starts_are_read_from_the_toml(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    sc = load_scenario_starts(path)
    assert sc.origin == (47.0, 8.0, 400.0)
    assert sc.limits.v0_mps == 40 and sc.limits.v_min_mps == 25 and sc.limits.v_max_mps == 70
    assert [s.position_enu_m for s in sc.starts] == [(0, 0, 1000), (300, 200, 1500)]
    assert sc.starts[0].heading_deg == 90 and sc.starts[0].airborne


def test_scenario_errors_name_file_and_key(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(SCENARIO.replace("v_min_mps = 25", "v_mni_mps = 25"))
    with pytest.raises(SimConfigError, match=r"bad\.toml: limits\.v_mni_mps: unknown key"):
        load_scenario_starts(path)
    path.write_text(SCENARIO.replace("[0, 0, 1000]", '[0, "x", 1000]'))
    with pytest.raises(SimConfigError, match=r"uav\[0\]\.start\[1\]"):
        load_scenario_starts(path)


@pytest.mark.integration
@pytest.mark.timeout(60)
async def test_cli_runs_scenario_vehicles_logs_and_summarises(tmp_path, mav_client):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    log = tmp_path / "log.jsonl"
    gcs = await mav_client()
    proc = await asyncio.create_subprocess_exec(
        *CMD, "--scenario", str(path), "--airframe", "fixed-wing", "--base-port", "0",
        "--api-port", "0", "--gcs-port", str(gcs.port), "--speed-factor", "5",
        "--duration", "15", "--log-jsonl", str(log), "--no-status",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
    try:
        hb1 = await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1,
                                 10)
        await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2, 5)
        assert hb1.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # starts airborne, armed
        assert hb1.type == mavlink.MAV_TYPE_FIXED_WING
        pos = await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT"
                                 and m.get_srcSystem() == 2, 5)
        assert abs(pos.relative_alt / 1000 - 1500) < 5 and abs(pos.alt / 1000 - 1900) < 5
        async with asyncio.timeout(30):
            out, err = await proc.communicate()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert [v["sysid"] for v in summary["vehicles"]] == [1, 2]
    assert summary["mission_time_s"] >= 15.0
    assert all(v["armed"] and not v["crashed"] for v in summary["vehicles"])
    assert all(v["counters"]["frames_out"] > 100 for v in summary["vehicles"])


@pytest.mark.integration
@pytest.mark.timeout(60)
async def test_cli_sigterm_is_a_clean_shutdown_with_summary_and_log(tmp_path, mav_client):
    log = tmp_path / "log.jsonl"
    gcs = await mav_client()
    proc = await asyncio.create_subprocess_exec(
        *CMD, "--count", "2", "--base-port", "0", "--api-port", "0", "--gcs-port",
        str(gcs.port), "--log-jsonl", str(log), "--no-status", stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE)
    try:
        hb = await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 2,
                                10)
        gcs.setpoint(hb.src_port, 2, math.nan, 0.0, 0.0)
        assert await gcs.command(hb.src_port, 2, 31337) == mavlink.MAV_RESULT_UNSUPPORTED
        proc.send_signal(signal.SIGTERM)
        async with asyncio.timeout(10):
            out, err = await proc.communicate()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    assert proc.returncode == 0, err
    summary = json.loads(out)
    assert summary["vehicles"][1]["counters"]["rejected"] == 2
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert records[0]["kind"] == "setpoint" and records[0]["sysid"] == 2
    assert records[0]["v_ned_mps"][0] == "nan" and records[0]["rejected"] == "non-finite velocity"
    assert {"t_s": records[1]["t_s"], "sysid": 2, "kind": "command", "command": 31337,
            "params": [0.0] * 7, "result": mavlink.MAV_RESULT_UNSUPPORTED} == records[1]


@pytest.mark.integration
async def test_cli_config_errors_exit_2_with_a_message(tmp_path):
    rc, out, err = await run("--scenario", str(tmp_path / "missing.toml"))
    assert rc == 2 and "missing.toml" in err and "cannot read" in err and out == ""
    rc, _, err = await run("--home", "91,8,400")
    assert rc == 2 and "--home" in err


def test_fence_only_when_the_scenario_states_altitude_limits(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    assert not load_scenario_starts(path).limits.fence
    path.write_text(SCENARIO.replace("v_min_mps = 25", "v_min_mps = 25\nh_min_m = 150"))
    lim = load_scenario_starts(path).limits
    assert lim.fence and lim.h_min_m == 150 and lim.h_max_m == 3000


def test_limit_flags_override_the_scenario(tmp_path):
    from sim_vehicle.cli import build_parser, configs_from_args

    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    args = build_parser().parse_args(["--scenario", str(path), "--airframe", "fixed-wing",
                                      "--v-max", "60", "--h-max", "2500"])
    cfgs = configs_from_args(args)
    assert len(cfgs) == 2 and all(c.limits.v_max_mps == 60 for c in cfgs)
    assert cfgs[0].limits.v0_mps == 40 and cfgs[0].limits.fence and cfgs[0].limits.h_max_m == 2500
    assert [c.bind_port for c in cfgs] == [14580, 14581]
    assert cfgs[1].remotes == (("127.0.0.1", 14541), ("127.0.0.1", 14550))
    bad = build_parser().parse_args(["--v-min", "80"])
    with pytest.raises(SimConfigError, match="limits"):
        configs_from_args(bad)


def test_park_parks_the_scenarios_airborne_starts_only(tmp_path):
    from sim_vehicle.cli import build_parser, configs_from_args

    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    parse = build_parser().parse_args
    parked = configs_from_args(parse(["--scenario", str(path), "--airframe", "fixed-wing",
                                      "--park"]))
    assert all(c.start.airborne and c.start.parked for c in parked)
    assert not any(c.start.parked for c in configs_from_args(parse(["--scenario", str(path)])))
    # on the ground (no scenario) there is nothing to park: a takeoff starts from rest
    assert not any(c.start.parked for c in configs_from_args(parse(["--park", "--count", "2"])))
