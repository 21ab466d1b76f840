"""MAVLink as data: pure spec builders for what the companion sends, and one Codec.

A spec is ("MESSAGE_NAME", {field: value}). The builders are pure functions (no I/O,
no clock) so every outgoing message can be tested without sockets. `Codec` wraps
pymavlink's generated `MAVLink` class (ardupilotmega dialect, a superset of common):
it owns the sequence number, MAVLink 2 framing and optional signing, encodes specs to
bytes and parses bytes into messages. Parsing never raises: bad CRC, bad signature,
truncated frames and garbage are counted and dropped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.errors import CompanionError
from companion.mavlink.dialects import Dialect
from companion.mavlink.frames import VecNed

Spec = tuple[str, dict[str, Any]]

COMPANION_SYSID = 245
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_LOCAL_NED = 1

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
ARM_FORCE_MAGIC = 21196.0


class SetpointError(CompanionError):
    """A setpoint refused before sending (what, why)."""


@dataclass(frozen=True)
class SetpointLimits:
    """Largest velocity the link will ever send (a last guard after the planner)."""

    v_max_mps: float = 60.0
    vz_max_mps: float = 15.0


# ---- spec builders ---------------------------------------------------------------
def heartbeat(mav_type: int = MAV_TYPE_ONBOARD_CONTROLLER) -> Spec:
    """The companion's own HEARTBEAT (not an autopilot: autopilot INVALID)."""
    return ("HEARTBEAT", {"type": mav_type, "autopilot": MAV_AUTOPILOT_INVALID,
                          "base_mode": 0, "custom_mode": 0,
                          "system_status": MAV_STATE_ACTIVE, "mavlink_version": 3})


def check_velocity(v_ned: VecNed, limits: SetpointLimits) -> None:
    """Raise SetpointError unless `v_ned` is finite and inside `limits`."""
    if not isinstance(v_ned, VecNed):
        raise SetpointError(f"velocity setpoint must be a VecNed, got {type(v_ned).__name__}")
    if not all(math.isfinite(c) for c in v_ned):
        raise SetpointError(f"velocity setpoint {tuple(v_ned)} refused: not finite")
    horizontal = math.hypot(v_ned.north, v_ned.east)
    if horizontal > limits.v_max_mps:
        raise SetpointError(f"velocity setpoint {tuple(v_ned)} refused: horizontal speed "
                            f"{horizontal:.2f} m/s > limit {limits.v_max_mps} m/s")
    if abs(v_ned.down) > limits.vz_max_mps:
        raise SetpointError(f"velocity setpoint {tuple(v_ned)} refused: vertical speed "
                            f"{abs(v_ned.down):.2f} m/s > limit {limits.vz_max_mps} m/s")


