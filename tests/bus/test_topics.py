"""Topic configuration: spec defaults, parsing, overrides and bad templates."""

from __future__ import annotations

import pytest

from companion.bus import Topics, TopicSpec
from companion.bus.topics import topic_matches
from companion.errors import BusError


def test_defaults_follow_the_spec():
    t = Topics("m1")
    assert t.name("state", "uav1") == "swarm/m1/uav/uav1/state"
    assert (t.qos("state"), t.retain("state")) == (0, False)
    assert (t.qos("alive"), t.retain("alive")) == (1, True)
    assert (t.qos("command"), t.retain("command")) == (1, False)
    assert ("swarm/m1/uav/+/state", 0) in t.filters()


@pytest.mark.parametrize(("topic", "expected"), [
    ("swarm/m1/uav/uav2/plan", ("plan", "uav2")),
    ("swarm/m1/target", ("target", None)),
    ("swarm/m1/command", ("command", None)),
    ("swarm/m1/uav/a/b/state", None),
    ("swarm/m2/target", None),
    ("other/m1/target", None),
])
def test_parse_inverts_name(topic, expected):
    assert Topics("m1").parse(topic) == expected


def test_overrides_change_names_qos_and_retention():
    t = Topics("m1", prefix="fleet", specs={
        "state": TopicSpec("{prefix}/{mission}/{id}/st", qos=1, retain=True)})
    assert t.name("state", "u1") == "fleet/m1/u1/st"
    assert t.parse("fleet/m1/u1/st") == ("state", "u1")
    assert (t.qos("state"), t.retain("state")) == (1, True)
    assert t.name("target") == "fleet/m1/target"


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"mission": "a/b"}, "mission"),
    ({"mission": "m", "prefix": "#"}, "prefix"),
    ({"mission": "m", "specs": {"state": TopicSpec("{prefix}/{mission}/state")}}, "id"),
    ({"mission": "m", "specs": {"target": TopicSpec("{prefix}/{id}/t")}}, "id"),
    ({"mission": "m", "specs": {"nope": TopicSpec("x")}}, "unknown kind"),
    ({"mission": "m", "specs": {"plan": TopicSpec("{prefix}/{id}/p", qos=3)}}, "qos"),
])
def test_bad_configuration_is_refused_with_reason(kwargs, match):
    with pytest.raises(BusError, match=match):
        Topics(**kwargs)


@pytest.mark.parametrize(("f", "topic", "ok"), [
    ("a/+/c", "a/b/c", True), ("a/+/c", "a/b/d", False), ("a/#", "a/b/c", True),
    ("a/b", "a/b/c", False), ("a/b/c", "a/b", False), ("#", "x", True),
])
def test_filter_matching(f, topic, ok):
    assert topic_matches(f, topic) is ok
