"""Distributed: one `companion run --vehicle` process per airframe, the real broker
(Debian's mosquitto, started here), three emulated vehicles. The constraints hold, and
killing one companion is seen by the others within their timeout and handled (its
vehicle becomes an obstacle at its last track; the others fly on)."""

from __future__ import annotations

import asyncio
import json
import signal
import time
from pathlib import Path

import aiomqtt
import pytest
from brokers import mosquitto_available, start_mosquitto
from livetools import ROOT, companion, free_udp_block, stop, tail, wait

from companion.bus import CommandMsg, StateMsg, Topics, encode
from companion.runtime.launch import start_emulator

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(not mosquitto_available(), reason="mosquitto not installed")]

SPEED = 5.0
DURATION_S = 90.0
KILL_AFTER_S = 40.0  # mission time at which uav3's companion is killed
PEER_TIMEOUT_S = 2.0


def _config(path: Path, bus_port: int, api: int) -> Path:
    vehicles = "\n".join(
        f'[[vehicle]]\nid = "uav{i + 1}"\nurl = "udpin://127.0.0.1:{api + i}"\nsysid = {i + 1}\n'
        for i in range(3))
    path.write_text(f"""
[mission]
scenario = "{ROOT / 'configs' / 'scenarios' / 'paper-6.3.toml'}"
name = "dist"
speed_factor = {SPEED}

[bus]
url = "mqtt://127.0.0.1:{bus_port}"
keepalive_s = 2

[failsafe]
peer_state_timeout_s = {PEER_TIMEOUT_S}

{vehicles}
""")
    return path


async def _last_state_t(bus_port: int, vehicle: str, at_least_s: float, timeout_s: float
                        ) -> float:
    """Mission time of the first state of `vehicle` on the bus at or after `at_least_s`."""
    async with asyncio.timeout(timeout_s):
        async with aiomqtt.Client("127.0.0.1", bus_port) as client:
            await client.subscribe(f"swarm/dist/uav/{vehicle}/state")
            async for msg in client.messages:
                t = json.loads(msg.payload)["t_s"]
                if t >= at_least_s:
                    return float(t)
    raise AssertionError("unreachable")


async def _command(bus_port: int, action: str, t_s: float, vehicles: tuple[str, ...],
                   seq: int) -> None:
    """An operator command on the bus, valid for 60 mission seconds."""
    topics = Topics("dist")
    msg = CommandMsg("operator", seq, t_s, f"{action}-{seq}", action, t_s + 60.0, vehicles)
    async with asyncio.timeout(10):
        async with aiomqtt.Client("127.0.0.1", bus_port) as client:
            await client.publish(topics.name("command"), encode(msg), qos=1)


