"""VehicleLink + bring-up + streamer against a fake autopilot over real loopback
UDP and a pseudo-terminal: telemetry, refusals, spoofing/garbage, rates, tlog."""

import asyncio
import math

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav2

from companion.errors import VehicleError
from companion.mavlink.bringup import BringUpConfig, bring_up, is_airborne
from companion.mavlink.dialects import ArduPilotDialect, Px4Dialect
from companion.mavlink.frames import VecEnu
from companion.mavlink.link import VehicleLink, is_alive, message_ages, running
from companion.mavlink.streamer import SetpointStreamer, StreamerCore
from companion.mavlink.tlog import TlogWriter

pytestmark = pytest.mark.integration
FAST = BringUpConfig(takeoff_alt_m=30.0, heartbeat_timeout_s=3.0, health_timeout_s=3.0,
                     takeoff_timeout_s=3.0, mode_timeout_s=2.0, command_timeout_s=0.5,
                     retries=2)


async def until(pred, timeout_s=3.0):
    async with asyncio.timeout(timeout_s):
        while not pred():
            await asyncio.sleep(0.01)


def link_to(fake, origin, dialect=None, **kw):
    return VehicleLink(f"udpout://127.0.0.1:{fake.port}", vehicle_sysid=fake.sysid,
                       dialect=dialect or Px4Dialect(), origin=origin, **kw)


def test_liveness_is_a_pure_function_of_ages():
    heard = {"HEARTBEAT": 10.0, "GLOBAL_POSITION_INT": 12.0}
    assert message_ages(heard, 13.0) == {"HEARTBEAT": 3.0, "GLOBAL_POSITION_INT": 1.0}
    assert is_alive(heard, 12.9, timeout_s=3.0)
    assert not is_alive(heard, 13.1, timeout_s=3.0)
    assert not is_alive({}, 0.0, timeout_s=3.0)


@pytest.mark.parametrize(("landed", "armed", "alt", "air"), [
    (2, True, 50.0, True), (1, True, 50.0, False), (None, True, 50.0, True),
    (None, True, 1.0, False), (None, False, 50.0, False), (0, True, 20.0, True),
])
def test_airborne_rule(landed, armed, alt, air):
    assert is_airborne(landed, armed, alt, min_alt_m=5.0) is air


async def test_telemetry_arrives_in_the_mission_enu_frame(fakes, origin):
    fake = fakes.FakeAutopilot(airborne=True, start_enu=(120.0, -40.0, 60.0))
    fake.vel_enu = [3.0, 4.0, 0.5]
    async with fakes.udp(fake), running(link_to(fake, origin)) as link:
        await until(lambda: link.telemetry.position_enu_m is not None and link.alive)
        t = link.telemetry
        assert math.dist(t.position_enu_m, fake.enu) < 2.0  # fake moves at 5 m/s, 20 Hz
        assert t.velocity_enu_mps == pytest.approx((3.0, 4.0, 0.5), abs=0.01)
        assert t.armed and t.mode == "AUTO.LOITER" and t.prearm_ok and t.landed_state == 2
        assert t.home is not None and t.home.alt_m == pytest.approx(origin.alt_m)
        # and the vehicle heard the companion's heartbeat from 245/191
        await until(lambda: any(m.get_type() == "HEARTBEAT" for m in fake.received))
        hb = next(m for m in fake.received if m.get_type() == "HEARTBEAT")
        assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (245, 191, 18)


