"""MAVSDK (native 4.x binding, mavsdk.asyncio) flies the emulated PX4 and ArduPilot copters.

Discovery, health and armability, arm, takeoff, offboard/GUIDED velocity control with
set_velocity_ned, the velocity seen in MAVSDK's own telemetry, offboard stop.
"""

import asyncio

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.telemetry import FlightMode

from sim_vehicle.config import create_vehicle_configs
from sim_vehicle.fleet import VehicleSet

pytestmark = [pytest.mark.integration, pytest.mark.timeout(60)]


async def poll(fn, pred, timeout_s, every_s=0.05):
    """Await fn() until pred(value) holds; bounded by timeout_s wall seconds."""
    async with asyncio.timeout(timeout_s):
        while True:
            value = await fn()
            if pred(value):
                return value
            await asyncio.sleep(every_s)


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
async def test_mavsdk_arms_takes_off_and_flies_offboard_velocity(autopilot, udp_port):
    api = udp_port()
    cfgs = create_vehicle_configs(1, autopilot=autopilot, airframe="multirotor", base_port=0,
                                  api_port=api, gcs_port=None, bind_host="127.0.0.1")
    async with VehicleSet(cfgs) as fleet:
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as mavsdk:
            await mavsdk.add_any_connection(f"udpin://127.0.0.1:{api}")
            system = await mavsdk.first_autopilot(timeout_s=10.0)
            assert system is not None and await system.get_system_id() == 1
            tel, action, offboard = TelemetryAsync(system), ActionAsync(system), \
                OffboardAsync(system)
            health = await poll(tel.health, lambda h: h.is_armable and h.is_home_position_ok, 5)
            assert health.is_global_position_ok and health.is_local_position_ok
            assert await tel.health_all_ok()

            await action.arm()
            await poll(tel.armed, bool, 3)
            await action.set_takeoff_altitude(3.0)
            await action.takeoff()
            await poll(tel.position, lambda p: p.relative_altitude_m > 2.7, 10)

            await offboard.set_velocity_ned(VelocityNedYaw(2.0, -1.0, 0.0, 0.0))
            await offboard.start()
            assert await offboard.is_active()
            await poll(tel.flight_mode, lambda m: m == FlightMode.OFFBOARD, 3)
            v = await poll(tel.velocity_ned, lambda v: abs(v.north_m_s - 2.0) < 0.1
                           and abs(v.east_m_s + 1.0) < 0.1 and abs(v.down_m_s) < 0.1, 10)
            assert v is not None
            s = fleet.vehicles[0].autopilot.state
            assert s.velocity_enu_mps[1] == pytest.approx(2.0, abs=0.1)  # north, in ENU

            await offboard.stop()
            assert not await offboard.is_active()
            if autopilot == "px4":
                await poll(tel.flight_mode, lambda m: m == FlightMode.HOLD, 3)
            counters = fleet.vehicles[0].counters
            assert counters.setpoints > 10 and counters.malformed == 0
