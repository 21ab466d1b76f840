"""The link against the project's emulated autopilot (sim_vehicle, in-process, real
loopback UDP): bring-up, >= 10 Hz streaming, stale plan -> hold, for the PX4 and the
ArduPilot personalities, multirotor from the ground and fixed-wing taken over in the
air; tlog read-back of every setpoint. Mission time runs at K x wall time."""

import asyncio
import contextlib
import math

import pytest
from pymavlink import mavutil

from companion.errors import VehicleError
from companion.mavlink import (
    BringUpConfig,
    Codec,
    Geodetic,
    MissionClock,
    SetpointStreamer,
    TlogWriter,
    VecEnu,
    VehicleLink,
    bring_up,
    dialect_for,
    running,
)
from companion.mavlink.bringup import stop_stream

sim_fleet = pytest.importorskip("sim_vehicle.fleet")
sim_config = pytest.importorskip("sim_vehicle.config")
pytestmark = pytest.mark.integration
K = 2.5  # speed factor, shared by the emulator and the link's mission clock; low enough that
# a stalled loop on a loaded 2-core machine does not trip the 1 s offboard-loss failsafe
SCENARIO = "configs/scenarios/paper-6.3.toml"


@contextlib.asynccontextmanager
async def fleet_and_links(n, autopilot, airframe, scenario=None, tlog=None, vehicle_key=None,
                          link_key=None):
    cfgs = sim_config.create_vehicle_configs(
        n, autopilot=autopilot, airframe=airframe, base_port=0, api_port=None,
        gcs_port=None, bind_host="127.0.0.1", scenario=scenario)
    clock = MissionClock(K)
    kind = "plane" if airframe == "fixed-wing" else "copter"
    async with sim_fleet.VehicleSet(cfgs, speed_factor=K, signing_key=vehicle_key) as fleet:
        async with contextlib.AsyncExitStack() as stack:
            links = []
            for v, c in zip(fleet.vehicles, cfgs, strict=True):
                links.append(await stack.enter_async_context(running(VehicleLink(
                    f"udpout://127.0.0.1:{v.port}", vehicle_sysid=c.sysid,
                    dialect=dialect_for(autopilot, kind), origin=Geodetic(*c.origin),
                    clock=clock, tlog=tlog,
                    codec=Codec(signing_key=link_key) if link_key else None))))
            yield fleet, links, clock


async def fly(links, clock, velocity, seconds, planner_hz=2.0, valid_for_s=1.0):
    """A slow planner: a new plan every 1/planner_hz mission s; returns the streamers."""
    streamers = [SetpointStreamer(link) for link in links]
    tasks = [asyncio.create_task(s.run()) for s in streamers]
    for _ in range(int(seconds * planner_hz)):
        for s in streamers:
            assert s.submit(velocity, valid_for_s)
        await clock.sleep(1.0 / planner_hz)
    return streamers, tasks


async def wait_mode(vehicle, name, clock, timeout_s=5.0):
    async with asyncio.timeout(clock.wall_s(timeout_s)):
        while vehicle.status()["mode"] != name:
            await asyncio.sleep(0.01)


@pytest.mark.parametrize(("autopilot", "mode", "hold"), [
    ("px4", "OFFBOARD", "AUTO.LOITER"), ("ardupilot", "GUIDED", "LOITER")])
