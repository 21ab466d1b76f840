"""Integration over real loopback UDP: limits from telemetry, failsafes in mission time,
several vehicles on one GCS port, addressing, and bad input."""

import asyncio
import math
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.config import Limits, StartState, VehicleConfig, create_vehicle_configs
from sim_vehicle.fleet import VehicleSet
from sim_vehicle.personality import Mode

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]
PX4_OFFBOARD = 6 << 16
PX4_HOLD = 4 << 16 | 3 << 24


def airborne(autopilot="px4", airframe="multirotor", z=20.0, remotes=(), heading_deg=0.0):
    return VehicleConfig(index=0, autopilot=autopilot, airframe=airframe, bind_port=0,
                         remotes=remotes,
                         start=StartState((0.0, 0.0, z), heading_deg, airborne=True))


async def stream(client, fleet, ned, mission_s, every_s, timeout_s=20.0):
    """Stream a setpoint every `every_s` wall s for `mission_s` of the vehicle's mission time."""
    port, end = fleet.vehicles[0].port, fleet.now_s + mission_s
    async with asyncio.timeout(timeout_s):
        while fleet.now_s < end:
            client.setpoint(port, 1, *ned)
            await asyncio.sleep(every_s)


async def enter_offboard(client, port, autopilot="px4"):
    client.setpoint(port, 1, 0.0, 0.0, 0.0)
    mode = (1, 6, 0) if autopilot == "px4" else (1, 4)
    assert await client.command(port, 1, 176, *mode) == mavlink.MAV_RESULT_ACCEPTED


async def set_param(client, port, name: bytes, value: float):
    start = len(client.messages)
    client.send(client.mav.param_set_encode(1, 1, name, value, mavlink.MAV_PARAM_TYPE_REAL32), port)
    await client.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name.decode(),
                          3, start)


async def test_fixed_wing_limits_seen_in_its_own_telemetry(mav_client):
    client = await mav_client()
    cfg = airborne(airframe="fixed-wing", z=1000.0, remotes=(("127.0.0.1", client.port),))
    async with VehicleSet([cfg], speed_factor=10) as fleet:
        port = fleet.vehicles[0].port
        await set_param(client, port, b"COM_OF_LOSS_T", 30.0)  # tolerate a loaded test machine
        assert await client.command(port, 1, 511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000) == 0
        await enter_offboard(client, port)
        omega = math.radians(Limits().omega_max_dps)
        await stream(client, fleet, (0.0, 50.0, 0.0), 15.0, 0.02)  # settle flying east
        # 180 deg reversal: heading east -> west at 50 m/s
        start = len(client.messages)
        await stream(client, fleet, (0.0, -50.0, 0.0), 12.0, 0.02)
        att = [(m.time_boot_ms / 1000.0, m.yaw) for m in client.messages[start:]
               if m.get_type() == "ATTITUDE"]
        t = np.array([a[0] for a in att])
        yaw = np.unwrap([a[1] for a in att])
        # never faster than ω_max: each time_boot_ms is truncated to the ms, so over a
        # sample interval Δt the vehicle may have turned for up to Δt + 1 ms
        assert np.all(np.abs(np.diff(yaw)) <= omega * (np.diff(t) + 1e-3) + 1e-6)
        east, west = math.pi / 2, -math.pi / 2  # NED yaw
        # settled east (within 1°: a loaded machine delivers the setpoints in bursts)
        offset = abs(math.remainder(yaw[0] - east, 2 * math.pi))
        assert offset < 0.02, "not settled east"
        moving = np.nonzero(np.abs(yaw - yaw[0]) > 1e-4)[0]
        done = np.nonzero(np.abs(np.remainder(yaw - west + math.pi, 2 * math.pi) - math.pi)
                          < 1e-3)[0]
        assert moving.size and done.size, f"no reversal: yaw {yaw[:3]} ... {yaw[-3:]}"
        # from the first sample that moved (at most one 20 ms sample after the start)
        assert t[done[0]] - t[moving[0]] >= (math.pi - offset) / omega - 0.02

        start = len(client.messages)  # speed below v_min yields v_min
        await stream(client, fleet, (0.0, -10.0, 0.0), 10.0, 0.02)
        hud = [m.groundspeed for m in client.messages[start:] if m.get_type() == "VFR_HUD"]
        assert min(hud) >= 30.0 - 1e-3 and hud[-1] == pytest.approx(30.0, abs=0.05)

        start = len(client.messages)  # climb steeper than gamma_max yields gamma_max
        await stream(client, fleet, (0.0, -30.0, -60.0), 6.0, 0.02)
        pitch = [m.pitch for m in client.messages[start:] if m.get_type() == "ATTITUDE"]
        gmax = math.radians(Limits().gamma_max_deg)
        assert max(pitch) <= gmax + 1e-5 and pitch[-1] == pytest.approx(gmax, abs=1e-3)


