"""Emulator configuration: limits, start states and per-vehicle settings, validated here.

Reads the scenario TOML itself (tomllib; never `companion`): `[scenario].origin`,
`[limits]` and each `[[uav]]`'s `start` (mission ENU metres) and `heading_deg` (the
paper's psi: degrees counter-clockwise from east, as in spec/scenario.md's frame).
Missing `[limits]` keys take the paper's Table 2 values. Errors name the file, the dotted
key and the reason (`SimConfigError`).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from sim_vehicle.dynamics import AIRFRAMES, FIXED_WING, MULTIROTOR, DynamicsParams

PX4 = "px4"
ARDUPILOT = "ardupilot"
AUTOPILOTS = (PX4, ARDUPILOT)
PX4_SITL_HOME = (47.397742, 8.545594, 488.0)  # lat_deg, lon_deg, alt_m


class SimConfigError(ValueError):
    """A configuration error: what, where (file and dotted key), why."""

    def __init__(self, source: str, path: str, reason: str) -> None:
        super().__init__(f"{source}: {path}: {reason}")
        self.source, self.path, self.reason = source, path, reason


@dataclass(frozen=True)
class Limits:
    """Eq. (3) limits (Table 2 defaults). h_min/h_max are the geofence when `fence` is set."""

    v0_mps: float = 50.0
    v_min_mps: float = 30.0
    v_max_mps: float = 70.0
    omega_max_dps: float = 30.0
    gamma_min_deg: float = -30.0
    gamma_max_deg: float = 30.0
    h_min_m: float = 200.0
    h_max_m: float = 3000.0
    fence: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.v_min_mps <= self.v0_mps <= self.v_max_mps:
            raise ValueError(f"need 0 <= v_min <= v0 <= v_max, got {self.v_min_mps}, "
                             f"{self.v0_mps}, {self.v_max_mps} m/s")
        if not self.omega_max_dps > 0.0:
            raise ValueError(f"omega_max must be > 0, got {self.omega_max_dps} deg/s")
        if not -90.0 < self.gamma_min_deg < 0.0 < self.gamma_max_deg < 90.0:
            raise ValueError(f"need -90 < gamma_min < 0 < gamma_max < 90, got "
                             f"{self.gamma_min_deg}, {self.gamma_max_deg} deg")
        if not self.h_min_m < self.h_max_m:
            raise ValueError(f"need h_min < h_max, got {self.h_min_m}, {self.h_max_m} m")

    def dynamics(self, airframe: str) -> DynamicsParams:
        if airframe == MULTIROTOR:
            # a multirotor hovers: no v_min; its speed limit is the multirotor's own
            return DynamicsParams(
                airframe=MULTIROTOR, v_min_mps=0.0,
                v_max_mps=min(self.v_max_mps, MULTIROTOR_V_MAX_MPS),
                omega_max_rad_s=math.radians(self.omega_max_dps),
                gamma_min_rad=math.radians(self.gamma_min_deg),
                gamma_max_rad=math.radians(self.gamma_max_deg), accel_max_mps2=4.0,
                tau_v_s=0.5,
            )
        return DynamicsParams(
            airframe=FIXED_WING, v_min_mps=self.v_min_mps, v_max_mps=self.v_max_mps,
            omega_max_rad_s=math.radians(self.omega_max_dps),
            gamma_min_rad=math.radians(self.gamma_min_deg),
            gamma_max_rad=math.radians(self.gamma_max_deg),
        )


#: the emulated multirotor's own speed limit (m/s), whatever the scenario allows
MULTIROTOR_V_MAX_MPS = 20.0


@dataclass(frozen=True)
class StartState:
    """Where a vehicle starts, in the mission ENU frame."""

    position_enu_m: tuple[float, float, float]
    heading_deg: float = 0.0  # psi, CCW from east
    airborne: bool = False
    # airborne only: hang here, physics paused (still talking MAVLink), until the first
    # mode change out of HOLD, i.e. a companion's takeover (`sim-vehicle --park`)
    parked: bool = False


@dataclass(frozen=True)
class VehicleConfig:
    """Everything one emulated vehicle needs."""

    index: int  # 0-based; sysid = index + 1
    autopilot: str = PX4
    airframe: str = MULTIROTOR
    bind_host: str = "127.0.0.1"
    bind_port: int = 0  # 0 = any free port (reported by the running vehicle)
    remotes: tuple[tuple[str, int], ...] = ()
    origin: tuple[float, float, float] = PX4_SITL_HOME  # mission ENU origin (lat, lon, alt)
    start: StartState = field(default_factory=lambda: StartState((0.0, 0.0, 0.0)))
    limits: Limits = field(default_factory=Limits)
    wind_mean_enu_mps: tuple[float, float] = (0.0, 0.0)
    wind_gust_std_mps: float = 0.0
    seed: int = 0
    serial: str | None = None  # "/dev/ttyX:baud": use this serial port instead of UDP

    @property
    def sysid(self) -> int:
        return self.index + 1

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOTS:
            raise SimConfigError("<config>", "autopilot", f"must be one of {AUTOPILOTS}")
        if self.airframe not in AIRFRAMES:
            raise SimConfigError("<config>", "airframe", f"must be one of {AIRFRAMES}")
        if not 0 <= self.index < 254:
            raise SimConfigError("<config>", "index", "sysid index+1 must be in 1..254")


@dataclass(frozen=True)
class ScenarioStarts:
    origin: tuple[float, float, float]
    limits: Limits
    starts: tuple[StartState, ...]


_LIMIT_KEYS = {f for f in Limits.__dataclass_fields__ if f != "fence"}


def _number(source: str, path: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise SimConfigError(source, path, f"expected a finite number, got {value!r}")
    return float(value)


def load_scenario_starts(path: str | Path) -> ScenarioStarts:
    """Origin, limits (fence on if h_min_m / h_max_m are given) and the UAV starts."""
    source = str(path)
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as err:
        raise SimConfigError(source, "<file>", f"cannot read: {err.strerror}") from err
    except tomllib.TOMLDecodeError as err:
        raise SimConfigError(source, "<file>", f"not valid TOML: {err}") from err
    origin_d = data.get("scenario", {}).get("origin", {})
    if not isinstance(origin_d, dict):
        raise SimConfigError(source, "scenario.origin", "must be a table {lat_deg, lon_deg, alt_m}")
    lat, lon, alt = (
        _number(source, f"scenario.origin.{k}", origin_d.get(k, d))
        for k, d in zip(("lat_deg", "lon_deg", "alt_m"), PX4_SITL_HOME, strict=True)
    )
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise SimConfigError(source, "scenario.origin", f"lat/lon out of range: {lat}, {lon}")
    origin = (lat, lon, alt)
    lim_d = data.get("limits", {})
    if not isinstance(lim_d, dict):
        raise SimConfigError(source, "limits", "must be a table")
    kwargs = {}
    for k, v in lim_d.items():
        if k not in _LIMIT_KEYS:
            raise SimConfigError(source, f"limits.{k}", "unknown key")
        kwargs[k] = _number(source, f"limits.{k}", v)
    # the altitude geofence is on when the scenario states h_min_m or h_max_m
    try:
        limits = Limits(**kwargs, fence="h_min_m" in kwargs or "h_max_m" in kwargs)
    except ValueError as err:
        raise SimConfigError(source, "limits", str(err)) from err
    uavs = data.get("uav", [])
    if not isinstance(uavs, list) or not uavs:
        raise SimConfigError(source, "uav", "at least one [[uav]] is required")
    starts = []
    for i, u in enumerate(uavs):
        start = u.get("start")
        if not isinstance(start, list) or len(start) != 3:
            raise SimConfigError(source, f"uav[{i}].start", "expected [x, y, z] in metres")
        x, y, z = (_number(source, f"uav[{i}].start[{j}]", c) for j, c in enumerate(start))
        pos = (x, y, z)
        heading = _number(source, f"uav[{i}].heading_deg", u.get("heading_deg", 0.0))
        starts.append(StartState(pos, heading, airborne=pos[2] > 0.5))
    return ScenarioStarts(origin, limits, tuple(starts))


def create_vehicle_configs(
    count: int, *, autopilot: str = PX4, airframe: str = MULTIROTOR,
    base_port: int = 14580, api_port: int | None = 14540, gcs_port: int | None = 14550,
    remote_host: str = "127.0.0.1", bind_host: str = "0.0.0.0",
    home: tuple[float, float, float] | None = None, scenario: str | Path | None = None,
    limits: Limits | None = None, home_spacing_m: float = 10.0, parked: bool = False,
) -> list[VehicleConfig]:
    """The PX4 SITL port convention: vehicle i binds base+i, sends to api+i and gcs.

    With `scenario`, `count` defaults to the scenario's UAVs (a larger count is an error)
    and each vehicle starts airborne where its UAV starts. Without it, vehicles stand on
    the ground at `home` (vehicle i `home_spacing_m` x i metres east). `parked`: the
    airborne starts hang there, physics paused, until their takeover (StartState.parked).
    """
    if count < 1:
        raise SimConfigError("<args>", "count", f"must be >= 1, got {count}")
    origin = home or PX4_SITL_HOME
    starts: list[StartState]
    if scenario is not None:
        sc = load_scenario_starts(scenario)
        if count > len(sc.starts):
            raise SimConfigError(str(scenario), "uav",
                                 f"--count {count} but the scenario has {len(sc.starts)} UAVs")
        origin = sc.origin
        starts = [replace(st, parked=parked and st.airborne) for st in sc.starts[:count]]
        limits = limits or sc.limits
    else:
        starts = [StartState((i * home_spacing_m, 0.0, 0.0), 0.0) for i in range(count)]
    limits = limits or Limits()
    out = []
    for i, st in enumerate(starts):
        remotes = []
        if api_port is not None:
            remotes.append((remote_host, api_port + i))
        if gcs_port is not None:
            remotes.append((remote_host, gcs_port))
        out.append(VehicleConfig(
            index=i, autopilot=autopilot, airframe=airframe, bind_host=bind_host,
            bind_port=base_port + i if base_port else 0, remotes=tuple(remotes),
            origin=origin, start=st, limits=limits, seed=i,
        ))
    return out
