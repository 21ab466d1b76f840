"""`events.note_modes`: a vehicle taken out of OFFBOARD/GUIDED by someone else's hand (an
autopilot failsafe, a pilot) is recorded once, and its return; our own hold is not."""

from __future__ import annotations

from types import SimpleNamespace

from companion.mavlink.dialects import dialect_for
from companion.runtime.events import note_modes


def _rt(mode: str, *, own_hold: bool = False) -> SimpleNamespace:
    link = SimpleNamespace(telemetry=SimpleNamespace(mode=mode),
                           dialect=dialect_for("px4", "plane"))
    return SimpleNamespace(own=["uav1"], links={"uav1": link},
                           streamers={"uav1": SimpleNamespace(in_own_hold=own_hold)},
                           operator_hold=set(), mode_lost=set(), events=[])


def test_a_failsafe_hold_is_recorded_once_and_the_return_too() -> None:
    rt = _rt("OFFBOARD")
    note_modes(rt, 1.0)
    assert rt.events == []
    rt.links["uav1"].telemetry.mode = "AUTO.LOITER"   # PX4's offboard-loss failsafe
    note_modes(rt, 2.0)
    note_modes(rt, 3.0)
    assert rt.events == [(2.0, "mode AUTO.LOITER", "uav1")] and rt.mode_lost == {"uav1"}
    rt.links["uav1"].telemetry.mode = "OFFBOARD"
    note_modes(rt, 4.0)
    assert rt.events[-1] == (4.0, "mode OFFBOARD", "uav1") and rt.mode_lost == set()


def test_our_own_hold_an_operator_command_and_an_unknown_mode_are_not_departures() -> None:
    rt = _rt("AUTO.LOITER", own_hold=True)      # the streamer held a stale plan
    note_modes(rt, 1.0)
    rt.links["uav1"].telemetry.mode = "UNKNOWN"
    note_modes(rt, 2.0)
    rt.links["uav1"].telemetry.mode = "AUTO.RTL"
    rt.operator_hold.add("uav1")                # an operator's "return" on the bus
    note_modes(rt, 3.0)
    assert rt.events == [] and rt.mode_lost == set()


def test_a_pilot_mode_on_ardupilot_is_a_departure() -> None:
    rt = _rt("GUIDED")
    rt.links["uav1"].dialect = dialect_for("ardupilot", "plane")
    note_modes(rt, 1.0)
    rt.links["uav1"].telemetry.mode = "FBWA"
    note_modes(rt, 2.0)
    assert rt.events == [(2.0, "mode FBWA", "uav1")]
