"""Codec: round trips of every kind, and every reason a payload is rejected."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.bus import (
    AliveMsg,
    BusMessageError,
    CommandMsg,
    PlanMsg,
    StateMsg,
    TargetMsg,
    Topics,
    decode,
    encode,
    topic_of,
)

T = Topics("m1")

STATE = StateMsg("uav1", 7, 12.5, (1.0, 2.0, 100.0), (20.0, -1.5, 0.25), 90.0, 2.5,
                 "offboard", True, True, 0.05)
PLAN = PlanMsg("uav2", 8, 12.5, (0.0, 5.0, 90.0), (18.0, 0.0, 0.0), 3.0)
OBS = TargetMsg("uav3", 9, 12.0, "observation", (500.0, 20.0, 0.0), None,
                ((25.0, 0.0, 0.0), (0.0, 25.0, 0.0), (0.0, 0.0, 1.0)))
EST = TargetMsg("uav1", 10, 12.0, "estimate", (500.0, 20.0, 0.0), (5.0, 0.0, 0.0),
                tuple(tuple(float(i == j) for j in range(6)) for i in range(6)))
ALIVE = AliveMsg("uav2", 3, 0.0, "online")
CMD = CommandMsg("gcs", 11, 30.0, "c-1", "hold", 40.0, ("uav1", "uav3"))
ALL = [STATE, PLAN, OBS, EST, ALIVE, CMD]


@pytest.mark.parametrize("msg", ALL, ids=lambda m: f"{m.kind}-{m.sender}")
def test_round_trip_every_kind(msg):
    topic = topic_of(msg, T)
    assert decode(topic, encode(msg), T) == msg


def test_topics_of_messages_follow_the_spec():
    assert topic_of(STATE, T) == "swarm/m1/uav/uav1/state"
    assert topic_of(PLAN, T) == "swarm/m1/uav/uav2/plan"
    assert topic_of(OBS, T) == "swarm/m1/target"
    assert topic_of(ALIVE, T) == "swarm/m1/uav/uav2/alive"
    assert topic_of(CMD, T) == "swarm/m1/command"


def test_wire_form_carries_version_sender_seq_time():
    obj = json.loads(encode(STATE))
    assert obj["v"] == 1
    assert (obj["sender"], obj["seq"], obj["t_s"]) == ("uav1", 7, 12.5)
    assert obj["position_enu_m"] == [1.0, 2.0, 100.0]


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec = st.tuples(finite, finite, finite)


@settings(max_examples=100, deadline=None)
@given(seq=st.integers(0, 2**62), t=finite, p=vec, v=vec, h=finite, g=finite,
       mode=st.text("abcdefgh_", min_size=1, max_size=20), armed=st.booleans(),
       age=st.floats(0, 1e9))
def test_state_round_trip_property(seq, t, p, v, h, g, mode, armed, age):
    msg = StateMsg("uav7", seq, t, p, v, h, g, mode, armed, not armed, age)
    assert decode("swarm/m1/uav/uav7/state", encode(msg), T) == msg


def _state_obj(**changes):
    obj = json.loads(encode(STATE))
    for k, val in changes.items():
        if val is _DEL:
            del obj[k]
        else:
            obj[k] = val
    return json.dumps(obj).encode()


_DEL = object()
STATE_TOPIC = "swarm/m1/uav/uav1/state"

REJECTIONS = [
    ("invalid_json", STATE_TOPIC, b"{not json"),
    ("invalid_json", STATE_TOPIC, b"\xff\xfe\x00"),
    ("invalid_json", STATE_TOPIC, b""),
    ("not_object", STATE_TOPIC, b"[1, 2, 3]"),
    ("too_large", STATE_TOPIC, b" " * 70_000 + _state_obj()),
    ("invalid_json", STATE_TOPIC, b"[" * 50_000),
    ("version", STATE_TOPIC, _state_obj(v=2)),
    ("version", STATE_TOPIC, _state_obj(v=_DEL)),
    ("version", STATE_TOPIC, _state_obj(v=True)),
    ("missing_field", STATE_TOPIC, _state_obj(heading_deg=_DEL)),
    ("unknown_field", STATE_TOPIC, _state_obj(extra=1)),
    ("wrong_type", STATE_TOPIC, _state_obj(seq="7")),
    ("wrong_type", STATE_TOPIC, _state_obj(seq=1.5)),
    ("wrong_type", STATE_TOPIC, _state_obj(armed=1)),
    ("wrong_type", STATE_TOPIC, _state_obj(t_s=True)),
    ("wrong_type", STATE_TOPIC, _state_obj(position_enu_m=[1.0, 2.0])),
    ("wrong_type", STATE_TOPIC, _state_obj(sender="uav/1")),
    ("non_finite", STATE_TOPIC, _state_obj(t_s=float("nan"))),
    ("non_finite", STATE_TOPIC, _state_obj(velocity_enu_mps=[1.0, float("inf"), 0.0])),
    ("non_finite", STATE_TOPIC, _state_obj(heading_deg=-math.inf)),
    ("non_finite", STATE_TOPIC, _state_obj().replace(b'"t_s": 12.5', b'"t_s": 1e999')),
    ("bad_value", STATE_TOPIC, _state_obj(seq=-1)),
    ("bad_value", STATE_TOPIC, _state_obj(link_age_s=-0.1)),
    ("sender_mismatch", "swarm/m1/uav/uav2/state", _state_obj()),
    ("unknown_topic", "swarm/other/uav/uav1/state", _state_obj()),
    ("unknown_topic", "swarm/m1/uav/uav1/telemetry", _state_obj()),
    ("bad_value", "swarm/m1/command",
     encode(CMD).replace(b'"action":"hold"', b'"action":"explode"')),
    ("bad_value", "swarm/m1/command",
     encode(CMD).replace(b'"expires_s":40.0', b'"expires_s":20.0')),
    ("bad_value", "swarm/m1/uav/uav2/alive",
     encode(ALIVE).replace(b"online", b"asleep")),
    ("bad_value", "swarm/m1/target",
     encode(OBS).replace(b"observation", b"estimate")),  # 3x3 for an estimate
    ("bad_value", "swarm/m1/target",
     encode(OBS).replace(b"[0.0,25.0,0.0]", b"[1.0,25.0,0.0]")),  # not symmetric
    ("bad_value", "swarm/m1/target",
     encode(OBS).replace(b"[25.0,0.0,0.0]", b"[-25.0,0.0,0.0]")),  # negative variance
]


@pytest.mark.parametrize(("reason", "topic", "payload"), REJECTIONS)
def test_every_rejection_reason(reason, topic, payload):
    with pytest.raises(BusMessageError) as info:
        decode(topic, payload, T)
    assert info.value.reason == reason
    assert info.value.topic == topic
    assert topic in str(info.value) and reason in str(info.value)


def test_command_without_vehicles_means_everyone():
    payload = json.loads(encode(CMD))
    del payload["vehicles"]
    msg = decode("swarm/m1/command", json.dumps(payload).encode(), T)
    assert msg.vehicles == ()


@pytest.mark.parametrize("bad", [
    StateMsg("uav1", 1, math.nan, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0, "m", True,
             True, 0.0),
    PlanMsg("uav1", 1, 0.0, (0.0, 0.0, 0.0), (math.inf, 0.0, 0.0), 1.0),
    AliveMsg("uav1", 1, 0.0, "maybe"),
])
def test_encode_refuses_what_decode_would_reject(bad):
    with pytest.raises(BusMessageError):
        encode(bad)
