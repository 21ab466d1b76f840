"""The bus message schema (spec/bus.md) and its JSON codec: bytes <-> typed values, pure.

Five kinds, each a frozen dataclass: `StateMsg`, `PlanMsg`, `TargetMsg`, `AliveMsg`,
`CommandMsg`. Every message carries the schema version (`"v": 1` on the wire), its
`sender`, a sequence number `seq` and the mission time `t_s`. Vectors are ENU tuples
(`_enu_m`, `_enu_mps`).

`encode(msg) -> bytes` validates before it writes, so whatever it produces decodes.
`decode(topic, payload, topics) -> msg` raises `BusMessageError(topic, reason, detail)`
for invalid JSON, a non-object, a wrong or missing version, missing / unknown fields,
wrong types, NaN or infinite numbers, bad values, an unknown topic, a payload over
`MAX_PAYLOAD_BYTES` and a topic whose vehicle is not the sender. `reason` is a short
code (the drop counters use it), the message says what, where and why.

Validation has two paths with one set of rules: a fast one that checks a well-formed
message with one type test per value and builds no error text, and the field-by-field
validators, which take over at the first doubt and alone produce errors (decode 0.60×,
encode 0.64× the time of the field-by-field path alone, measured interleaved;
tests/bus/test_codec_fast_path.py checks the two agree on ≈ 2300 mutations).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from companion.bus.topics import PER_VEHICLE_KINDS, Topics, check_name
from companion.errors import BusError

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 65536
"""Larger payloads are refused unread (the biggest real one, an estimate, is ~1 kB)."""

Vec3 = tuple[float, float, float]

MODES_COMMAND = ("hold", "resume", "return", "land")
ALIVE_STATUS = ("online", "offline")
TARGET_SOURCES = ("observation", "estimate")


class BusMessageError(BusError):
    """A bus message was rejected. `reason` is a short code, `detail` says why."""

    def __init__(self, topic: str, reason: str, detail: str = "") -> None:
        self.topic = topic
        self.reason = reason
        self.detail = detail
        tail = f": {detail}" if detail else ""
        super().__init__(f"bus message on {topic!r} rejected ({reason}){tail}")


@dataclass(frozen=True)
class StateMsg:
    """A vehicle's state: ENU position/velocity, heading, flight-path angle γ, mode."""

    sender: str
    seq: int
    t_s: float
    position_enu_m: Vec3
    velocity_enu_mps: Vec3
    heading_deg: float
    gamma_deg: float
    mode: str
    armed: bool
    link_ok: bool
    link_age_s: float
    kind: ClassVar[str] = "state"


@dataclass(frozen=True)
class PlanMsg:
    """The velocity ū a vehicle will fly from `position_enu_m`, valid for `horizon_s`."""

    sender: str
    seq: int
    t_s: float
    position_enu_m: Vec3
    velocity_enu_mps: Vec3
    horizon_s: float
    kind: ClassVar[str] = "plan"


@dataclass(frozen=True)
class TargetMsg:
    """A target observation (3x3 position covariance) or estimate (6x6, pos+vel)."""

    sender: str
    seq: int
    t_s: float
    source: str
    position_enu_m: Vec3
    velocity_enu_mps: Vec3 | None
    covariance: tuple[tuple[float, ...], ...]
    kind: ClassVar[str] = "target"


@dataclass(frozen=True)
class AliveMsg:
    """`online` on connect; `offline` as the Last Will and on clean exit (retained)."""

    sender: str
    seq: int
    t_s: float
    status: str
    kind: ClassVar[str] = "alive"


@dataclass(frozen=True)
class CommandMsg:
    """An operator command (hold/resume/return/land) with an id and an expiry time.

    `vehicles` empty means every vehicle.
    """

    sender: str
    seq: int
    t_s: float
    id: str
    action: str
    expires_s: float
    vehicles: tuple[str, ...] = ()
    kind: ClassVar[str] = "command"


Message = StateMsg | PlanMsg | TargetMsg | AliveMsg | CommandMsg

MESSAGE_TYPES: dict[str, type] = {
    c.kind: c for c in (StateMsg, PlanMsg, TargetMsg, AliveMsg, CommandMsg)  # type: ignore[attr-defined]
}


