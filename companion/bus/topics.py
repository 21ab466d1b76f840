"""Topic names, QoS and retention of the state bus (spec/bus.md), as configuration.

`Topics(mission, prefix="swarm")` gives the defaults of the spec; any kind can be
overridden with a `TopicSpec` (a template with `{prefix}`, `{mission}` and, for the
per-vehicle kinds, `{id}`). `Topics.parse(topic)` is the inverse of `Topics.name`: it
tells which kind of message a topic carries and, for per-vehicle topics, whose it is.
Pure: no I/O.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from companion.errors import BusError

KINDS: tuple[str, ...] = ("state", "plan", "target", "alive", "command")
"""Every kind of message on the bus."""

PER_VEHICLE_KINDS: frozenset[str] = frozenset({"state", "plan", "alive"})
"""Kinds whose topic names the vehicle; only that vehicle may write them."""

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")


def check_name(what: str, value: object) -> str:
    """Return `value` if it is a topic-safe name (letters, digits, `_ . -`), else raise."""
    if not isinstance(value, str) or not _NAME_RE.match(value):
        raise BusError(f"{what} {value!r} is not a topic-safe name (1-64 of A-Z a-z 0-9 _ . -)")
    return value


@dataclass(frozen=True)
class TopicSpec:
    """One kind's topic: `template` (with `{prefix}`, `{mission}`, `{id}`), QoS, retain."""

    template: str
    qos: int = 0
    retain: bool = False


DEFAULT_SPECS: Mapping[str, TopicSpec] = {
    "state": TopicSpec("{prefix}/{mission}/uav/{id}/state", 0, False),
    "plan": TopicSpec("{prefix}/{mission}/uav/{id}/plan", 0, False),
    "target": TopicSpec("{prefix}/{mission}/target", 0, False),
    "alive": TopicSpec("{prefix}/{mission}/uav/{id}/alive", 1, True),
    "command": TopicSpec("{prefix}/{mission}/command", 1, False),
}


def topic_matches(topic_filter: str, topic: str) -> bool:
    """MQTT filter matching (`+` one level, `#` the rest), used by the in-process bus."""
    f_parts = topic_filter.split("/")
    t_parts = topic.split("/")
    for i, f in enumerate(f_parts):
        if f == "#":
            return True
        if i >= len(t_parts):
            return False
        if f != "+" and f != t_parts[i]:
            return False
    return len(f_parts) == len(t_parts)


class Topics:
    """Topic names of one mission. Immutable after construction."""

    __slots__ = ("mission", "prefix", "_specs", "_patterns")

    def __init__(
        self,
        mission: str,
        prefix: str = "swarm",
        specs: Mapping[str, TopicSpec] | None = None,
    ) -> None:
        self.mission = check_name("mission", mission)
        self.prefix = check_name("topic prefix", prefix)
        merged = dict(DEFAULT_SPECS)
        for kind, spec in (specs or {}).items():
            if kind not in KINDS:
                raise BusError(f"topic spec for unknown kind {kind!r} (known: {', '.join(KINDS)})")
            if spec.qos not in (0, 1, 2):
                raise BusError(f"topic spec {kind}: qos {spec.qos!r} is not 0, 1 or 2")
            merged[kind] = spec
        patterns: dict[str, re.Pattern[str]] = {}
        for kind, spec in merged.items():
            has_id = "{id}" in spec.template
            if has_id != (kind in PER_VEHICLE_KINDS):
                need = "needs" if kind in PER_VEHICLE_KINDS else "must not have"
                raise BusError(f"topic template {kind}: {spec.template!r} {need} an {{id}} field")
            base = spec.template.replace("{prefix}", prefix).replace("{mission}", mission)
            if any(c in base.replace("{id}", "") for c in "+#{}"):
                raise BusError(f"topic template {kind}: {spec.template!r} has a wildcard or brace")
            regex = "^" + re.escape(base).replace(re.escape("{id}"), "([^/+#]+)") + "$"
            patterns[kind] = re.compile(regex)
        self._specs = merged
        self._patterns = patterns

    def __repr__(self) -> str:
        return f"Topics(mission={self.mission!r}, prefix={self.prefix!r})"

    def spec(self, kind: str) -> TopicSpec:
        """The `TopicSpec` of `kind` (KeyError names the kind)."""
        return self._specs[kind]

    def name(self, kind: str, vehicle_id: str | None = None) -> str:
        """The topic of `kind` (per-vehicle kinds need `vehicle_id`)."""
        spec = self._specs[kind]
        if kind in PER_VEHICLE_KINDS:
            if vehicle_id is None:
                raise BusError(f"topic of kind {kind!r} needs a vehicle id")
            check_name("vehicle id", vehicle_id)
        out = spec.template.replace("{prefix}", self.prefix).replace("{mission}", self.mission)
        return out.replace("{id}", vehicle_id or "")

    def qos(self, kind: str) -> int:
        return self._specs[kind].qos

    def retain(self, kind: str) -> bool:
        return self._specs[kind].retain

    def filters(self, kinds: Iterable[str] = KINDS) -> list[tuple[str, int]]:
        """MQTT subscription filters `(filter, qos)` for `kinds` (per-vehicle ones use `+`)."""
        out = []
        for kind in kinds:
            spec = self._specs[kind]
            name = spec.template.replace("{prefix}", self.prefix)
            out.append((name.replace("{mission}", self.mission).replace("{id}", "+"), spec.qos))
        return out

    def parse(self, topic: str) -> tuple[str, str | None] | None:
        """`(kind, vehicle_id or None)` for a topic of this mission, else None."""
        for kind, pattern in self._patterns.items():
            m = pattern.match(topic)
            if m:
                return kind, (m.group(1) if m.groups() else None)
        return None