async def test_multirotor_from_the_ground(autopilot, mode, hold):
    async with fleet_and_links(1, autopilot, "multirotor") as (fleet, (link,), clock):
        result = await bring_up(link, BringUpConfig(takeoff_alt_m=30.0))
        assert (result.path, result.mode) == ("takeoff", mode)
        v = fleet.vehicles[0]
        assert v.status()["mode"] == mode and v.status()["armed"]
        streamers, tasks = await fly([link], clock, VecEnu(3.0, -2.0, 0.0), seconds=4.0)
        try:
            assert v.counters.setpoint_rate_hz >= 10.0  # measured by the emulator
            assert v.counters.setpoints_rejected == 0
            assert link.telemetry.velocity_enu_mps == pytest.approx((3.0, -2.0, 0.0), abs=0.3)
            await wait_mode(v, hold, clock)  # the planner stopped: stale plan -> hold
            n = v.counters.setpoints
            await clock.sleep(1.0)
            assert v.counters.setpoints == n  # and the stale plan is never re-sent
        finally:
            for t in tasks:
                t.cancel()


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_fixed_wing_team_taken_over_in_the_air(autopilot):
    async with fleet_and_links(3, autopilot, "fixed-wing", SCENARIO) as (fleet, links, clock):
        results = await asyncio.gather(*(bring_up(link) for link in links))
        assert {r.path for r in results} == {"takeover"}
        for link, v in zip(links, fleet.vehicles, strict=True):
            # the link's mission-ENU position is the emulator's own, within a telemetry
            # period of flight at ~50 m/s
            assert math.dist(link.telemetry.position_enu_m, v.status()["position_enu_m"]) < 10
        streamers, tasks = await fly(links, clock, VecEnu(0.0, 50.0, 0.0), seconds=8.0)
        try:
            for link, v in zip(links, fleet.vehicles, strict=True):
                assert link.telemetry.velocity_enu_mps == pytest.approx((0.0, 50.0, 0.0),
                                                                        abs=2.0)
                assert v.counters.rejected == 0
                if autopilot == "px4":
                    assert v.counters.setpoint_rate_hz >= 10.0
                else:  # ArduPlane: guided speed/course/altitude commands, no setpoints
                    assert v.counters.setpoints == 0 and v.counters.commands > 3
        finally:
            for t in tasks:
                t.cancel()


async def test_kept_pre_stream_bridges_the_mode_switch_to_the_caller_stream():
    """bring_up(keep_streaming=True) leaves OFFBOARD fed until the caller takes over (a
    team waits for its slowest vehicle before its streamers start); without the stream
    PX4's offboard-loss failsafe (COM_OF_LOSS_T = 1 s) takes the vehicle out of OFFBOARD."""
    async with fleet_and_links(1, "px4", "fixed-wing", SCENARIO) as (fleet, (link,), clock):
        result = await bring_up(link, keep_streaming=True)
        assert result.stream is not None and not result.stream.done()
        v = fleet.vehicles[0]
        n = v.counters.setpoints
        await clock.sleep(3.0)                  # three loss timeouts, no stream of ours
        assert v.status()["mode"] == "OFFBOARD", v.status()["mode"]
        assert v.counters.setpoints >= n + 20   # the pre-stream at 10 Hz went on
        await stop_stream(result.stream)
        assert result.stream.done()
        await wait_mode(v, "AUTO.LOITER", clock)  # now the failsafe acts (bounded wait)


async def test_tlog_holds_every_setpoint_sent_to_the_emulator(tmp_path):
    path = tmp_path / "flight.tlog"
    sent = []
    with TlogWriter(path) as tlog:
        async with fleet_and_links(1, "px4", "fixed-wing", SCENARIO, tlog) as (
                fleet, (link,), clock):
            await bring_up(link)
            streamers, tasks = await fly([link], clock, VecEnu(10.0, 45.0, 0.0), seconds=2.0)
            for t in tasks:
                t.cancel()
            sent_count = link.counters.setpoints_sent
    conn = mavutil.mavlink_connection(str(path))
    for _ in range(1_000_000):
        m = conn.recv_match()
        if m is None:
            break
        if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
            sent.append(m)
    assert streamers[0].sent >= 20  # 2 s at >= 10 Hz
    assert sent_count >= streamers[0].sent + 10  # plus the > 1 s PX4 pre-stream
    assert len(sent) == sent_count  # every setpoint that left is in the log
    assert all(m.get_srcSystem() == 245 and m.type_mask == 0x0DC7 for m in sent)


@pytest.mark.parametrize(("autopilot", "name", "ptype", "value"), [
    ("px4", "COM_OBL_RC_ACT", 6, 2), ("px4", "COM_OF_LOSS_T", 9, 1.5),
    ("ardupilot", "SYSID_THISMAV", 6, 1), ("ardupilot", "GUID_TIMEOUT", 9, 2.0)])
async def test_parameters_in_each_autopilots_encoding(autopilot, name, ptype, value):
    async with fleet_and_links(1, autopilot, "multirotor") as (fleet, (link,), clock):
        await link.wait_message("HEARTBEAT", timeout_s=3.0)
        assert await link.set_param(name, value, ptype) == value
        assert await link.read_param(name) == value


