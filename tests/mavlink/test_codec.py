"""Codec: outgoing specs as data, encode/parse through pymavlink, bad frames counted."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mavlink import codec as C
from companion.mavlink.dialects import ArduPilotDialect, Px4Dialect
from companion.mavlink.frames import VecEnu, VecNed, enu_to_ned

PX4 = Px4Dialect()
APM = ArduPilotDialect()


def test_companion_heartbeat_is_not_an_autopilot():
    name, f = C.heartbeat()
    assert name == "HEARTBEAT"
    assert f["type"] == 18 and f["autopilot"] == 8
    assert C.heartbeat(C.MAV_TYPE_GCS)[1]["type"] == 6


def test_velocity_setpoint_spec_is_velocity_only_local_ned():
    v_ned = enu_to_ned(VecEnu(1.0, 2.0, 3.0))
    name, f = C.velocity_setpoint(3, 1, v_ned, 1234, PX4)
    assert name == "SET_POSITION_TARGET_LOCAL_NED"
    assert (f["target_system"], f["target_component"]) == (3, 1)
    assert f["coordinate_frame"] == 1 and f["type_mask"] == 0x0DC7
    assert (f["vx"], f["vy"], f["vz"]) == (2.0, 1.0, -3.0)  # (vy, vx, -vz) of the ENU input
    assert f["time_boot_ms"] == 1234


@pytest.mark.parametrize(("v", "why"), [
    (VecNed(math.nan, 0.0, 0.0), "not finite"),
    (VecNed(0.0, math.inf, 0.0), "not finite"),
    (VecNed(50.0, 50.0, 0.0), "horizontal speed 70.71 m/s > limit 60"),
    (VecNed(0.0, 0.0, 20.0), "vertical speed 20.00 m/s > limit 15"),
])
def test_bad_setpoints_are_refused_with_the_reason(v, why):
    with pytest.raises(C.SetpointError, match=why):
        C.velocity_setpoint(1, 1, v, 0, PX4)


def test_setpoint_limits_are_configurable_and_enu_is_refused():
    C.velocity_setpoint(1, 1, VecNed(70.0, 0.0, 0.0), 0, PX4, C.SetpointLimits(v_max_mps=80))
    with pytest.raises(C.SetpointError, match="must be a VecNed"):
        C.velocity_setpoint(1, 1, VecEnu(1.0, 0.0, 0.0), 0, PX4)


def test_command_specs():
    a = C.arm(2, 1)[1]
    assert (a["command"], a["param1"], a["param2"]) == (400, 1.0, 0.0)
    assert C.arm(2, 1, armed=False, force=True)[1]["param2"] == 21196.0
    m = C.set_mode(2, 1, PX4, "OFFBOARD")[1]
    assert (m["command"], m["param1"], m["param2"], m["param3"]) == (176, 1.0, 6.0, 0.0)
    h = C.hold(2, 1, PX4)[1]
    assert (h["param2"], h["param3"]) == (4.0, 3.0)
    assert C.hold(2, 1, APM)[1]["param2"] == 5.0
    assert C.rtl(2, 1)[1]["command"] == 20
    assert C.land(2, 1)[1]["command"] == 21
    i = C.set_message_interval(2, 1, 33, 50_000)[1]
    assert (i["command"], i["param1"], i["param2"]) == (511, 33.0, 50_000.0)
    r = C.request_message(2, 1, 242)[1]
    assert (r["command"], r["param1"]) == (512, 242.0)
    with pytest.raises(ValueError, match="at most 7"):
        C.command_long(1, 1, 400, [0.0] * 8)


def test_takeoff_altitude_is_amsl_for_px4_relative_for_ardupilot():
    assert C.takeoff(1, 1, PX4, 30.0, home_alt_amsl_m=488.0)[1]["param7"] == 518.0
    assert math.isnan(C.takeoff(1, 1, PX4, 30.0)[1]["param7"])  # PX4 default altitude
    assert C.takeoff(1, 1, APM, 30.0, home_alt_amsl_m=488.0)[1]["param7"] == 30.0


def test_encode_parse_round_trip_is_mavlink2_with_ids_and_sequence():
    tx = C.Codec(245, 191)
    rx = C.Codec(1, 1)
    b1 = tx.encode(C.velocity_setpoint(1, 1, VecNed(1.0, 2.0, -0.5), 7, PX4))
    b2 = tx.encode(C.heartbeat())
    assert b1[0] == 0xFD and b2[0] == 0xFD
    msgs = rx.parse(b1 + b2)
    assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT"]
    assert (msgs[0].get_srcSystem(), msgs[0].get_srcComponent()) == (245, 191)
    assert msgs[1].get_seq() == (msgs[0].get_seq() + 1) % 256
    assert (msgs[0].vx, msgs[0].vy, msgs[0].vz) == (1.0, 2.0, -0.5)
    assert rx.stats.bad_frames == 0


def test_unknown_message_and_bad_fields_are_clear_errors():
    with pytest.raises(ValueError, match="unknown MAVLink message 'NOPE'"):
        C.Codec().encode(("NOPE", {}))
    with pytest.raises(ValueError, match="bad fields for HEARTBEAT"):
        C.Codec().encode(("HEARTBEAT", {"typo": 1}))


def test_garbage_bad_crc_and_truncated_frames_are_counted_and_skipped():
    tx, rx = C.Codec(), C.Codec(1, 1)
    good = tx.encode(C.heartbeat())
    corrupt = bytearray(tx.encode(C.heartbeat()))
    corrupt[-1] ^= 0xFF
    out = rx.parse(b"\x00\x01garbage" + bytes(corrupt) + good, datagram=True)
    assert [m.get_type() for m in out] == ["HEARTBEAT"]
    assert rx.stats.bad_frames == 2
    assert rx.parse(good[:9], datagram=True) == []
    assert rx.stats.truncated == 1
    assert [m.get_type() for m in rx.parse(good, datagram=True)] == ["HEARTBEAT"]


def test_stream_mode_keeps_a_frame_split_across_reads():
    tx, rx = C.Codec(), C.Codec(1, 1)
    good = tx.encode(C.heartbeat())
    assert rx.parse(good[:5]) == []
    assert [m.get_type() for m in rx.parse(good[5:])] == ["HEARTBEAT"]
    assert rx.stats.bad_frames == 0


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=600))
def test_parse_never_raises_and_still_reads_the_next_good_frame(junk):
    tx, rx = C.Codec(), C.Codec(1, 1)
    rx.parse(junk, datagram=True)
    assert [m.get_type() for m in rx.parse(tx.encode(C.heartbeat()), datagram=True)] \
        == ["HEARTBEAT"]


def test_signing_accepts_the_right_key_and_drops_unsigned_or_wrong():
    key = bytes(range(32))
    signer = C.Codec(245, 191, signing_key=key, signing_timestamp=1_000)
    verifier = C.Codec(1, 1, signing_key=key, signing_timestamp=1_000,
                       allow_unsigned=lambda mav, msg_id: False)
    signed = signer.encode(C.heartbeat())
    assert signed[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    assert [m.get_type() for m in verifier.parse(signed, datagram=True)] == ["HEARTBEAT"]
    unsigned = C.Codec().encode(C.heartbeat())
    wrong = C.Codec(245, 191, signing_key=bytes(32), signing_timestamp=2_000)
    assert verifier.parse(unsigned, datagram=True) == []
    assert verifier.parse(wrong.encode(C.heartbeat()), datagram=True) == []
    assert verifier.stats.bad_frames == 2
    with pytest.raises(ValueError, match="32 bytes"):
        C.Codec(signing_key=b"short")


def test_mavlink1_frames_are_accepted_in():
    v1 = mav1_heartbeat()
    assert v1[0] == 0xFE
    (m,) = C.Codec(1, 1).parse(v1, datagram=True)
    assert m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 9


def mav1_heartbeat() -> bytes:
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    mav = mav2.MAVLink(None, srcSystem=9, srcComponent=1)
    return bytes(mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav, force_mavlink1=True))


def test_param_specs_use_the_dialect_encoding():
    f = C.param_set(1, 1, PX4, "COM_OBL_RC_ACT", 1, 6)[1]
    assert f["param_id"] == b"COM_OBL_RC_ACT" and f["param_type"] == 6
    assert f["param_value"] == PX4.encode_param(1, 6) != 1.0
    assert C.param_set(1, 1, APM, "GUID_TIMEOUT", 3.0, 9)[1]["param_value"] == 3.0
    assert C.param_request_read(1, 1, "SYSID_THISMAV")[1]["param_index"] == -1
    with pytest.raises(ValueError, match="1 to 16 ASCII"):
        C.param_request_read(1, 1, "A_NAME_LONGER_THAN_16")


def test_signing_key_files_raw_or_hex(tmp_path):
    key = bytes(range(32))
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "hex").write_text(key.hex() + "\n")
    (tmp_path / "bad").write_text("too short")
    assert C.load_signing_key(tmp_path / "raw") == key
    assert C.load_signing_key(tmp_path / "hex") == key
    with pytest.raises(ValueError, match="expected 32 bytes or 64 hex"):
        C.load_signing_key(tmp_path / "bad")


def test_signing_time_counts_10us_since_2015():
    assert C.signing_time_10us(1420070400 + 1.5) == 150_000
    assert C.signing_time_10us(0.0) == 0