async def test_px4_bring_up_from_the_ground(fakes, origin):
    fake = fakes.FakeAutopilot(autopilot="px4")
    async with fakes.udp(fake), running(link_to(fake, origin)) as link:
        result = await bring_up(link, FAST)
        assert (result.path, result.mode) == ("takeoff", "OFFBOARD")
        assert link.telemetry.mode == "OFFBOARD" and link.telemetry.armed
        order = [m.command for m in fake.commands if m.command in (400, 22, 176)]
        assert order == [400, 22, 176]
        takeoff = next(m for m in fake.commands if m.command == 22)
        assert takeoff.param7 == pytest.approx(origin.alt_m + 30.0)  # PX4: AMSL
        mode_cmd = next(m for m in fake.commands if m.command == 176)
        first_sp = fake.setpoints[0][1]
        assert first_sp.type_mask == 0x0DC7 and first_sp.coordinate_frame == 1
        before = fake.received[: fake.received.index(mode_cmd)]
        streamed = [m for m in before if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        assert first_sp in streamed  # a pre-stream of > 1 s at 10 Hz, as real PX4 wants
        assert len(streamed) >= 10


async def test_ardupilot_copter_takeover_in_the_air(fakes, origin):
    fake = fakes.FakeAutopilot(autopilot="ardupilot", airborne=True)
    fake.vel_enu = [10.0, 0.0, 0.0]
    async with fakes.udp(fake), running(link_to(fake, origin, ArduPilotDialect())) as link:
        result = await bring_up(link, FAST)
        assert (result.path, result.mode) == ("takeover", "GUIDED")
        assert fake.custom_mode == 4
        assert not any(m.command in (400, 22) for m in fake.commands)  # no arm, no takeoff
        # the pre-stream keeps its course: east at its current speed, level
        sp = fake.setpoints[0][1]
        assert (sp.vx, sp.vy, sp.vz) == pytest.approx((0.0, 10.0, 0.0), abs=0.05)


async def test_ardupilot_plane_gets_guided_commands_instead_of_velocity(fakes, origin):
    fake = fakes.FakeAutopilot(autopilot="ardupilot", vehicle="plane", airborne=True)
    dialect = ArduPilotDialect(vehicle="plane")
    async with fakes.udp(fake), running(link_to(fake, origin, dialect)) as link:
        result = await bring_up(link, FAST, initial_velocity_enu=VecEnu(0.0, 20.0, 0.0))
        assert result.mode == "GUIDED" and fake.custom_mode == 15
        await until(lambda: {43000, 43001, 43002} <= {m.command for m in fake.commands})
        heading = next(m for m in fake.commands if m.command == 43002)
        assert heading.get_type() == "COMMAND_INT" and heading.param2 == pytest.approx(0.0)
        alt = next(m for m in fake.commands if m.command == 43001)
        assert alt.frame == 0 and alt.z == pytest.approx(fake.geodetic()[2], abs=2.0)  # AMSL
        assert fake.setpoints == []


@pytest.mark.parametrize(("kw", "step", "why"), [
    ({"deny": {400}}, "arm", "DENIED"),
    ({"prearm_ok": False}, "wait health", "PREARM_CHECK"),
    ({"deny": {176}, "airborne": True}, "switch to OFFBOARD", "DENIED"),
])
async def test_a_refusal_names_the_step_and_the_reason(fakes, origin, kw, step, why):
    fake = fakes.FakeAutopilot(**kw)
    cfg = BringUpConfig(health_timeout_s=0.6, command_timeout_s=0.3, retries=2)
    async with fakes.udp(fake), running(link_to(fake, origin)) as link:
        with pytest.raises(VehicleError) as err:
            await bring_up(link, cfg)
    assert step in str(err.value) and why in str(err.value) and "vehicle 1" in str(err.value)


async def test_no_vehicle_times_out_at_wait_heartbeat(origin):
    link = VehicleLink("udpout://127.0.0.1:9", vehicle_sysid=4, dialect=Px4Dialect(),
                       origin=origin)
    async with running(link):
        with pytest.raises(VehicleError, match="wait heartbeat: no HEARTBEAT from sysid 4"):
            await bring_up(link, BringUpConfig(heartbeat_timeout_s=0.3))


async def test_spoofed_sysid_and_garbage_are_dropped_and_counted(fakes, origin):
    fake = fakes.FakeAutopilot(airborne=True, start_enu=(0.0, 0.0, 50.0))
    spoofer = mav2.MAVLink(None, srcSystem=7, srcComponent=1)
    far = spoofer.global_position_int_encode(0, 0, 0, 0, 0, 0, 0, 0, 0).pack(spoofer)
    hb = spoofer.heartbeat_encode(2, 12, 0, 0, 4).pack(spoofer)
    async with fakes.udp(fake), running(link_to(fake, origin)) as link:
        await until(lambda: link.telemetry.position_enu_m is not None)
        addr = ("127.0.0.1", link.transport.local_address[1])
        for _ in range(5):
            fake.sendto(far + hb, addr)
            fake.sendto(b"\xfd\x09garbage-not-mavlink" + bytes(range(40)), addr)
        n0 = link.telemetry.last_heard_s["GLOBAL_POSITION_INT"]
        await until(lambda: link.counters.spoofed >= 10 and link.codec.stats.bad_frames >= 5)
        await until(lambda: link.telemetry.last_heard_s["GLOBAL_POSITION_INT"] > n0)  # goes on
        assert math.dist(link.telemetry.position_enu_m, fake.enu) < 5.0  # not (0, 0) lat/lon


async def test_streamer_holds_10_hz_for_a_slow_planner_then_holds_when_stale(fakes, origin):
    fake = fakes.FakeAutopilot(airborne=True)
    async with fakes.udp(fake), running(link_to(fake, origin)) as link:
        await bring_up(link, FAST)
        streamer = SetpointStreamer(link, StreamerCore(rate_hz=10.0))
        task = asyncio.create_task(streamer.run())
        try:
            t0 = len(fake.setpoints)
            for _ in range(3):  # a 2 Hz planner, each plan valid for 0.6 s
                streamer.submit(VecEnu(5.0, 0.0, 0.0), valid_for_s=0.6)
                await asyncio.sleep(0.5)
            stamps = [t for t, _ in fake.setpoints[t0:]]
            gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
            assert len(stamps) >= 15  # >= 10 Hz over the 1.5 s
            assert max(gaps) < 0.2  # (12 Hz nominal; slack for a loaded machine)
            assert fake.setpoints[-1][1].vy == pytest.approx(5.0)  # east -> NED y
            # the planner stops: the last plan expires and becomes one PX4 AUTO.LOITER
            await until(lambda: fake.custom_mode == (4 << 16 | 3 << 24), timeout_s=2.0)
            n = len(fake.setpoints)
            await asyncio.sleep(0.3)
            assert len(fake.setpoints) == n  # a stale plan is never re-sent
            # a fresh plan resumes: streamed for PX4's pre-stream, then OFFBOARD again
            for _ in range(30):
                streamer.submit(VecEnu(0.0, 4.0, 0.0), valid_for_s=0.6)
                if fake.custom_mode == 6 << 16:
                    break
                await asyncio.sleep(0.1)
            assert fake.custom_mode == 6 << 16
            resumed = [t for t, _ in fake.setpoints[n:]]
            assert resumed[-1] - resumed[0] >= 1.0  # > 1 s of setpoints before the switch
        finally:
            task.cancel()


async def test_tlog_reads_back_with_every_setpoint_sent(fakes, origin, tmp_path):
    path = tmp_path / "flight.tlog"
    fake = fakes.FakeAutopilot(airborne=True)
    tlog = TlogWriter(path)
    sent = []
    async with fakes.udp(fake), running(link_to(fake, origin, tlog=tlog)) as link:
        await until(lambda: link.telemetry.position_enu_m is not None)
        for k in range(25):
            v = VecEnu(float(k), 1.0, -0.5)
            assert link.send_velocity_enu(v, time_boot_ms=k)
            sent.append((k, v))
        await until(lambda: len(fake.setpoints) >= 25)
    tlog.close()
    conn = mavutil.mavlink_connection(str(path))
    seen, inbound = [], 0
    for _ in range(100_000):
        m = conn.recv_match()
        if m is None:
            break
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            seen.append((m.time_boot_ms, (m.vy, m.vx, -m.vz)))
        elif m.get_srcSystem() == fake.sysid:
            inbound += 1
            assert m._timestamp > 1.6e9  # a real µs timestamp was read back
    assert seen == [(k, tuple(v)) for k, v in sent]
    assert inbound > 0


async def test_udpin_link_learns_the_vehicle_from_its_first_datagram(fakes, origin):
    link = VehicleLink("udpin://127.0.0.1:0", vehicle_sysid=1, dialect=Px4Dialect(),
                       origin=origin)
    async with running(link):
        fake = fakes.FakeAutopilot(airborne=True)
        async with fakes.udp(fake, send_to=("127.0.0.1", link.transport.local_address[1])):
            result = await bring_up(link, FAST)
            assert result.path == "takeover" and fake.offboard()


async def test_bring_up_over_a_serial_pseudo_terminal(fakes, origin):
    fake = fakes.FakeAutopilot()
    async with fakes.pty(fake) as device:
        link = VehicleLink(f"serial://{device}:921600", vehicle_sysid=1,
                           dialect=Px4Dialect(), origin=origin)
        async with running(link):
            result = await bring_up(link, FAST)
            assert (result.path, result.mode) == ("takeoff", "OFFBOARD")
            assert link.codec.stats.bad_frames == 0


async def test_a_silent_vehicle_is_not_alive_after_its_timeout(fakes, origin):
    fake = fakes.FakeAutopilot(airborne=True)
    async with running(VehicleLink("udpin://127.0.0.1:0", vehicle_sysid=1,
                                   dialect=Px4Dialect(), origin=origin,
                                   timeout_s=1.5)) as link:  # > the 1 s heartbeat period
        async with fakes.udp(fake, send_to=("127.0.0.1", link.transport.local_address[1])):
            await until(lambda: link.alive)
            assert link.alive
        await until(lambda: not link.alive, timeout_s=3.0)  # the fake is gone
        ages = link.telemetry.ages(link.clock.now())
        assert ages["HEARTBEAT"] > 1.5 and ages["GLOBAL_POSITION_INT"] > 0.4


async def test_a_vehicle_of_another_autopilot_is_refused(fakes, origin):
    fake = fakes.FakeAutopilot(autopilot="px4")
    async with fakes.udp(fake), running(link_to(fake, origin, ArduPilotDialect())) as link:
        with pytest.raises(VehicleError, match="autopilot 12 does not match dialect"):
            await bring_up(link, FAST)


async def test_udpin_does_not_let_a_spoofer_claim_the_peer(fakes, origin):
    import socket

    link = VehicleLink("udpin://127.0.0.1:0", vehicle_sysid=1, dialect=Px4Dialect(),
                       origin=origin)
    async with running(link):
        port = link.transport.local_address[1]
        spoofer = mav2.MAVLink(None, srcSystem=66, srcComponent=1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            sock.sendto(spoofer.heartbeat_encode(2, 12, 0, 0, 4).pack(spoofer),
                        ("127.0.0.1", port))
            sock.sendto(b"garbage first", ("127.0.0.1", port))
            await until(lambda: link.counters.spoofed >= 1)
            assert link.transport.peer is None  # neither a spoofer nor garbage is a peer
            fake = fakes.FakeAutopilot(airborne=True)
            async with fakes.udp(fake, send_to=("127.0.0.1", port)):
                await until(lambda: link.transport.peer is not None)
                assert link.transport.peer[1] == fake.port
                await until(lambda: any(m.get_type() == "HEARTBEAT" for m in fake.received))
            with pytest.raises(BlockingIOError):
                sock.recv(2048)  # the spoofer never heard from the link


async def test_tcp_link_brings_up_and_survives_a_dropped_connection(fakes, origin):
    fake = fakes.FakeAutopilot(airborne=True)
    async with fakes.tcp(fake):
        link = VehicleLink(f"tcp://127.0.0.1:{fake.port}", vehicle_sysid=1,
                           dialect=Px4Dialect(), origin=origin)
        async with running(link):
            assert (await bring_up(link, FAST)).path == "takeover"
            fake.drop()
            await until(lambda: len(fake.connections) == 2, timeout_s=5.0)  # reconnected
            t0 = link.telemetry.last_heard_s["GLOBAL_POSITION_INT"]
            await until(lambda: link.telemetry.last_heard_s["GLOBAL_POSITION_INT"] > t0)
            n = len(fake.setpoints)
            assert link.send_velocity_enu(VecEnu(1.0, 0.0, 0.0))
            await until(lambda: len(fake.setpoints) > n)
            assert link.transport.reconnects == 1