@pytest.mark.parametrize("speed_factor", [1.0, 10.0])
async def test_px4_offboard_loss_holds_within_com_of_loss_t(mav_client, speed_factor):
    client = await mav_client()
    async with VehicleSet([airborne(remotes=(("127.0.0.1", client.port),))],
                          speed_factor=speed_factor, max_lag_s=0.2) as fleet:
        port, ap = fleet.vehicles[0].port, fleet.vehicles[0].autopilot
        await enter_offboard(client, port)
        await stream(client, fleet, (1.0, 0.0, 0.0), 1.0, 0.1 / speed_factor)
        stopped_wall = time.monotonic()
        start = len(client.messages)
        hb = await client.wait_for(lambda m: m.get_type() == "HEARTBEAT"
                                   and m.custom_mode == PX4_HOLD, 5, start)
        assert hb.get_srcSystem() == 1
        elapsed_wall = time.monotonic() - stopped_wall  # mission time, not wall time, counts
        assert elapsed_wall >= 0.5 / speed_factor
        assert speed_factor == 1.0 or elapsed_wall < 0.8
        lost_after = ap.mode_changed_s - ap.setpoint_s
        assert 1.0 < lost_after <= 1.0 + fleet.dt_s + 1e-9
        assert ap.mode == Mode.HOLD and ap.failsafe == "offboard loss"


@pytest.mark.parametrize("speed_factor", [1.0, 10.0])
async def test_ardupilot_guided_stops_after_guid_timeout(mav_client, speed_factor):
    client = await mav_client()
    async with VehicleSet([airborne("ardupilot", remotes=(("127.0.0.1", client.port),))],
                          speed_factor=speed_factor, max_lag_s=0.2) as fleet:
        port, ap = fleet.vehicles[0].port, fleet.vehicles[0].autopilot
        await enter_offboard(client, port, "ardupilot")
        await stream(client, fleet, (2.0, 0.0, 0.0), 1.0, 0.1 / speed_factor)
        start = len(client.messages)
        await client.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "timeout" in m.text,
                              10, start)
        stopped = await client.wait_for(
            lambda m: m.get_type() == "LOCAL_POSITION_NED" and math.hypot(m.vx, m.vy) < 0.05,
            10, start)
        after = [m for m in client.messages[client.messages.index(stopped):]
                 if m.get_type() == "HEARTBEAT"]
        await client.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5, len(client.messages))
        assert all(m.custom_mode == 4 for m in after + client.messages[-1:]
                   if m.get_type() == "HEARTBEAT")  # still GUIDED
        assert 3.0 < ap.guided_stop_s - ap.setpoint_s <= 3.0 + fleet.dt_s + 1e-9