async def _bad_input(bus_port: int, api: int) -> None:
    """Garbage and spoofed MAVLink to uav1's companion link; bus messages that fail
    their schema or come from the wrong sender on uav1's state topic."""
    import socket

    from pymavlink.dialects.v20 import common as mavlink

    spoofer = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)  # claims to be vehicle 2
    frames = [b"\x00garbage\xff" * 5, b"\xfd\x09\x00\x00", bytes(range(256)),
              mavlink.MAVLink_heartbeat_message(2, 12, 0x81, 6 << 16, 4, 3).pack(spoofer)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for f in frames * 5:
            s.sendto(f, ("127.0.0.1", api))
    topic = Topics("dist").name("state", "uav1")
    good = json.loads(encode(StateMsg("uav1", 10**12, 0.0, (0.0, 0.0, 1000.0),
                                      (50.0, 0.0, 0.0), 0.0, 0.0, "OFFBOARD", True, True,
                                      0.0)))
    async with asyncio.timeout(10):
        async with aiomqtt.Client("127.0.0.1", bus_port) as client:
            for payload in (b"{not json", json.dumps(dict(good, sender="uav3")).encode(),
                            json.dumps(dict(good, v=99)).encode(),
                            json.dumps(dict(good, position_enu_m=[0, "x", 1])).encode()):
                await client.publish(topic, payload)


async def test_three_processes_one_killed(tmp_path: Path) -> None:
    bus_port, stop_broker = start_mosquitto(tmp_path)
    base, api = free_udp_block(3), free_udp_block(3)
    cfg = _config(tmp_path / "field.toml", bus_port, api)
    scenario = ROOT / "configs" / "scenarios" / "paper-6.3.toml"
    emu = start_emulator(scenario, 3, autopilot="px4", airframe="fixed-wing",
                         speed_factor=SPEED, base_port=base, api_port=api, gcs_port=0,
                         log_path=tmp_path / "sim-vehicle.log", duration_s=DURATION_S + 300)
    start_at = time.time()
    procs = {}
    try:
        for vid in ("uav1", "uav2", "uav3"):
            procs[vid] = companion("run", str(cfg), "--vehicle", vid, "--start-at",
                                   repr(start_at), "--duration", str(DURATION_S), "--out",
                                   str(tmp_path / vid), "--quiet", "--no-plots", "-v",
                                   log=tmp_path / f"{vid}.log")
        wall_budget = DURATION_S / SPEED + 60
        t_kill = await _last_state_t(bus_port, "uav3", KILL_AFTER_S, wall_budget)
        procs["uav3"].send_signal(signal.SIGKILL)
        await _command(bus_port, "hold", t_kill, ("uav2",), seq=1)
        await _bad_input(bus_port, api)
        t_resume = await _last_state_t(bus_port, "uav1", t_kill + 5.0, wall_budget)
        await _command(bus_port, "resume", t_resume, ("uav2",), seq=2)
        for vid in ("uav1", "uav2"):
            rc = await asyncio.to_thread(wait, procs[vid], wall_budget)
            assert rc == 0, tail(tmp_path / f"{vid}.log")
    finally:
        for p in procs.values():
            stop(p)
        stop(emu)
        stop_broker()

    for vid in ("uav1", "uav2"):
        metrics = json.loads((tmp_path / vid / "metrics.json").read_text())
        lost = [e for e in metrics["live"]["events"] if e[1] == "lost" and e[2] == "uav3"]
        assert lost, (vid, metrics["live"]["events"], tail(tmp_path / f"{vid}.log"))
        seen_after = lost[0][0] - t_kill
        print(f"{vid}: uav3 killed at t = {t_kill:.1f} s, seen lost {seen_after:.2f} s later")
        # its last state plus the timeout, plus one plan tick and the bus delivery
        assert 0.0 <= seen_after <= PEER_TIMEOUT_S + 1.0
        m = metrics["uav"][vid]
        assert m["min_clearance_m"] >= 100.0, m["violations"][:5]
        assert m["feasible"], m["violations"][:5]
    events = {vid: json.loads((tmp_path / vid / "metrics.json").read_text())["live"]["events"]
              for vid in ("uav1", "uav2")}
    assert [e[1] for e in events["uav2"] if e[1].startswith("command")] == [
        "command hold", "command resume"], events["uav2"]
    assert not any(e[1].startswith("command") for e in events["uav1"]), events["uav1"]
    live1 = json.loads((tmp_path / "uav1" / "metrics.json").read_text())["live"]
    assert live1["uav1"]["bad_frames"] > 0 and live1["uav1"]["spoofed"] > 0, live1["uav1"]
    dropped = json.loads((tmp_path / "uav2" / "metrics.json").read_text())["live"][
        "bus uav2"]["dropped"]
    # each bad bus message dropped and counted by its reason
    assert {"invalid_json", "sender_mismatch", "version", "wrong_type"} <= set(dropped), dropped
    spacing = metrics["spacing_m"]["uav1-uav2"]
    assert 100.0 <= spacing[0] and spacing[1] <= 2000.0, spacing
