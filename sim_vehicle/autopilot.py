"""The autopilot state machine of one emulated vehicle (PX4 or ArduPilot personality).

Owns: arming with pre-arm health, modes (hold/loiter, takeoff, OFFBOARD/GUIDED velocity
control, RTL, land), failsafes (PX4 offboard loss after COM_OF_LOSS_T, ArduPilot stop
after GUID_TIMEOUT, altitude geofence h_min/h_max), commands and their COMMAND_ACKs,
parameters, the (empty) mission lists, and the physics step. No sockets and no clock:
`handle(msg, now_s)` takes a decoded pymavlink message and returns the replies as
message specs `(name, fields)`; `update(now_s, dt_s)` advances modes, failsafes and
dynamics; events (immediate HEARTBEAT, STATUSTEXT) collect in `events` for the link.
Telemetry builders live in `telemetry.py`, command handlers in `commands.py`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle import commands, guidance
from sim_vehicle.config import PX4, VehicleConfig
from sim_vehicle.dynamics import FIXED_WING, Command, VehicleState, WindModel, step
from sim_vehicle.personality import (
    Mode,
    ardupilot_params,
    encode_mode,
    px4_params,
)
from sim_vehicle.telemetry import StreamScheduler

Spec = tuple[str, dict]
FORCE_DISARM_MAGIC = 21196


@dataclass
class Counters:
    """Observability counters of one vehicle (all monotonic except setpoint_rate_hz)."""

    frames_in: int = 0
    frames_out: int = 0
    malformed: int = 0  # bad CRC, truncated, bad prefix, invalid length
    unknown: int = 0  # well-formed frames of message ids we do not know
    foreign: int = 0  # addressed to another system/component
    mavlink1_in: int = 0
    commands: int = 0
    rejected: int = 0  # commands not ACCEPTED + setpoints refused
    setpoints: int = 0
    setpoints_rejected: int = 0
    unsigned_dropped: int = 0
    setpoint_rate_hz: float = 0.0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class Autopilot:
    """One vehicle's autopilot. Time comes in as `now_s` (mission seconds)."""

    def __init__(self, cfg: VehicleConfig, log: Callable[[dict], None] | None = None) -> None:
        self.cfg = cfg
        self.sysid = cfg.sysid
        self.autopilot = cfg.autopilot
        self.airframe = cfg.airframe
        self.is_px4 = cfg.autopilot == PX4
        self.is_fw = cfg.airframe == FIXED_WING
        self.dyn = cfg.limits.dynamics(cfg.airframe)
        self.counters = Counters()
        self.log = log
        self.events: list[Spec] = []
        table = px4_params if self.is_px4 else ardupilot_params
        self.params: dict[str, list] = {k: [t, v] for k, (t, v) in
                                        table(cfg.airframe, cfg.sysid).items()}
        self.param_order = list(self.params)
        sx, sy, sz = cfg.start.position_enu_m
        self.home_enu_m = (sx, sy, 0.0)  # own EKF origin and home: the ground below the start
        self.faults: set[str] = set()  # injected pre-arm failures, e.g. {"gps"}
        self.now_s = 0.0
        self.boot_s = 0.0
        self.cruise_mps = cfg.limits.v0_mps if self.is_fw else 5.0
        psi = math.radians(cfg.start.heading_deg)
        if cfg.start.airborne:
            v = cfg.limits.v0_mps if self.is_fw else 0.0
            self.state = VehicleState(sx, sy, sz, v, psi, 0.0, 0.0, on_ground=False)
            self.armed = True
        else:
            self.state = VehicleState(sx, sy, 0.0, 0.0, psi, on_ground=True)
            self.armed = False
        self.mode = Mode.HOLD
        self.mode_changed_s = 0.0
        # parked: an airborne start paused where the scenario puts it until the takeover
        # (the first mode change or disarm), so a live run starts from the scenario's starts
        self.parked = cfg.start.airborne and cfg.start.parked
        self.hold_enu_m = (sx, sy, self.state.z_m)
        self.takeoff_z_m = 0.0
        self.setpoint_ned_mps: tuple[float, float, float] | None = None
        self.setpoint_type_mask = 0
        self.setpoint_s = -math.inf
        self.command_frame: int | None = None
        self.guided_stopped = False
        self.guided_stop_s: float | None = None
        self.plane_heading_rad: float | None = None
        self.fence_inside = cfg.start.airborne and self._inside_fence(self.state.z_m)
        self.armed_s = 0.0
        self.landed_s: float | None = None
        self.failsafe = ""
        self.wind = WindModel(cfg.wind_mean_enu_mps, cfg.wind_gust_std_mps,
                              rng=np.random.default_rng(cfg.seed))
        self.streams = StreamScheduler()
        self._sp_window_start_s = 0.0
        self._sp_window_count = 0

    # ------------------------------------------------------------------ helpers
    def param(self, name: str) -> float:
        return float(self.params[name][1])

    @property
    def custom_mode(self) -> int:
        return encode_mode(self.autopilot, self.airframe, self.mode)

    @property
    def airborne(self) -> bool:
        return not self.state.on_ground

    def statustext(self, severity: int, text: str) -> None:
        self.events.append(("statustext", {"severity": severity, "text": text[:50].encode()}))

    def heartbeat_now(self) -> None:
        self.events.append(("heartbeat_event", {}))

    def set_mode(self, mode: Mode, reason: str = "") -> None:
        if mode == self.mode:
            return
        self.parked = False
        self.mode = mode
        self.mode_changed_s = self.now_s
        s = self.state
        if mode in (Mode.HOLD, Mode.POSCTL, Mode.MISSION):
            z = self._fence_clamp(s.z_m) if self.cfg.limits.fence else s.z_m
            self.hold_enu_m = (s.x_m, s.y_m, z)
        if mode == Mode.OFFBOARD:
            # ArduPilot enters GUIDED stopped unless a fresh velocity command is waiting
            self.guided_stopped = not self.is_px4 and \
                self.setpoint_age_s() > self.param("GUID_TIMEOUT")
            self.hold_enu_m = (s.x_m, s.y_m, s.z_m)
            self.plane_heading_rad = None
        if reason:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, reason)
        self.heartbeat_now()

    def set_armed(self, armed: bool, reason: str = "") -> None:
        if armed == self.armed:
            return
        self.parked = False
        self.armed = armed
        self.armed_s = self.now_s
        if armed:
            self.landed_s = None
        self.statustext(mavlink.MAV_SEVERITY_INFO, reason or ("Armed" if armed else "Disarmed"))
        self.heartbeat_now()

    def prearm_failures(self) -> list[str]:
        out = sorted(self.faults)
        if self.state.crashed:
            out.append("crashed")
        return out

    def _inside_fence(self, z_m: float) -> bool:
        lim = self.cfg.limits
        return lim.h_min_m <= z_m <= lim.h_max_m

    def _fence_clamp(self, z_m: float) -> float:
        lim = self.cfg.limits
        return min(max(z_m, lim.h_min_m), lim.h_max_m) if self.fence_inside else z_m

    def record_setpoint_rate(self, now_s: float) -> None:
        self._sp_window_count += 1
        if now_s - self._sp_window_start_s >= 1.0:
            dt = now_s - self._sp_window_start_s
            self.counters.setpoint_rate_hz = self._sp_window_count / dt
            self._sp_window_start_s, self._sp_window_count = now_s, 0

    def setpoint_age_s(self) -> float:
        return self.now_s - self.setpoint_s

    # ------------------------------------------------------------------ incoming
    def handle(self, msg, now_s: float) -> list[Spec]:
        """Replies to one decoded message (already checked as addressed to us)."""
        self.now_s = now_s
        return commands.dispatch(self, msg)

    # ------------------------------------------------------------------ tick
    def update(self, now_s: float, dt_s: float) -> None:
        """Advance failsafes, mode logic and the physics by dt_s (mission seconds)."""
        self.now_s = now_s
        if now_s - self._sp_window_start_s > 2.0:
            self.counters.setpoint_rate_hz = 0.0
            self._sp_window_start_s, self._sp_window_count = now_s, 0
        self._check_failsafes()
        if self.parked:
            return  # the state holds: no physics, no wind, until the takeover
        vx, vy, vz = self._command()
        wx, wy = self.wind.sample(dt_s)
        cmd = Command(vx, vy, vz, motors_on=self.armed, wind_x_mps=wx, wind_y_mps=wy)
        was_airborne = self.airborne
        self.state = step(self.state, cmd, dt_s, self.dyn)
        self._after_step(was_airborne)

    def _check_failsafes(self) -> None:
        if self.mode == Mode.OFFBOARD and self.armed:
            if self.is_px4:
                if self.setpoint_age_s() > self.param("COM_OF_LOSS_T"):
                    self.failsafe = "offboard loss"
                    action = int(self.param("COM_OBL_RC_ACT"))
                    target = {3: Mode.RTL, 4: Mode.LAND, 6: Mode.LAND, 7: Mode.LAND}.get(
                        action, Mode.HOLD)
                    self.set_mode(target, "Failsafe: offboard control lost")
            elif not self.is_fw and not self.guided_stopped and \
                    self.setpoint_age_s() > self.param("GUID_TIMEOUT"):
                self.guided_stopped = True
                self.guided_stop_s = self.now_s
                s = self.state
                self.hold_enu_m = (s.x_m, s.y_m, s.z_m)
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "Guided: velocity timeout, stopping")
        if self.cfg.limits.fence and self.airborne:
            self._check_fence()

    def _check_fence(self) -> None:
        """Altitude fence [h_min, h_max], armed once the vehicle has been inside it."""
        s = self.state
        if self._inside_fence(s.z_m):
            self.fence_inside = True
            return
        if not self.fence_inside or self.mode == Mode.LAND:
            return
        target_z = self._fence_clamp(s.z_m)
        if self.mode == Mode.HOLD and abs(self.hold_enu_m[2] - target_z) <= 1.0:
            return  # already holding at the fence: flying back inside
        self.failsafe = "geofence"
        self.set_mode(Mode.HOLD, f"Geofence breached: altitude {s.z_m:.0f} m")
        self.hold_enu_m = (s.x_m, s.y_m, target_z)

    def _command(self) -> tuple[float, float, float]:
        """The ENU velocity the inner loops ask for in the current mode."""
        s, d = self.state, self.dyn
        if not self.armed or s.crashed:
            return (0.0, 0.0, 0.0)
        vz_max = d.v_max_mps if self.is_fw else d.vz_up_max_mps
        if self.mode == Mode.OFFBOARD:
            if self.is_fw and not self.is_px4:
                return self._plane_guided()
            if self.setpoint_ned_mps is not None and not self.guided_stopped:
                n, e, dn = self.setpoint_ned_mps
                return (e, n, -dn)
            return self._hold(self.hold_enu_m)
        if self.mode == Mode.TAKEOFF:
            if self.is_fw:
                v = self.cruise_mps
                return (v * math.cos(s.psi_rad), v * math.sin(s.psi_rad), vz_max)
            hx, hy, _ = self.hold_enu_m
            vx, vy = guidance.goto_velocity(s.x_m, s.y_m, hx, hy, 1.0)
            return (vx, vy, guidance.altitude_rate(s.z_m, self.takeoff_z_m + 1.0, vz_max))
        if self.mode == Mode.RTL:
            hx, hy, _ = self.home_enu_m
            rtl_z = max(s.z_m, self._rtl_alt_m())
            if self.is_fw:
                return self._loiter(hx, hy, rtl_z)
            vx, vy = guidance.goto_velocity(s.x_m, s.y_m, hx, hy, self.cruise_mps)
            return (vx, vy, guidance.altitude_rate(s.z_m, rtl_z, vz_max))
        if self.mode == Mode.LAND:
            if self.is_fw:
                if s.on_ground:
                    return (0.0, 0.0, 0.0)
                v = d.v_min_mps
                return (v * math.cos(s.psi_rad), v * math.sin(s.psi_rad),
                        -v * math.tan(math.radians(3.0)))
            hx, hy, _ = self.hold_enu_m
            vx, vy = guidance.goto_velocity(s.x_m, s.y_m, hx, hy, 1.0)
            return (vx, vy, -self._land_speed_mps())
        return self._hold(self.hold_enu_m)

    def _hold(self, p: tuple[float, float, float]) -> tuple[float, float, float]:
        s = self.state
        if s.on_ground:
            return (0.0, 0.0, 0.0)
        if self.is_fw:
            return self._loiter(p[0], p[1], p[2])
        vx, vy = guidance.goto_velocity(s.x_m, s.y_m, p[0], p[1], self.cruise_mps)
        return (vx, vy, guidance.altitude_rate(s.z_m, p[2], self.dyn.vz_up_max_mps))

    def _loiter(self, cx: float, cy: float, z: float) -> tuple[float, float, float]:
        s = self.state
        v = max(self.dyn.v_min_mps, min(self.cruise_mps, self.dyn.v_max_mps))
        r = guidance.loiter_radius_m(self._loiter_param_m(), v, self.dyn.omega_max_rad_s)
        vx, vy = guidance.loiter_velocity(s.x_m, s.y_m, cx, cy, r, v, s.psi_rad)
        return (vx, vy, guidance.altitude_rate(s.z_m, z, v * math.tan(self.dyn.gamma_max_rad)))

    def _plane_guided(self) -> tuple[float, float, float]:
        s = self.state
        if self.plane_heading_rad is not None:
            v = self.cruise_mps
            return (v * math.cos(self.plane_heading_rad), v * math.sin(self.plane_heading_rad),
                    guidance.altitude_rate(s.z_m, self.hold_enu_m[2], v))
        return self._loiter(*self.hold_enu_m)

    def _loiter_param_m(self) -> float:
        return self.param("NAV_LOITER_RAD") if self.is_px4 else 80.0

    def _rtl_alt_m(self) -> float:
        return self.param("RTL_RETURN_ALT") if self.is_px4 else self.param("RTL_ALT") / 100.0

    def _land_speed_mps(self) -> float:
        return self.param("MPC_LAND_SPEED") if self.is_px4 else self.param("LAND_SPEED") / 100.0

    def _after_step(self, was_airborne: bool) -> None:
        s = self.state
        if s.crashed:
            if self.armed:
                self.failsafe = "crashed"
                self.armed = False
                self.statustext(mavlink.MAV_SEVERITY_EMERGENCY, "Crash detected: ground impact")
                self.heartbeat_now()
            return
        if self.mode == Mode.TAKEOFF and s.z_m >= self.takeoff_z_m - 0.3:
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
            if self.is_px4 or self.is_fw:
                self.set_mode(Mode.HOLD)
            else:  # ArduCopter takes off in GUIDED and hovers there
                self.mode = Mode.OFFBOARD
                self.mode_changed_s = self.now_s
                self.guided_stopped = True
                self.hold_enu_m = (s.x_m, s.y_m, self.takeoff_z_m)
                self.heartbeat_now()
        if self.is_fw is False and self.mode == Mode.RTL:
            hx, hy, _ = self.home_enu_m
            if math.hypot(s.x_m - hx, s.y_m - hy) < 1.0:
                self.set_mode(Mode.LAND)
                self.hold_enu_m = (hx, hy, 0.0)
        if was_airborne and s.on_ground:
            self.landed_s = self.now_s
            self.statustext(mavlink.MAV_SEVERITY_INFO, "Landing detected")
            if self.mode != Mode.LAND:
                self.set_mode(Mode.LAND)
        if self.armed and s.on_ground and s.v_mps < 0.5:
            if self.landed_s is not None:
                delay = self.param("COM_DISARM_LAND") if self.is_px4 else self.param("DISARM_DELAY")
                if self.now_s - self.landed_s >= delay:
                    self.set_armed(False, "Disarmed by landing")
                    self.set_mode(Mode.HOLD)
            elif self.is_px4 and self.mode != Mode.TAKEOFF and \
                    self.now_s - self.armed_s >= self.param("COM_DISARM_PRFLT"):
                self.set_armed(False, "Disarmed: no takeoff")