def velocity_setpoint(target_sys: int, target_comp: int, v_ned: VecNed, time_boot_ms: int,
                      dialect: Dialect, limits: SetpointLimits | None = None) -> Spec:
    """SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, velocity-only type_mask."""
    check_velocity(v_ned, limits or SetpointLimits())
    return ("SET_POSITION_TARGET_LOCAL_NED", {
        "time_boot_ms": int(time_boot_ms) & 0xFFFFFFFF,
        "target_system": target_sys, "target_component": target_comp,
        "coordinate_frame": MAV_FRAME_LOCAL_NED, "type_mask": dialect.velocity_type_mask,
        "x": 0.0, "y": 0.0, "z": 0.0,
        "vx": float(v_ned.north), "vy": float(v_ned.east), "vz": float(v_ned.down),
        "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0})


def command_long(target_sys: int, target_comp: int, command: int,
                 params: Iterable[float] = (), confirmation: int = 0) -> Spec:
    p = [float(x) for x in params]
    if len(p) > 7:
        raise ValueError(f"command {command}: {len(p)} params given, at most 7")
    p += [0.0] * (7 - len(p))
    fields: dict[str, Any] = {"target_system": target_sys, "target_component": target_comp,
              "command": command, "confirmation": confirmation}
    fields.update({f"param{i + 1}": v for i, v in enumerate(p)})
    return ("COMMAND_LONG", fields)


def command_int(target_sys: int, target_comp: int, command: int, frame: int,
                params: tuple[float, float, float, float, int, int, float]) -> Spec:
    p1, p2, p3, p4, x, y, z = params
    return ("COMMAND_INT", {"target_system": target_sys, "target_component": target_comp,
                            "frame": frame, "command": command, "current": 0,
                            "autocontinue": 0, "param1": p1, "param2": p2, "param3": p3,
                            "param4": p4, "x": int(x), "y": int(y), "z": float(z)})


def arm(target_sys: int, target_comp: int, armed: bool = True, force: bool = False) -> Spec:
    return command_long(target_sys, target_comp, MAV_CMD_COMPONENT_ARM_DISARM,
                        (1.0 if armed else 0.0, ARM_FORCE_MAGIC if force else 0.0))


def set_mode(target_sys: int, target_comp: int, dialect: Dialect, mode: str) -> Spec:
    mc = dialect.mode_command(mode)
    return command_long(target_sys, target_comp, MAV_CMD_DO_SET_MODE,
                        (float(mc.base_mode), mc.param2, mc.param3))


def takeoff(target_sys: int, target_comp: int, dialect: Dialect, rel_alt_m: float,
            home_alt_amsl_m: float | None = None) -> Spec:
    """NAV_TAKEOFF. PX4 wants param7 AMSL (NaN = its default), ArduPilot relative."""
    if dialect.autopilot == 12:
        alt = math.nan if home_alt_amsl_m is None else home_alt_amsl_m + rel_alt_m
    else:
        alt = rel_alt_m
    return command_long(target_sys, target_comp, MAV_CMD_NAV_TAKEOFF,
                        (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, alt))


def hold(target_sys: int, target_comp: int, dialect: Dialect) -> Spec:
    return set_mode(target_sys, target_comp, dialect, dialect.hold_mode)


def rtl(target_sys: int, target_comp: int) -> Spec:
    return command_long(target_sys, target_comp, MAV_CMD_NAV_RETURN_TO_LAUNCH)


def land(target_sys: int, target_comp: int) -> Spec:
    return command_long(target_sys, target_comp, MAV_CMD_NAV_LAND,
                        (0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan))


def set_message_interval(target_sys: int, target_comp: int, message_id: int,
                         interval_us: float) -> Spec:
    return command_long(target_sys, target_comp, MAV_CMD_SET_MESSAGE_INTERVAL,
                        (float(message_id), float(interval_us)))


def request_message(target_sys: int, target_comp: int, message_id: int) -> Spec:
    return command_long(target_sys, target_comp, MAV_CMD_REQUEST_MESSAGE, (float(message_id),))


def plane_guided(target_sys: int, target_comp: int, dialect: Dialect, v_enu,
                 alt_amsl_m: float, lookahead_s: float = 5.0) -> list[Spec]:
    """ArduPlane's stand-in for a velocity setpoint: speed/heading/altitude COMMAND_INTs."""
    return [command_int(target_sys, target_comp, cmd, MAV_FRAME_GLOBAL, params)
            for cmd, params in dialect.guided_commands(v_enu, alt_amsl_m, lookahead_s)]


def request_data_stream(target_sys: int, target_comp: int, rate_hz: int,
                        stream_id: int = 0) -> Spec:
    """ArduPilot's legacy stream request (MAV_DATA_STREAM_ALL = 0 by default)."""
    return ("REQUEST_DATA_STREAM", {"target_system": target_sys,
                                    "target_component": target_comp,
                                    "req_stream_id": stream_id, "req_message_rate": rate_hz,
                                    "start_stop": 1})


def param_request_read(target_sys: int, target_comp: int, name: str) -> Spec:
    return ("PARAM_REQUEST_READ", {"target_system": target_sys,
                                   "target_component": target_comp,
                                   "param_id": _param_id(name), "param_index": -1})


def param_set(target_sys: int, target_comp: int, dialect: Dialect, name: str, value: float,
              param_type: int) -> Spec:
    """PARAM_SET with the value in the autopilot's own float encoding."""
    return ("PARAM_SET", {"target_system": target_sys, "target_component": target_comp,
                          "param_id": _param_id(name),
                          "param_value": dialect.encode_param(value, param_type),
                          "param_type": param_type})


def _param_id(name: str) -> bytes:
    raw = name.encode("ascii")
    if not 1 <= len(raw) <= 16:
        raise ValueError(f"parameter name {name!r}: 1 to 16 ASCII characters")
    return raw


# ---- signing ---------------------------------------------------------------------
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01T00:00:00Z


def signing_time_10us(unix_s: float) -> int:
    """MAVLink 2 signing timestamp: 10 µs units since 2015-01-01."""
    return int(max(0.0, unix_s - SIGNING_EPOCH_UNIX_S) * 100_000)


def load_signing_key(path) -> bytes:
    """A key file: 32 raw bytes, or 64 hex characters (whitespace ignored)."""
    from pathlib import Path

    data = Path(path).read_bytes()
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ValueError(f"signing key file {path}: expected 32 bytes or 64 hex characters, "
                     f"got {len(data)} bytes")


# ---- the codec -------------------------------------------------------------------
class _NullFile:
    def write(self, _data: bytes) -> None:  # pymavlink wants a file; we take the bytes
        pass


@dataclass
class CodecStats:
    frames_in: int = 0
    bad_frames: int = 0  # bad CRC, bad signature, bad prefix/garbage, truncated
    truncated: int = 0
    frames_out: int = 0
    last_error: str = ""


class Codec:
    """pymavlink's MAVLink class used as a codec (sequence numbers, MAVLink 2, signing)."""

    def __init__(self, src_system: int = COMPANION_SYSID, src_component: int = COMPANION_COMPID,
                 *, signing_key: bytes | None = None, signing_timestamp: int | None = None,
                 allow_unsigned: Callable[[Any, int], bool] | None = None,
                 link_id: int = 0) -> None:
        if not (1 <= src_system <= 255 and 0 <= src_component <= 255):
            raise ValueError(f"codec: bad source id {src_system}/{src_component}")
        self.mav = mavlink2.MAVLink(_NullFile(), srcSystem=src_system,
                                    srcComponent=src_component)
        self.mav.robust_parsing = True
        self.stats = CodecStats()
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError(f"codec: signing key must be 32 bytes, got {len(signing_key)}")
            s = self.mav.signing
            s.secret_key = signing_key
            s.sign_outgoing = True
            s.allow_unsigned_callback = allow_unsigned
            s.link_id = link_id
            # a peer accepts a new stream only if its timestamp is recent: start from now
            if signing_timestamp is None:
                signing_timestamp = signing_time_10us(time.time())
            s.timestamp = int(signing_timestamp)

    def message(self, spec: Spec) -> Any:
        """Spec -> pymavlink message object (raises ValueError naming the field)."""
        name, fields = spec
        ctor = getattr(mavlink2, f"MAVLink_{name.lower()}_message", None)
        if ctor is None:
            raise ValueError(f"codec: unknown MAVLink message {name!r}")
        try:
            return ctor(**fields)
        except TypeError as exc:
            raise ValueError(f"codec: bad fields for {name}: {exc}") from exc

    def encode(self, spec: Spec) -> bytes:
        msg = self.message(spec)
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        self.stats.frames_out += 1
        return buf

    def parse(self, data: bytes, *, datagram: bool = False) -> list[Any]:
        """Bytes -> good messages; bad frames counted. `datagram`: no frame spans calls."""
        out: list[Any] = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception as exc:  # pymavlink is robust_parsing; this is a last guard
            msgs = []
            self._bad(f"parser error: {exc}")
            self.mav.buf, self.mav.buf_index = bytearray(), 0
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self._bad(str(getattr(m, "reason", "bad data")))
            else:
                self.stats.frames_in += 1
                out.append(m)
        if datagram and self.mav.buf_len() > 0:
            # a datagram ended inside a frame: it was truncated; never glue to the next
            self.stats.truncated += 1
            self._bad(f"truncated frame ({self.mav.buf_len()} bytes left)")
            self.mav.buf, self.mav.buf_index = bytearray(), 0
            self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        return out

    def _bad(self, reason: str) -> None:
        self.stats.bad_frames += 1
        self.stats.last_error = reason
