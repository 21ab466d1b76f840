"""Field / SITL run configuration: the file `companion run CONFIG` reads.

Owns the schema of `configs/field/*.toml` — the mission (a scenario file), each vehicle
(connection URL, sysid, autopilot dialect, airframe), the companion's own MAVLink identity,
the bus, the failsafe timeouts, how the airframes follow a setpoint (`[response]`) — and
its validation at one boundary: every error names the file, the dotted key path and the
reason (`ConfigError`). The runtime receives plain frozen values.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.errors import ConfigError

AUTOPILOTS = ("px4", "ardupilot")
AIRFRAMES = ("fixed-wing", "multirotor")
URL_SCHEMES = ("udpin://", "udpout://", "tcp://", "serial://")
BUS_SCHEMES = ("memory", "mqtt")


@dataclass(frozen=True)
class VehicleConfig:
    id: str
    url: str
    sysid: int
    autopilot: str = "px4"
    airframe: str = "fixed-wing"
    compid: int = 1


@dataclass(frozen=True)
class BusConfig:
    url: str = "memory://"
    username: str | None = None
    password: str | None = None
    password_file: Path | None = None  # read when connecting, so a config checks anywhere
    keepalive_s: float = 5.0
    tcp_nodelay: bool = True

    def resolve_password(self) -> str | None:
        """The password, read from `password_file` if one is configured."""
        if self.password_file is None:
            return self.password
        try:
            return self.password_file.read_text(encoding="utf-8").strip()
        except OSError as err:
            raise ConfigError(str(self.password_file), "bus.password_file",
                              f"cannot read the password file: {err.strerror}") from err

    @property
    def kind(self) -> str:
        return self.url.split("://", 1)[0]

    @property
    def host_port(self) -> tuple[str, int]:
        rest = self.url.split("://", 1)[1].rstrip("/")
        host, _, port = rest.rpartition(":")
        return (host or "127.0.0.1", int(port) if port else 1883)


@dataclass(frozen=True)
class FailsafeConfig:
    link_timeout_s: float = 3.0  # a vehicle silent this long is lost (MAVSDK's 3 s rule)
    peer_state_timeout_s: float = 2.0  # a peer's bus state older than this is stale
    bus_lost_hold_s: float = 5.0  # keep flying on the last team state this long, then hold
    target_lost_predict_s: float = 30.0  # fly the prediction, then loiter over the estimate
    plan_deadline_s: float = 0.5  # a setpoint older than this is never re-sent: hold instead


@dataclass(frozen=True)
class ResponseConfig:
    """How the airframes follow a velocity setpoint: the escape guard's vehicle model
    (companion/planner/escape_lagged.py; the tick is 1 / plan_rate_hz). Defaults: the
    bundled emulator's fixed wing (sim_vehicle/dynamics.py); fit them to a real airframe."""

    accel_max_mps2: float = 5.0
    tau_v_s: float = 1.0
    tau_psi_s: float = 0.5
    tau_gamma_s: float = 0.5
    # telemetry sample → its answer in effect at the vehicle, outside the companion
    # (telemetry age, link, autopilot), wall seconds; the runtime adds its own measured
    # delay (telemetry → setpoint sent, p90 of the last plans). The demo's emulators on
    # 2 cores: 0–0.012 s in all, fitted by scripts/fit_latency.py (docs/runtime.md)
    latency_s: float = 0.01


@dataclass(frozen=True)
class RunConfig:
    source: str
    scenario_path: Path
    mission: str | None
    vehicles: tuple[VehicleConfig, ...]
    bus: BusConfig = field(default_factory=BusConfig)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)
    response: ResponseConfig = field(default_factory=ResponseConfig)
    companion_sysid: int = 245
    companion_compid: int = 191
    setpoint_rate_hz: float = 20.0
    plan_rate_hz: float = 10.0
    speed_factor: float = 1.0
    duration_s: float | None = None
    out: str | None = None
    cpu_latency_us: int | None = None  # PM QoS request while flying (runtime/latency.py)
    plan_in_worker: bool = False  # the planner step in a worker process (plan_worker.py)

    def vehicle(self, vehicle_id: str) -> VehicleConfig:
        for v in self.vehicles:
            if v.id == vehicle_id:
                return v
        known = ", ".join(v.id for v in self.vehicles)
        raise ConfigError(self.source, "vehicle", f"no vehicle {vehicle_id!r} (known: {known})")


