"""The companion's async vehicle link over MAVLink (pymavlink as codec, asyncio I/O).

Modules: `codec` (outgoing messages as data, the Codec), `transport` (URLs and asyncio
transports), `dialects` (PX4 / ArduPilot numbers and encodings), `frames` (geodetic <->
mission ENU, ENU <-> NED), `link` (VehicleLink and its telemetry), `bringup`,
`streamer` (>= 10 Hz setpoints, stale plan -> hold), `tlog`, `clock` (mission time).
"""

from companion.mavlink.bringup import BringUpConfig, BringUpResult, bring_up
from companion.mavlink.clock import MissionClock
from companion.mavlink.codec import Codec, SetpointError, SetpointLimits
from companion.mavlink.dialects import ArduPilotDialect, Dialect, Px4Dialect, dialect_for
from companion.mavlink.frames import Geodetic, VecEnu, VecNed, enu_to_ned, ned_to_enu
from companion.mavlink.link import VehicleLink, VehicleTelemetry, is_alive, running
from companion.mavlink.streamer import Plan, SetpointStreamer, StreamerCore
from companion.mavlink.tlog import TlogWriter
from companion.mavlink.transport import Endpoint, UrlError, parse_url

__all__ = [
    "ArduPilotDialect", "BringUpConfig", "BringUpResult", "Codec", "Dialect", "Endpoint",
    "Geodetic", "MissionClock", "Plan", "Px4Dialect", "SetpointError", "SetpointLimits",
    "SetpointStreamer", "StreamerCore", "TlogWriter", "UrlError", "VecEnu", "VecNed",
    "VehicleLink", "VehicleTelemetry", "bring_up", "dialect_for", "enu_to_ned", "is_alive",
    "ned_to_enu", "parse_url", "running",
]