async def test_gcs_sees_every_sysid_and_addressing_is_respected(mav_client):
    gcs = await mav_client()
    cfgs = create_vehicle_configs(3, base_port=0, api_port=None, gcs_port=gcs.port,
                                  bind_host="127.0.0.1")
    async with VehicleSet(cfgs, speed_factor=2) as fleet:
        seen = set()
        async with asyncio.timeout(5):
            while seen != {1, 2, 3}:
                hb = await gcs.wait_for(lambda m: m.get_type() == "HEARTBEAT"
                                        and m.get_srcSystem() not in seen, 5)
                seen.add(hb.get_srcSystem())
        v1, v2, v3 = fleet.vehicles
        # addressed to vehicle 2 but sent to vehicle 1's port: vehicle 1 ignores it
        gcs.send(gcs.mav.command_long_encode(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), v1.port)
        assert await gcs.command(v2.port, 2, 400, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert await gcs.command(v2.port, 2, 22, 0, 0, 0, math.nan, math.nan, math.nan,
                                 488.0 + 3.0) == 0
        await gcs.wait_for(lambda m: m.get_type() == "GLOBAL_POSITION_INT"
                           and m.get_srcSystem() == 2 and m.relative_alt > 2500, 10)
        await enter_offboard_for(gcs, v2.port, 2)
        for _ in range(10):
            gcs.setpoint(v2.port, 2, 2.0, 0.0, 0.0)
            await asyncio.sleep(0.05)
        assert v1.counters.foreign >= 1
        for v in (v1, v3):
            assert not v.autopilot.armed and v.autopilot.state.on_ground
            assert v.autopilot.state.z_m == 0.0 and v.autopilot.state.v_mps == 0.0
        assert v2.autopilot.armed and v2.autopilot.state.z_m > 2.5


async def enter_offboard_for(client, port, sysid):
    client.setpoint(port, sysid, 0.0, 0.0, 0.0)
    assert await client.command(port, sysid, 176, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED


def unknown_msgid_frame() -> bytes:
    payload = b"\x01\x02\x03"
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 245, 191, 0xBCDE, 0x0A)
    return header + payload + b"\x00\x00"


async def test_bad_input_never_crashes_or_moves_and_is_counted(mav_client):
    client = await mav_client()
    async with VehicleSet([airborne(remotes=(("127.0.0.1", client.port),))],
                          speed_factor=2) as fleet:
        v = fleet.vehicles[0]
        port, ap, c = v.port, v.autopilot, v.counters
        await client.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5)
        x0, y0, z0 = ap.state.position_enu_m
        rng = np.random.default_rng(42)
        for _ in range(200):
            client.send_raw(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8)
                            .tobytes(), port)
        arm = client.mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
        good = arm.pack(client.mav)  # a force-disarm: would drop the vehicle if accepted
        client.send_raw(good[: len(good) // 2], port)  # truncated
        client.send_raw(good[:-1] + bytes([good[-1] ^ 0xFF]), port)  # bad CRC
        client.send_raw(unknown_msgid_frame(), port)
        bad_sp = [((math.nan, 0, 0), 0x0DC7), ((0, math.inf, 0), 0x0DC7),
                  ((0, 0, -math.inf), 0x0DC7), ((5, 0, 0), 0x0000), ((5, 0, 0), 0xFFFF)]
        for (n, e, d), mask in bad_sp:
            client.setpoint(port, 1, n, e, d, mask=mask)
        # MAVLink 1 in: counted and answered
        start = len(client.messages)
        req = client.mav.command_long_encode(1, 1, 512, 0, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                             0, 0, 0, 0, 0, 0)
        client.send_raw(req.pack(client.mav, force_mavlink1=True), port)
        await client.wait_for(lambda m: m.get_type() == "AUTOPILOT_VERSION", 5, start)
        start = len(client.messages)
        await client.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5, start)  # still alive
        await client.wait_for(lambda m: m.get_type() == "ATTITUDE", 5, start)
        assert c.malformed >= 202 and c.unknown >= 1 and c.mavlink1_in == 1
        assert c.setpoints_rejected == len(bad_sp) and c.setpoints == 0
        assert v.handler_errors == 0 and ap.armed and not ap.state.crashed
        assert math.dist(ap.state.position_enu_m, (x0, y0, z0)) < 0.05


def sign(client, key: bytes, link_id: int) -> None:
    s = client.mav.signing
    s.secret_key, s.sign_outgoing, s.link_id = key, True, link_id
    s.timestamp = int((time.time() - 1420070400) * 100_000)


async def test_signing_required_drops_unsigned_and_wrongly_signed_commands(mav_client):
    key = bytes(range(32))
    plain, wrong, good = await mav_client(), await mav_client(), await mav_client()
    sign(wrong, bytes(32), 1)
    sign(good, key, 2)  # its own stream: pymavlink keys replay protection on the link id
    cfg = VehicleConfig(index=0, bind_port=0, bind_host="127.0.0.1",
                        remotes=tuple(("127.0.0.1", c.port) for c in (plain, wrong, good)))
    async with VehicleSet([cfg], signing_key=key) as fleet:
        v = fleet.vehicles[0]
        hb = await plain.wait_for(lambda m: m.get_type() == "HEARTBEAT", 5)
        assert hb.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED  # the vehicle signs its frames
        for client in (plain, wrong):
            client.send(client.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), v.port)
        await plain.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "signed" in m.text, 5)
        assert v.counters.unsigned_dropped == 2 and not v.autopilot.armed
        assert await good.command(v.port, 1, 400, 1) == mavlink.MAV_RESULT_ACCEPTED
        assert v.autopilot.armed


