"""Point-mass flight dynamics of one emulated vehicle (eq. (1) of the paper), pure.

Frame: the mission ENU frame (x east, y north, z up, metres); heading `psi_rad` is the
paper's psi = atan2(y_dot, x_dot), counter-clockwise from east. The state is the paper's
3-DOF point mass: position, horizontal speed v, heading psi, flight-path angle gamma
(vertical speed = v tan gamma for a fixed-wing).

`step(state, command, dt_s, params) -> state` follows a commanded ENU velocity with
first-order lags and honours eq. (3):
- fixed-wing: v in [v_min, v_max] whenever airborne (never below v_min), |psi_dot| <=
  omega_max, gamma in [gamma_min, gamma_max], |v_dot| <= accel_max;
- multirotor: the horizontal velocity vector follows the command with a first-order lag
  and an acceleration limit, down to hover (v_min is 0), vertical speed within
  [-vz_down_max, vz_up_max]; heading follows the velocity (omega_max and the gamma range
  apply to fixed-wings only: a multirotor reverses by braking through hover).
Wind (from `WindModel`, seeded) is added to the ground velocity. Touching the ground
faster than `touchdown_descent_max_mps` (or a fixed-wing touching down faster than its
`touchdown_speed_max_mps`) is a crash: the state freezes with `crashed=True`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_MPS2 = 9.80665
FIXED_WING = "fixed-wing"
MULTIROTOR = "multirotor"
AIRFRAMES = (FIXED_WING, MULTIROTOR)


@dataclass(frozen=True, slots=True)
class DynamicsParams:
    """Limits and time constants; angles in radians, rates per second."""

    airframe: str = FIXED_WING
    v_min_mps: float = 30.0
    v_max_mps: float = 70.0
    omega_max_rad_s: float = math.radians(30.0)
    gamma_min_rad: float = math.radians(-30.0)
    gamma_max_rad: float = math.radians(30.0)
    accel_max_mps2: float = 5.0
    tau_v_s: float = 1.0
    tau_psi_s: float = 0.5
    tau_gamma_s: float = 0.5
    vz_up_max_mps: float = 3.0
    vz_down_max_mps: float = 2.0
    ground_z_m: float = 0.0
    touchdown_descent_max_mps: float = 3.0
    touchdown_speed_max_mps: float = 40.0

    def __post_init__(self) -> None:
        if self.airframe not in AIRFRAMES:
            raise ValueError(f"airframe must be one of {AIRFRAMES}, got {self.airframe!r}")
        if not 0.0 <= self.v_min_mps <= self.v_max_mps:
            raise ValueError(
                f"speed limits need 0 <= v_min <= v_max, got {self.v_min_mps}, {self.v_max_mps}"
            )
        if not self.gamma_min_rad < 0.0 < self.gamma_max_rad:
            raise ValueError("gamma limits need gamma_min < 0 < gamma_max")
        if self.omega_max_rad_s <= 0.0 or self.accel_max_mps2 <= 0.0:
            raise ValueError("omega_max and accel_max must be > 0")


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Kinematic state in the mission ENU frame."""

    x_m: float
    y_m: float
    z_m: float
    v_mps: float = 0.0  # horizontal airspeed
    psi_rad: float = 0.0  # heading, CCW from east
    gamma_rad: float = 0.0  # flight-path angle
    vz_mps: float = 0.0  # vertical speed (up), = v tan(gamma) for a fixed-wing
    on_ground: bool = True
    crashed: bool = False
    wind_x_mps: float = 0.0  # the wind applied on the last step (ground vel = air + wind)
    wind_y_mps: float = 0.0

    @property
    def velocity_enu_mps(self) -> tuple[float, float, float]:
        """Ground velocity (east, north, up) in m/s."""
        return (
            self.v_mps * math.cos(self.psi_rad) + self.wind_x_mps,
            self.v_mps * math.sin(self.psi_rad) + self.wind_y_mps,
            self.vz_mps,
        )

    @property
    def position_enu_m(self) -> tuple[float, float, float]:
        return (self.x_m, self.y_m, self.z_m)


@dataclass(frozen=True, slots=True)
class Command:
    """What drives one step: the commanded ENU velocity, motors on/off, the wind."""

    vx_enu_mps: float = 0.0
    vy_enu_mps: float = 0.0
    vz_enu_mps: float = 0.0
    motors_on: bool = True
    wind_x_mps: float = 0.0
    wind_y_mps: float = 0.0