class _Invalid(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        self.detail = detail


# ---- field validators: (field name, raw JSON value) -> typed value, or _Invalid ----

def _float(name: str, x: Any) -> float:
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise _Invalid("wrong_type", f"{name} must be a number, got {type(x).__name__}")
    if not math.isfinite(x):
        raise _Invalid("non_finite", f"{name} is {x!r}")
    return float(x)


def _nonneg(name: str, x: Any) -> float:
    v = _float(name, x)
    if v < 0.0:
        raise _Invalid("bad_value", f"{name} must be >= 0, got {v!r}")
    return v


def _int(name: str, x: Any) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise _Invalid("wrong_type", f"{name} must be an integer, got {type(x).__name__}")
    if x < 0:
        raise _Invalid("bad_value", f"{name} must be >= 0, got {x}")
    return x


def _bool(name: str, x: Any) -> bool:
    if not isinstance(x, bool):
        raise _Invalid("wrong_type", f"{name} must be true/false, got {type(x).__name__}")
    return x


def _str(name: str, x: Any) -> str:
    if not isinstance(x, str) or not x or len(x) > 64:
        raise _Invalid("wrong_type", f"{name} must be a non-empty string (<= 64 chars)")
    return x


def _ident(name: str, x: Any) -> str:
    try:
        return check_name(name, x)
    except BusError as err:
        raise _Invalid("wrong_type", str(err)) from None


def _one_of(options: tuple[str, ...]) -> Callable[[str, Any], str]:
    def check(name: str, x: Any) -> str:
        if x not in options:
            raise _Invalid("bad_value", f"{name} must be one of {options}, got {x!r}")
        return str(x)

    return check


def _vec3(name: str, x: Any) -> Vec3:
    if not isinstance(x, list | tuple) or len(x) != 3:
        raise _Invalid("wrong_type", f"{name} must be a list of 3 numbers")
    a, b, c = (_float(f"{name}[{i}]", v) for i, v in enumerate(x))
    return (a, b, c)


def _opt_vec3(name: str, x: Any) -> Vec3 | None:
    return None if x is None else _vec3(name, x)


def _matrix(name: str, x: Any) -> tuple[tuple[float, ...], ...]:
    if not isinstance(x, list | tuple) or len(x) not in (3, 6):
        raise _Invalid("wrong_type", f"{name} must be a 3x3 or 6x6 list of rows")
    n = len(x)
    rows = []
    for i, row in enumerate(x):
        if not isinstance(row, list | tuple) or len(row) != n:
            raise _Invalid("wrong_type", f"{name}[{i}] must have {n} numbers")
        rows.append(tuple(_float(f"{name}[{i}][{j}]", v) for j, v in enumerate(row)))
    for i in range(n):
        if rows[i][i] < 0.0:
            raise _Invalid("bad_value", f"{name}[{i}][{i}] (a variance) is negative")
        for j in range(i):
            if abs(rows[i][j] - rows[j][i]) > 1e-9 * (1.0 + abs(rows[i][j])):
                raise _Invalid("bad_value", f"{name} is not symmetric at [{i}][{j}]")
    return tuple(rows)


def _idents(name: str, x: Any) -> tuple[str, ...]:
    if not isinstance(x, list | tuple):
        raise _Invalid("wrong_type", f"{name} must be a list of vehicle ids")
    return tuple(_ident(f"{name}[{i}]", v) for i, v in enumerate(x))


_COMMON = {"sender": _ident, "seq": _int, "t_s": _float}

_SCHEMAS: dict[str, dict[str, Callable[[str, Any], Any]]] = {
    "state": {
        **_COMMON, "position_enu_m": _vec3, "velocity_enu_mps": _vec3, "heading_deg": _float,
        "gamma_deg": _float, "mode": _str, "armed": _bool, "link_ok": _bool,
        "link_age_s": _nonneg,
    },
    "plan": {
        **_COMMON, "position_enu_m": _vec3, "velocity_enu_mps": _vec3, "horizon_s": _nonneg,
    },
    "target": {
        **_COMMON, "source": _one_of(TARGET_SOURCES), "position_enu_m": _vec3,
        "velocity_enu_mps": _opt_vec3, "covariance": _matrix,
    },
    "alive": {**_COMMON, "status": _one_of(ALIVE_STATUS)},
    "command": {
        **_COMMON, "id": _str, "action": _one_of(MODES_COMMAND), "expires_s": _float,
        "vehicles": _idents,
    },
}
_OPTIONAL = {"command": {"vehicles": ()}}


def _cross_checks(kind: str, f: dict[str, Any]) -> None:
    if kind == "target":
        n = len(f["covariance"])
        if f["source"] == "observation" and n != 3:
            raise _Invalid("bad_value", "an observation's covariance must be 3x3 (position)")
        if f["source"] == "estimate":
            if n != 6:
                raise _Invalid("bad_value", "an estimate's covariance must be 6x6 (pos, vel)")
            if f["velocity_enu_mps"] is None:
                raise _Invalid("missing_field", "an estimate needs velocity_enu_mps")
    if kind == "command" and f["expires_s"] < f["t_s"]:
        raise _Invalid("bad_value", f"expires_s {f['expires_s']} is before t_s {f['t_s']}")


# ---- the fast path: the same rules as the validators above for well-formed input ----
# A well-formed message is checked by these (one type test per value, no error text
# built); the first doubt sends it through the full validators, which alone produce
# errors, so a refusal's reason and text are the full path's (tested field by field).
_BAD = object()
_isfinite = math.isfinite


def _fast_float(x: Any) -> Any:
    t = type(x)
    if t is float:
        return x if _isfinite(x) else _BAD
    return float(x) if t is int else _BAD


def _fast_nonneg(x: Any) -> Any:
    v = _fast_float(x)
    return v if v is not _BAD and v >= 0.0 else _BAD


def _fast_int(x: Any) -> Any:
    return x if type(x) is int and x >= 0 else _BAD


def _fast_bool(x: Any) -> Any:
    return x if type(x) is bool else _BAD


def _fast_str(x: Any) -> Any:
    return x if type(x) is str and 0 < len(x) <= 64 else _BAD


@functools.lru_cache(maxsize=1024)
def _good_name(x: str) -> bool:
    try:
        check_name("", x)
    except BusError:
        return False
    return True


def _fast_ident(x: Any) -> Any:
    return x if type(x) is str and _good_name(x) else _BAD


def _fast_vec3(x: Any) -> Any:
    if (type(x) is not list and type(x) is not tuple) or len(x) != 3:
        return _BAD
    a, b, c = _fast_float(x[0]), _fast_float(x[1]), _fast_float(x[2])
    return _BAD if a is _BAD or b is _BAD or c is _BAD else (a, b, c)


_FAST_OF: dict[Callable[[str, Any], Any], Callable[[Any], Any]] = {
    _float: _fast_float, _nonneg: _fast_nonneg, _int: _fast_int, _bool: _fast_bool,
    _str: _fast_str, _ident: _fast_ident, _vec3: _fast_vec3,
}


def _fast_plan(kind: str) -> tuple[frozenset[str], tuple[tuple[str, Callable[[Any], Any]], ...]]:
    def fast(check: Callable[[str, Any], Any], name: str) -> Callable[[Any], Any]:
        if check in _FAST_OF:
            return _FAST_OF[check]

        def slow(x: Any) -> Any:  # the rare kinds' fields (matrices, choices): as they are
            try:
                return check(name, x)
            except _Invalid:
                return _BAD

        return slow

    schema = _SCHEMAS[kind]
    return frozenset(schema), tuple((n, fast(c, n)) for n, c in schema.items())


_FAST_PLANS = {kind: _fast_plan(kind) for kind in _SCHEMAS}


def _validate_fast(kind: str, obj: dict[str, Any]) -> dict[str, Any] | None:
    """Typed fields of a well-formed `kind` object, or None when in any doubt."""
    names, plan = _FAST_PLANS[kind]
    if obj.keys() != names:
        return None  # unknown / missing / optional fields: the full path decides
    out: dict[str, Any] = {}
    for name, fast in plan:
        v = fast(obj[name])
        if v is _BAD:
            return None
        out[name] = v
    if kind in ("target", "command"):
        try:
            _cross_checks(kind, out)
        except _Invalid:
            return None
    return out


def _validate(kind: str, obj: dict[str, Any]) -> dict[str, Any]:
    """Typed fields of `kind` from a decoded JSON object (without "v"), or _Invalid."""
    fields = _validate_fast(kind, obj)
    if fields is not None:
        return fields
    return _validate_full(kind, obj)


def _validate_full(kind: str, obj: dict[str, Any]) -> dict[str, Any]:
    """`_validate` field by field, with the reason and text of the first failure."""
    schema = _SCHEMAS[kind]
    unknown = sorted(set(obj) - set(schema))
    if unknown:
        raise _Invalid("unknown_field", f"unknown field(s) {unknown} for a {kind} message")
    out: dict[str, Any] = {}
    for name, check in schema.items():
        if name not in obj:
            if name in _OPTIONAL.get(kind, {}):
                out[name] = _OPTIONAL[kind][name]
                continue
            raise _Invalid("missing_field", f"a {kind} message needs {name!r}")
        out[name] = check(name, obj[name])
    _cross_checks(kind, out)
    return out


def _reject_constant(name: str) -> float:
    raise _Invalid("non_finite", f"JSON constant {name} is not allowed")


_JSON = json.JSONDecoder(parse_constant=_reject_constant)
"""One decoder (json.loads with a hook builds a new one per call: 1.2 µs of 4.8)."""


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    """A message class's field names (dataclasses.asdict deep-copies every tuple and
    dict only for json.dumps to read them: half of encode's time, measured)."""
    return tuple(f.name for f in dataclasses.fields(cls))


def encode(msg: Message) -> bytes:
    """Compact JSON bytes of `msg`; raises BusMessageError if `msg` breaks the schema."""
    kind = getattr(type(msg), "kind", None)
    if kind not in _SCHEMAS:
        raise BusMessageError("<encode>", "wrong_type", f"{type(msg).__name__} is not a message")
    fields = {name: getattr(msg, name) for name in _field_names(type(msg))}
    try:
        _validate(kind, fields)
    except _Invalid as err:
        raise BusMessageError(f"<encode {kind}>", err.reason, err.detail) from None
    return json.dumps({"v": SCHEMA_VERSION, **fields}, separators=(",", ":"),
                      allow_nan=False).encode()


def decode(topic: str, payload: bytes | bytearray | str, topics: Topics) -> Message:
    """The typed message a payload on `topic` carries, or BusMessageError saying why not."""
    where = topics.parse(topic)
    if where is None:
        raise BusMessageError(topic, "unknown_topic", f"not a topic of mission {topics.mission}")
    kind, topic_vehicle = where
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise BusMessageError(topic, "too_large",
                              f"{len(payload)} bytes > {MAX_PAYLOAD_BYTES}")
    try:
        text = payload if isinstance(payload, str) else payload.decode(
            json.detect_encoding(payload), "surrogatepass")  # as json.loads does
        obj = _JSON.decode(text)
    except _Invalid as err:
        raise BusMessageError(topic, err.reason, err.detail) from None
    except (ValueError, UnicodeDecodeError, RecursionError) as err:
        raise BusMessageError(topic, "invalid_json", str(err)[:120]) from None
    if not isinstance(obj, dict):
        raise BusMessageError(topic, "not_object", f"payload is a JSON {type(obj).__name__}")
    version = obj.pop("v", None)
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        raise BusMessageError(topic, "version", f"schema version {version!r}, expected 1")
    try:
        fields = _validate(kind, obj)
    except _Invalid as err:
        raise BusMessageError(topic, err.reason, err.detail) from None
    if kind in PER_VEHICLE_KINDS and fields["sender"] != topic_vehicle:
        raise BusMessageError(
            topic, "sender_mismatch",
            f"sender {fields['sender']!r} may not write the topic of {topic_vehicle!r}",
        )
    return MESSAGE_TYPES[kind](**fields)  # type: ignore[no-any-return]


def topic_of(msg: Message, topics: Topics) -> str:
    """The topic `msg` is published on."""
    vid = msg.sender if msg.kind in PER_VEHICLE_KINDS else None
    return topics.name(msg.kind, vid)
