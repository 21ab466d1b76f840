"""Make the bus a run config names: `memory://` (in-process) or `mqtt://host:port`.

`create_bus(url, node_id, topics, ...)` returns a `MemoryBus` on the given (or a new)
`MemoryHub`, or an `MqttBus`; `parse_bus_url(url)` is the validation, with errors that
say what is wrong with the URL.
"""

from __future__ import annotations

import math
import time
import urllib.parse
from collections.abc import Callable
from typing import Any

from companion.bus.memory import MemoryBus, MemoryHub
from companion.bus.mqtt import MqttBus, MqttSettings
from companion.bus.topics import Topics
from companion.errors import BusError


def parse_bus_url(url: str) -> tuple[str, str | None, int | None]:
    """`("memory", None, None)` or `("mqtt", host, port)` (port defaults to 1883)."""
    if not isinstance(url, str):
        raise BusError(f"bus url must be a string, got {url!r}")
    if url in ("memory", "memory://"):
        return "memory", None, None
    parts = urllib.parse.urlsplit(url)
    if parts.scheme != "mqtt":
        raise BusError(f"bus url {url!r}: scheme must be memory:// or mqtt://")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise BusError(f"bus url {url!r}: only mqtt://host[:port] is understood")
    if parts.username or parts.password:
        raise BusError(f"bus url {url!r}: give credentials in the config, not in the url")
    try:
        port = parts.port or 1883
    except ValueError as err:
        raise BusError(f"bus url {url!r}: {err}") from None
    if not parts.hostname:
        raise BusError(f"bus url {url!r}: no host")
    return "mqtt", parts.hostname, port


def create_bus(
    url: str,
    node_id: str,
    topics: Topics,
    *,
    hub: MemoryHub | None = None,
    clock: Callable[[], float] = time.monotonic,
    username: str | None = None,
    password: str | None = None,
    keepalive_s: float = 10.0,
    tcp_nodelay: bool = True,
    **kwargs: Any,
) -> MemoryBus | MqttBus:
    """The bus `url` names. `hub` is shared by the in-process nodes of one process;
    `kwargs` go to the bus (`kinds`, `max_queue`, `commanders`, `vehicles`, `rng`...).
    `keepalive_s` is rounded up to whole seconds (MQTT's unit)."""
    kind, host, port = parse_bus_url(url)
    if kind == "memory":
        kwargs.pop("rng", None)
        return MemoryBus(hub if hub is not None else MemoryHub(), node_id, topics,
                         clock=clock, **kwargs)
    settings = MqttSettings(host=host or "127.0.0.1", port=port or 1883, username=username,
                            password=password, keepalive_s=max(1, math.ceil(keepalive_s)),
                            tcp_nodelay=tcp_nodelay)
    return MqttBus(node_id, topics, settings, clock=clock, **kwargs)