def wrap_pi(angle_rad: float) -> float:
    """Wrap to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def step(state: VehicleState, command: Command, dt_s: float, p: DynamicsParams) -> VehicleState:
    """Advance `state` by `dt_s` seconds under `command` (pure)."""
    if state.crashed or dt_s <= 0.0:
        return state
    if not command.motors_on:
        return _step_unpowered(state, command, dt_s, p)
    if p.airframe == FIXED_WING:
        return _step_fixed_wing(state, command, dt_s, p)
    return _step_multirotor(state, command, dt_s, p)


def _step_unpowered(s: VehicleState, c: Command, dt: float, p: DynamicsParams) -> VehicleState:
    if s.on_ground:
        return VehicleState(s.x_m, s.y_m, s.z_m, 0.0, s.psi_rad, 0.0, 0.0, True, False)
    vz = s.vz_mps - G_MPS2 * dt
    return _integrate(s, s.v_mps, s.psi_rad, math.atan2(vz, max(s.v_mps, 1e-9)), vz, c, dt, p)


def _step_fixed_wing(s: VehicleState, c: Command, dt: float, p: DynamicsParams) -> VehicleState:
    vh_cmd = math.hypot(c.vx_enu_mps, c.vy_enu_mps)
    psi_cmd = math.atan2(c.vy_enu_mps, c.vx_enu_mps) if vh_cmd > 1e-6 else s.psi_rad
    if s.on_ground:
        # take-off / roll-out: no v_min on the runway; lift off only at or above v_min
        v_cmd = _clip(vh_cmd, 0.0, p.v_max_mps)
    else:
        v_cmd = _clip(vh_cmd, p.v_min_mps, p.v_max_mps)
    dv = _clip((v_cmd - s.v_mps) / p.tau_v_s, -p.accel_max_mps2, p.accel_max_mps2)
    v = s.v_mps + dv * dt
    v = _clip(v, 0.0 if s.on_ground else p.v_min_mps, p.v_max_mps)
    psi_rate = _clip(wrap_pi(psi_cmd - s.psi_rad) / p.tau_psi_s, -p.omega_max_rad_s,
                     p.omega_max_rad_s)
    if s.on_ground and v < 1.0:
        psi_rate = 0.0  # no turning while standing
    psi = wrap_pi(s.psi_rad + psi_rate * dt)
    gamma_cmd = _clip(math.atan2(c.vz_enu_mps, max(v, 1e-6)), p.gamma_min_rad, p.gamma_max_rad)
    if s.on_ground and (v < p.v_min_mps or gamma_cmd <= 0.0):
        gamma_cmd = 0.0
    gamma = s.gamma_rad + (gamma_cmd - s.gamma_rad) * min(1.0, dt / p.tau_gamma_s)
    gamma = _clip(gamma, p.gamma_min_rad, p.gamma_max_rad)
    if s.on_ground and gamma < 0.0:
        gamma = 0.0
    return _integrate(s, v, psi, gamma, v * math.tan(gamma), c, dt, p)


def _step_multirotor(s: VehicleState, c: Command, dt: float, p: DynamicsParams) -> VehicleState:
    vx = s.v_mps * math.cos(s.psi_rad)
    vy = s.v_mps * math.sin(s.psi_rad)
    cx, cy = c.vx_enu_mps, c.vy_enu_mps
    ch = math.hypot(cx, cy)
    if ch > p.v_max_mps:
        cx, cy = cx * p.v_max_mps / ch, cy * p.v_max_mps / ch
    cz = _clip(c.vz_enu_mps, -p.vz_down_max_mps, p.vz_up_max_mps)
    if s.on_ground and cz <= 0.0:
        return VehicleState(s.x_m, s.y_m, s.z_m, 0.0, s.psi_rad, 0.0, 0.0, True, False)
    ax = (cx - vx) / p.tau_v_s
    ay = (cy - vy) / p.tau_v_s
    az = (cz - s.vz_mps) / p.tau_v_s
    a = math.sqrt(ax * ax + ay * ay + az * az)
    if a > p.accel_max_mps2:
        k = p.accel_max_mps2 / a
        ax, ay, az = ax * k, ay * k, az * k
    vx += ax * dt
    vy += ay * dt
    vz = _clip(s.vz_mps + az * dt, -p.vz_down_max_mps, p.vz_up_max_mps)
    v = math.hypot(vx, vy)
    psi = math.atan2(vy, vx) if v > 0.05 else s.psi_rad
    return _integrate(s, v, psi, math.atan2(vz, max(v, 1e-9)), vz, c, dt, p)


def _integrate(s: VehicleState, v: float, psi: float, gamma: float, vz: float, c: Command,
               dt: float, p: DynamicsParams) -> VehicleState:
    wx, wy = (0.0, 0.0) if s.on_ground else (c.wind_x_mps, c.wind_y_mps)
    x = s.x_m + (v * math.cos(psi) + wx) * dt
    y = s.y_m + (v * math.sin(psi) + wy) * dt
    z = s.z_m + vz * dt
    if z > p.ground_z_m + 1e-6:
        return VehicleState(x, y, z, v, psi, gamma, vz, False, False, wx, wy)
    if s.on_ground:
        return VehicleState(x, y, p.ground_z_m, v, psi, 0.0, 0.0, True, False)
    # touchdown: gentle enough, or a crash
    too_fast = -vz > p.touchdown_descent_max_mps or (
        p.airframe == FIXED_WING and v > p.touchdown_speed_max_mps
    ) or (p.airframe == MULTIROTOR and v > 3.0)
    if too_fast:
        return VehicleState(x, y, p.ground_z_m, 0.0, psi, 0.0, 0.0, True, True)
    v_left = v if p.airframe == FIXED_WING else 0.0
    return VehicleState(x, y, p.ground_z_m, v_left, psi, 0.0, 0.0, True, False)


class WindModel:
    """Constant mean wind plus a first-order Gauss-Markov gust, from a seeded Generator.

    `sample(dt_s)` returns the horizontal wind (east, north) in m/s; the same seed gives the
    same wind sequence on every machine.
    """

    def __init__(self, mean_enu_mps: tuple[float, float] = (0.0, 0.0), gust_std_mps: float = 0.0,
                 tau_s: float = 5.0, rng: np.random.Generator | None = None) -> None:
        self.mean_enu_mps = (float(mean_enu_mps[0]), float(mean_enu_mps[1]))
        self.gust_std_mps = float(gust_std_mps)
        self.tau_s = float(tau_s)
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._gust = [0.0, 0.0]

    def sample(self, dt_s: float) -> tuple[float, float]:
        if self.gust_std_mps > 0.0:
            a = math.exp(-dt_s / self.tau_s)
            b = self.gust_std_mps * math.sqrt(1.0 - a * a)
            n = self._rng.standard_normal(2)
            self._gust = [a * self._gust[0] + b * n[0], a * self._gust[1] + b * n[1]]
        return (self.mean_enu_mps[0] + self._gust[0], self.mean_enu_mps[1] + self._gust[1])