class _Reader:
    """Typed access to a TOML table that reports file + dotted path on every error."""

    def __init__(self, source: str, table: Mapping[str, Any], path: str) -> None:
        self.source, self.table, self.path = source, table, path
        self.used: set[str] = set()

    def _key(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, reason: str) -> ConfigError:
        return ConfigError(self.source, self._key(key), reason)

    def get(self, key: str, kind: type | tuple[type, ...], default: Any = ..., *,
            required: bool = False) -> Any:
        self.used.add(key)
        if key not in self.table:
            if required or default is ...:
                raise self.error(key, "missing required key")
            return default
        value = self.table[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if float in kinds and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(value, bool) and bool not in kinds:
            raise self.error(key, f"expected {_names(kinds)}, got a boolean")
        if not isinstance(value, kinds):
            raise self.error(key, f"expected {_names(kinds)}, got {type(value).__name__}")
        if isinstance(value, float) and not math.isfinite(value):
            raise self.error(key, "must be a finite number")
        return value

    def positive(self, key: str, default: float) -> float:
        value = self.get(key, float, default)
        if value <= 0:
            raise self.error(key, f"must be > 0, got {value}")
        return value

    def finish(self) -> None:
        extra = sorted(set(self.table) - self.used)
        if extra:
            raise self.error(extra[0], "unknown key")


def _names(kinds: tuple[type, ...]) -> str:
    return " or ".join({float: "number", int: "integer", str: "string", bool: "boolean",
                        dict: "table", list: "array"}.get(k, k.__name__) for k in kinds)


def load_run_config(path: str | Path) -> RunConfig:
    """Read and validate a run config file (paths inside are relative to the file)."""
    path = Path(path)
    source = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ConfigError(source, "", "file not found") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(source, "", f"not valid TOML: {err}") from err
    return run_config_from_dict(data, source=source, base_dir=path.parent)


def run_config_from_dict(data: Mapping[str, Any], *, source: str = "<string>",
                         base_dir: Path | None = None) -> RunConfig:
    base_dir = base_dir or Path.cwd()
    top = _Reader(source, data, "")
    mission = _Reader(source, top.get("mission", dict, required=True), "mission")
    scenario = mission.get("scenario", str, required=True)
    scenario_path = (base_dir / scenario).resolve()
    if not scenario_path.is_file():
        raise mission.error("scenario", f"scenario file {scenario_path} does not exist")
    mission_name = mission.get("name", str, None)
    speed_factor = mission.positive("speed_factor", 1.0)
    duration = mission.get("duration_s", float, None)
    if duration is not None and duration <= 0:
        raise mission.error("duration_s", f"must be > 0, got {duration}")
    out = mission.get("out", str, None)
    mission.finish()

    comp = _Reader(source, top.get("companion", dict, {}), "companion")
    sysid = comp.get("sysid", int, 245)
    if not 1 <= sysid <= 255:
        raise comp.error("sysid", f"must be within 1..255, got {sysid}")
    compid = comp.get("compid", int, 191)
    if not 1 <= compid <= 255:
        raise comp.error("compid", f"must be within 1..255, got {compid}")
    rate = comp.positive("setpoint_rate_hz", 20.0)
    if rate < 10:
        raise comp.error("setpoint_rate_hz", f"must be ≥ 10 Hz (PX4 offboard needs a "
                         f"steady stream), got {rate}")
    plan_rate = comp.positive("plan_rate_hz", 10.0)
    if plan_rate > rate:
        raise comp.error("plan_rate_hz", f"must not exceed setpoint_rate_hz ({rate:g} Hz): "
                         f"got {plan_rate:g}")
    cpu_latency_us = comp.get("cpu_latency_us", int, None)
    if cpu_latency_us is not None and not 0 <= cpu_latency_us <= 2_000_000_000:
        raise comp.error("cpu_latency_us", f"must be within 0..2000000000 µs, got "
                         f"{cpu_latency_us}")
    plan_in_worker = comp.get("plan_in_worker", bool, False)
    comp.finish()

    bus_r = _Reader(source, top.get("bus", dict, {}), "bus")
    bus_url = bus_r.get("url", str, "memory://")
    if bus_url.split("://", 1)[0] not in BUS_SCHEMES or "://" not in bus_url:
        raise bus_r.error("url", f"expected memory:// or mqtt://host:port, got {bus_url!r}")
    password = bus_r.get("password", str, None)
    password_file = bus_r.get("password_file", str, None)
    if password is not None and password_file is not None:
        raise bus_r.error("password_file", "give password or password_file, not both")
    bus = BusConfig(url=bus_url, username=bus_r.get("username", str, None), password=password,
                    password_file=(base_dir / password_file) if password_file else None,
                    keepalive_s=bus_r.positive("keepalive_s", 5.0),
                    tcp_nodelay=bus_r.get("tcp_nodelay", bool, True))
    if bus.kind == "mqtt":
        try:
            bus.host_port  # noqa: B018 - validates the port
        except ValueError as err:
            raise bus_r.error("url", f"bad port in {bus_url!r}") from err
    bus_r.finish()

    fs_r = _Reader(source, top.get("failsafe", dict, {}), "failsafe")
    defaults = FailsafeConfig()
    failsafe = FailsafeConfig(**{name: fs_r.positive(name, getattr(defaults, name))
                                 for name in defaults.__dataclass_fields__})
    fs_r.finish()

    rs_r = _Reader(source, top.get("response", dict, {}), "response")
    rdef = ResponseConfig()
    response = ResponseConfig(**{name: rs_r.positive(name, getattr(rdef, name))
                                 for name in rdef.__dataclass_fields__ if name != "latency_s"},
                              latency_s=rs_r.get("latency_s", float, rdef.latency_s))
    if response.latency_s < 0:
        raise rs_r.error("latency_s", f"must be ≥ 0, got {response.latency_s}")
    rs_r.finish()

    raw_vehicles = top.get("vehicle", list, required=True)
    if not raw_vehicles:
        raise top.error("vehicle", "at least one [[vehicle]] is needed")
    vehicles = []
    for i, raw in enumerate(raw_vehicles):
        if not isinstance(raw, dict):
            raise top.error(f"vehicle[{i}]", "expected a table ([[vehicle]])")
        r = _Reader(source, raw, f"vehicle[{i}]")
        vid = r.get("id", str, required=True)
        url = r.get("url", str, required=True)
        if not url.startswith(URL_SCHEMES):
            raise r.error("url", f"expected one of {', '.join(URL_SCHEMES)}…, got {url!r}")
        vsys = r.get("sysid", int, i + 1)
        if not 1 <= vsys <= 255:
            raise r.error("sysid", f"must be within 1..255, got {vsys}")
        autopilot = r.get("autopilot", str, "px4")
        if autopilot not in AUTOPILOTS:
            raise r.error("autopilot", f"expected one of {AUTOPILOTS}, got {autopilot!r}")
        airframe = r.get("airframe", str, "fixed-wing")
        if airframe not in AIRFRAMES:
            raise r.error("airframe", f"expected one of {AIRFRAMES}, got {airframe!r}")
        vcomp = r.get("compid", int, 1)
        r.finish()
        vehicles.append(VehicleConfig(vid, url, vsys, autopilot, airframe, vcomp))
    ids = [v.id for v in vehicles]
    for i, v in enumerate(vehicles):
        if ids.index(v.id) != i:
            raise top.error(f"vehicle[{i}].id", f"duplicate vehicle id {v.id!r}")
        if [w.sysid for w in vehicles].index(v.sysid) != i:
            raise top.error(f"vehicle[{i}].sysid", f"duplicate sysid {v.sysid}")
        if v.sysid == sysid:
            raise top.error(f"vehicle[{i}].sysid", f"sysid {v.sysid} is the companion's own")
    top.finish()
    return RunConfig(source=source, scenario_path=scenario_path, mission=mission_name,
                     vehicles=tuple(vehicles), bus=bus, failsafe=failsafe, response=response,
                     companion_sysid=sysid, companion_compid=compid, setpoint_rate_hz=rate,
                     plan_rate_hz=plan_rate, speed_factor=speed_factor, duration_s=duration,
                     out=out, cpu_latency_us=cpu_latency_us, plan_in_worker=plan_in_worker)
