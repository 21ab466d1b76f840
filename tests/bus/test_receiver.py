"""Receiver rules: sequence numbers, expiry, senders, latest value wins, ages."""

from __future__ import annotations

import math

import pytest

from companion.bus import (
    AliveMsg,
    BusMessageError,
    CommandMsg,
    PlanMsg,
    Receiver,
    StateMsg,
    TargetMsg,
)


def state(sender="uav1", seq=1, t_s=10.0, x=0.0):
    return StateMsg(sender, seq, t_s, (x, 0.0, 100.0), (20.0, 0.0, 0.0), 0.0, 0.0,
                    "offboard", True, True, 0.0)


def cmd(seq=1, cid="c1", t_s=10.0, expires_s=20.0, sender="gcs"):
    return CommandMsg(sender, seq, t_s, cid, "hold", expires_s)


@pytest.mark.parametrize(("seqs", "accepted", "reasons"), [
    ([1, 2, 3], [True, True, True], {}),
    ([5, 5], [True, False], {"repeat": 1}),
    ([5, 4], [True, False], {"old_seq": 1}),
    ([5, 9, 7, 9, 10], [True, True, False, False, True], {"old_seq": 1, "repeat": 1}),
])
def test_sequence_rules(seqs, accepted, reasons):
    r = Receiver()
    got = [r.accept(state(seq=s, x=float(s)), 11.0) for s in seqs]
    assert got == accepted
    assert dict(r.stats.dropped) == reasons
    assert r.states["uav1"].seq == max(seqs)


def test_sequences_are_per_sender_and_kind():
    r = Receiver()
    assert r.accept(state("uav1", 5), 11.0)
    assert r.accept(state("uav2", 1), 11.0)
    assert r.accept(PlanMsg("uav1", 2, 10.0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), 1.0), 11.0)
    assert not r.accept(state("uav1", 4), 11.0)


def test_latest_value_wins_and_ages_come_from_message_time():
    r = Receiver()
    r.accept(state("uav1", 1, t_s=10.0, x=1.0), now_s=50.0)
    r.accept(state("uav1", 2, t_s=10.5, x=2.0), now_s=50.0)
    r.accept(state("uav2", 1, t_s=9.0), now_s=50.0)
    assert r.states["uav1"].position_enu_m[0] == 2.0
    assert r.ages_s(12.0) == pytest.approx({"uav1": 1.5, "uav2": 3.0})
    assert r.ages_s(12.0, expected=["uav2", "uav3"]) == {"uav2": 3.0, "uav3": math.inf}


@pytest.mark.parametrize(("now_s", "ok", "reason"), [
    (15.0, True, None), (20.0, True, None), (20.001, False, "expired")])
def test_command_expiry(now_s, ok, reason):
    r = Receiver()
    assert r.accept(cmd(expires_s=20.0), now_s) is ok
    assert r.stats.dropped.get(reason or "", 0) == (0 if ok else 1)
    assert [c.id for c in r.live_commands(now_s)] == (["c1"] if ok else [])


def test_command_duplicate_id_and_unauthorised_sender_dropped():
    r = Receiver(commanders={"gcs"})
    assert r.accept(cmd(seq=1, cid="c1"), 11.0)
    assert not r.accept(cmd(seq=2, cid="c1"), 11.0)
    assert not r.accept(cmd(seq=3, cid="c2", sender="uav2"), 11.0)
    assert dict(r.stats.dropped) == {"duplicate_command": 1, "unauthorised": 1}
    assert r.live_commands(21.0) == []


def test_unknown_vehicle_dropped_when_team_is_given():
    r = Receiver(vehicles={"uav1"})
    assert r.accept(state("uav1"), 11.0)
    assert not r.accept(state("intruder"), 11.0)
    assert r.stats.dropped["unknown_vehicle"] == 1
    assert "intruder" not in r.states


def test_alive_target_and_reject_are_tracked():
    r = Receiver()
    r.accept(AliveMsg("uav2", 1, 0.0, "online"), 1.0)
    r.accept(AliveMsg("uav2", 2, 0.0, "offline"), 2.0)
    obs = TargetMsg("uav3", 4, 1.0, "observation", (1.0, 2.0, 0.0), None,
                    ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
    r.accept(obs, 2.0)
    r.reject(BusMessageError("swarm/m/target", "invalid_json", "x"))
    assert r.alive == {"uav2": "offline"}
    assert r.target == obs
    assert r.stats.dropped["invalid_json"] == 1
