"""Making the bus a config names, and refusing bad bus URLs with the reason."""

from __future__ import annotations

import pytest

from companion.bus import MemoryBus, MemoryHub, MqttBus, Topics, create_bus, parse_bus_url
from companion.errors import BusError

T = Topics("m1")


@pytest.mark.parametrize(("url", "expected"), [
    ("memory://", ("memory", None, None)), ("memory", ("memory", None, None)),
    ("mqtt://127.0.0.1:1884", ("mqtt", "127.0.0.1", 1884)),
    ("mqtt://broker.local", ("mqtt", "broker.local", 1883)),
])
def test_parse_bus_url(url, expected):
    assert parse_bus_url(url) == expected


@pytest.mark.parametrize(("url", "match"), [
    ("tcp://x:1", "scheme"), ("mqtt://:1883", "no host"), ("mqtt://h:99999", "range"),
    ("mqtt://u:p@h:1", "credentials"), ("mqtt://h:1/topic", "only"),
])
def test_bad_bus_urls_refused(url, match):
    with pytest.raises(BusError, match=match):
        parse_bus_url(url)


def test_create_bus_builds_the_named_bus():
    hub = MemoryHub()
    mem = create_bus("memory://", "uav1", T, hub=hub, max_queue=8)
    assert isinstance(mem, MemoryBus) and mem.hub is hub and mem.max_queue == 8
    mq = create_bus("mqtt://10.0.0.2:1999", "uav2", T, username="u", password="p",
                    keepalive_s=4.5, tcp_nodelay=False)
    assert isinstance(mq, MqttBus)
    s = mq.settings
    assert (s.host, s.port, s.username, s.password, s.keepalive_s, s.tcp_nodelay) == \
        ("10.0.0.2", 1999, "u", "p", 5, False)