async def test_signed_link_flies_and_an_unsigned_one_is_refused(tmp_path):
    key = bytes(range(1, 33))
    async with fleet_and_links(1, "px4", "fixed-wing", SCENARIO, vehicle_key=key,
                               link_key=key) as (fleet, (link,), clock):
        result = await bring_up(link)
        assert result.mode == "OFFBOARD"
        assert fleet.vehicles[0].counters.unsigned_dropped == 0
    async with fleet_and_links(1, "px4", "fixed-wing", SCENARIO, vehicle_key=key) as (
            fleet, (link,), clock):
        with pytest.raises(VehicleError, match="switch to OFFBOARD"):
            await bring_up(link, BringUpConfig(command_timeout_s=0.5, retries=2))
        assert fleet.vehicles[0].counters.unsigned_dropped > 0


@contextlib.contextmanager
def pty_bridge():
    """Two pseudo-terminals whose masters are relayed to each other: a null-modem cable
    between two serial device paths (one for the emulator, one for the link)."""
    import os
    import tty

    loop = asyncio.get_running_loop()
    ends = []
    for _ in range(2):
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        ends.append((master, slave))
    (ma, sa), (mb, sb) = ends

    def relay(src, dst):
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(dst, os.read(src, 65536))

    loop.add_reader(ma, relay, ma, mb)
    loop.add_reader(mb, relay, mb, ma)
    try:
        yield os.ttyname(sa), os.ttyname(sb)
    finally:
        loop.remove_reader(ma)
        loop.remove_reader(mb)
        for fd in (ma, sa, mb, sb):
            with contextlib.suppress(OSError):
                os.close(fd)


async def test_bring_up_and_stream_over_serial_to_the_emulator():
    from dataclasses import replace

    with pty_bridge() as (vehicle_dev, link_dev):
        (cfg,) = sim_config.create_vehicle_configs(
            1, autopilot="px4", airframe="fixed-wing", base_port=0, api_port=None,
            gcs_port=None, bind_host="127.0.0.1", scenario=SCENARIO)
        cfg = replace(cfg, serial=f"{vehicle_dev}:921600")
        clock = MissionClock(K)
        async with sim_fleet.VehicleSet([cfg], speed_factor=K) as fleet:
            link = VehicleLink(f"serial://{link_dev}:921600", vehicle_sysid=1,
                               dialect=dialect_for("px4"), origin=Geodetic(*cfg.origin),
                               clock=clock)
            async with running(link):
                assert (await bring_up(link)).mode == "OFFBOARD"
                streamers, tasks = await fly([link], clock, VecEnu(0.0, 50.0, 0.0), 3.0)
                for t in tasks:
                    t.cancel()
                v = fleet.vehicles[0]
                assert v.counters.setpoint_rate_hz >= 10.0 and v.counters.malformed == 0
                assert link.codec.stats.bad_frames == 0


async def test_a_late_position_is_stamped_when_it_was_taken_not_when_it_arrived():
    """The vehicle's datagrams start arriving 0.4 wall s late (a backlog): the link's
    `position_sample_s` (its time_boot_ms on our clock) trails the arrival by that delay,
    so the runtime extrapolates the position over its real age (docs/runtime.md)."""
    from sim_vehicle.faults import LinkFaults

    async with fleet_and_links(1, "px4", "fixed-wing") as (fleet, (link,), clock):
        async def newest(after_s: float):
            async with asyncio.timeout(clock.wall_s(10.0)):
                while True:
                    tel = link.telemetry
                    heard = tel.last_heard_s.get("GLOBAL_POSITION_INT")
                    if heard is not None and heard > after_s and tel.position_sample_s:
                        return heard, tel.position_sample_s
                    await asyncio.sleep(0.01)

        heard, sample = await newest(clock.now() + 1.0)      # a second of timely samples
        assert 0.0 <= heard - sample < 0.1
        fleet.vehicles[0].set_faults(LinkFaults(delay_out_s=0.4))
        heard, sample = await newest(clock.now() + clock.speed_factor * 1.0)
        late = heard - sample
        assert late == pytest.approx(0.4 * clock.speed_factor, abs=0.25 * clock.speed_factor)
        fleet.vehicles[0].set_faults(None)