async def test_serial_link_over_a_pty():
    import os
    import tty

    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    cfg = VehicleConfig(index=0, serial=f"{os.ttyname(slave)}:57600")
    client = mavlink.MAVLink(None, 245, 191)
    parser = mavlink.MAVLink(None, 0, 0)
    got: list = []
    loop = asyncio.get_running_loop()
    arrived = asyncio.Event()

    def readable():
        for m in parser.parse_buffer(os.read(master, 4096)) or []:
            got.append(m)
        arrived.set()

    loop.add_reader(master, readable)
    try:
        async with VehicleSet([cfg], speed_factor=2) as fleet:
            async with asyncio.timeout(5):
                while not any(m.get_type() == "HEARTBEAT" for m in got):
                    arrived.clear()
                    await arrived.wait()
            frame = client.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(client)
            os.write(master, frame[:7])  # a frame split across reads is reassembled
            await asyncio.sleep(0.01)
            os.write(master, frame[7:])
            async with asyncio.timeout(5):
                while not any(m.get_type() == "COMMAND_ACK" for m in got):
                    arrived.clear()
                    await arrived.wait()
            ack = next(m for m in got if m.get_type() == "COMMAND_ACK")
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and fleet.vehicles[0].autopilot.armed
            assert fleet.vehicles[0].counters.malformed == 0
    finally:
        loop.remove_reader(master)
        os.close(master)
        os.close(slave)


async def test_answers_a_peer_that_talks_to_it_and_forgets_it_when_silent(mav_client):
    peer = await mav_client()
    async with VehicleSet([VehicleConfig(index=0, bind_host="127.0.0.1")],
                          speed_factor=10, peer_timeout_s=10.0) as fleet:
        v = fleet.vehicles[0]
        peer.send(peer.mav.heartbeat_encode(6, 8, 0, 0, 0, 3), v.port)
        await peer.wait_for(lambda m: m.get_type() == "ATTITUDE", 5)
        assert list(v.endpoint.peers) == [("127.0.0.1", peer.port)]
        await fleet.wait_mission_time(fleet.now_s + 12.0, timeout_s=10)
        assert v.endpoint.peers == {}
        await fleet.wait_mission_time(fleet.now_s + 1.0, timeout_s=10)  # drain datagrams in flight
        n = len(peer.messages)
        await fleet.wait_mission_time(fleet.now_s + 2.0, timeout_s=10)
        assert len(peer.messages) == n  # nothing more is sent to a forgotten peer


async def test_a_stalled_loop_is_caught_up_or_dropped_when_asked():
    for max_lag, caught_up in ((None, True), (0.1, False)):
        async with VehicleSet([VehicleConfig(index=0, bind_host="127.0.0.1")],
                              speed_factor=10, max_lag_s=max_lag) as fleet:
            await fleet.wait_mission_time(0.5, timeout_s=5)
            time.sleep(0.2)  # a deliberate 2 s (mission) stall of the event loop
            t = fleet.now_s
            await fleet.wait_mission_time(t + 0.02, timeout_s=5)
            summary = fleet.summary()
            if caught_up:  # every tick is stepped: the 2 s are flown, in catch-up batches
                assert summary["dropped_mission_s"] == 0.0
                await fleet.wait_mission_time(t + 2.0, timeout_s=5)
            else:
                assert summary["dropped_mission_s"] >= 1.5
                assert fleet.now_s - t < 0.5  # no physics jump after the stall
                assert fleet.mission_clock_s() - fleet.now_s < 0.5


async def test_link_faults_silence_and_loss_are_a_wrapper(mav_client):
    from sim_vehicle.faults import LinkFaults

    client = await mav_client()
    async with VehicleSet([VehicleConfig(index=0, bind_host="127.0.0.1",
                                         remotes=(("127.0.0.1", client.port),))],
                          speed_factor=5) as fleet:
        v = fleet.vehicles[0]
        await client.wait_for(lambda m: m.get_type() == "ATTITUDE", 5)
        v.set_faults(LinkFaults(silent=True))
        await fleet.wait_mission_time(fleet.now_s + 0.5, timeout_s=5)  # drain in-flight
        n = len(client.messages)
        client.send(client.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), v.port)
        await fleet.wait_mission_time(fleet.now_s + 2.0, timeout_s=5)
        assert len(client.messages) == n and not v.autopilot.armed  # nothing in, nothing out
        assert v.endpoint.dropped_in == 1 and v.endpoint.dropped_out > 10
        v.set_faults(LinkFaults(drop_out=0.5), seed=3)
        n = len(client.messages)
        await fleet.wait_mission_time(fleet.now_s + 4.0, timeout_s=5)
        await fleet.wait_mission_time(fleet.now_s + 0.5, timeout_s=5)  # drain in-flight
        sent, lost = len(client.messages) - n, v.endpoint.dropped_out
        assert 0.3 < lost / (sent + lost) < 0.7
        v.set_faults(None)
        assert await client.command(v.port, 1, 400, 1) == mavlink.MAV_RESULT_ACCEPTED


async def test_an_error_in_one_vehicle_does_not_stop_the_others():
    cfgs = [VehicleConfig(index=i, bind_host="127.0.0.1") for i in range(2)]
    async with VehicleSet(cfgs, speed_factor=10) as fleet:
        def broken(now_s, dt_s):
            raise RuntimeError("injected")

        fleet.vehicles[0].autopilot.update = broken
        t = fleet.now_s
        await fleet.wait_mission_time(t + 1.0, timeout_s=5)
        assert fleet.vehicles[0].handler_errors >= 10
        assert fleet.vehicles[1].handler_errors == 0 and fleet.vehicles[1].autopilot.now_s > t


async def test_the_endpoint_reads_every_queued_datagram_when_the_loop_wakes():
    """100 datagrams queue while the loop is busy (a GCS burst): the next wake-up reads
    them all, not one (asyncio's datagram transport alone reads one per wake-up)."""
    import socket

    from sim_vehicle.link import UdpEndpoint

    got = []
    ep = UdpEndpoint((), lambda data, addr: got.append(data))
    host, port = await ep.open("127.0.0.1", 0)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(100):            # no await: the loop cannot read in between
            peer.sendto(b"%03d" % k, (host, port))
        for _ in range(3):
            await asyncio.sleep(0)
            if len(got) == 100:
                break
        assert got == [b"%03d" % k for k in range(100)]
    finally:
        peer.close()
        ep.close()
