"""Failsafe rules, table-driven: link, bus, leader and target lost."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.testing import assert_allclose

from companion.runtime.failsafe import (
    FailsafeParams,
    bus_lost,
    link_lost,
    lost_peer_obstacle,
    select_leader,
    target_lost,
)

P = FailsafeParams(d_safe_m=20.0, peer_timeout_s=2.0, bus_timeout_s=5.0, growth_k=1.0,
                   extrapolate_max_s=10.0, radius_max_m=300.0, target_timeout_s=2.0,
                   target_predict_s=30.0)


@dataclass(frozen=True)
class T:
    t_s: float
    position_enu_m: tuple[float, float, float]
    velocity_enu_mps: tuple[float, float, float]


# ---- link lost ----
@pytest.mark.parametrize(("now_s", "center", "vel", "radius"), [
    (100.0, (0.0, 0.0, 100.0), (20.0, 0.0, 0.0), 20.0),          # age 0: where it was
    (103.0, (60.0, 0.0, 100.0), (20.0, 0.0, 0.0), 20.0 + 60.0),  # d_safe + k·age·|v|
    (110.0, (200.0, 0.0, 100.0), (0.0, 0.0, 0.0), 220.0),        # extrapolation ends
    (150.0, (200.0, 0.0, 100.0), (0.0, 0.0, 0.0), 300.0),        # radius capped
    (99.0, (0.0, 0.0, 100.0), (20.0, 0.0, 0.0), 20.0),           # future stamp: age 0
])
def test_lost_peer_becomes_a_growing_sphere(now_s, center, vel, radius):
    ob = lost_peer_obstacle("uav2", T(100.0, (0.0, 0.0, 100.0), (20.0, 0.0, 0.0)), now_s, P)
    assert (ob.id, ob.shape) == ("lost-uav2", "sphere")
    assert_allclose(ob.reference_m, center)
    assert_allclose(ob.velocity_mps, vel)
    assert ob.radius_m == pytest.approx(radius)


def test_link_lost_splits_fresh_from_lost():
    peers = {"uav3": T(99.0, (0.0, 0.0, 0.0), (0.0, 10.0, 0.0)),
             "uav2": T(97.9, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
             "uav4": T(98.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))}
    d = link_lost(peers, 100.0, P)
    assert d.fresh == ("uav3", "uav4")  # uav4 exactly at the timeout is still fresh
    assert d.lost == ("uav2",)
    assert [o.id for o in d.obstacles] == ["lost-uav2"]
    assert_allclose(d.obstacles[0].reference_m, (5.0, 0.0, 0.0))
    assert d.obstacles[0].radius_m == pytest.approx(20.0)  # not moving: no growth


# ---- bus lost ----
@pytest.mark.parametrize(("connected", "ages", "action"), [
    (True, {"uav2": 50.0}, "normal"),
    (False, {"uav2": 1.0, "uav3": 40.0}, "continue"),  # freshest member decides
    (False, {"uav2": 5.0}, "continue"),
    (False, {"uav2": 5.01}, "hold"),
    (False, {"uav2": math.inf}, "hold"),
    (False, {}, "continue"),                            # a team of one
])
def test_bus_lost(connected, ages, action):
    d = bus_lost(connected, ages, P)
    assert d.action == action
    assert d.team_age_s == min(ages.values(), default=0.0)


# ---- leader lost ----
ORDER = ("uav1", "uav2", "uav3")


@pytest.mark.parametrize(("ages", "self_id", "leader", "order", "lost"), [
    ({"uav1": 0.1, "uav2": 0.1, "uav3": 0.1}, None, "uav1", ORDER, ()),
    ({"uav1": 2.5, "uav2": 0.1, "uav3": 0.1}, None, "uav2", ("uav2", "uav3"), ("uav1",)),
    ({"uav2": 9.0, "uav3": 0.1}, None, "uav3", ("uav3",), ("uav1", "uav2")),
    ({"uav1": 9.0, "uav2": 9.0}, "uav3", "uav3", ("uav3",), ("uav1", "uav2")),
    ({}, None, None, (), ORDER),
    ({"uav1": 0.2, "uav2": 9.0, "uav3": 0.1}, None, "uav1", ("uav1", "uav3"), ("uav2",)),
])
def test_select_leader(ages, self_id, leader, order, lost):
    d = select_leader(ORDER, ages, P, self_id=self_id)
    assert (d.leader, d.order, d.lost) == (leader, order, lost)


def test_leader_order_must_not_repeat():
    with pytest.raises(ValueError, match="repeated"):
        select_leader(("uav1", "uav1"), {}, P)


# ---- target lost ----
EST = T(100.0, (1000.0, 0.0, 0.0), (5.0, 0.0, 0.0))


@pytest.mark.parametrize(("now_s", "obs_t", "mode", "pos", "vel"), [
    (101.0, 100.0, "track", (1005.0, 0.0, 0.0), (5.0, 0.0, 0.0)),
    (102.0, 100.0, "track", (1010.0, 0.0, 0.0), (5.0, 0.0, 0.0)),
    (110.0, 100.0, "predict", (1050.0, 0.0, 0.0), (5.0, 0.0, 0.0)),
    (132.0, 100.0, "predict", (1160.0, 0.0, 0.0), (5.0, 0.0, 0.0)),
    (140.0, 100.0, "loiter", (1160.0, 0.0, 0.0), (0.0, 0.0, 0.0)),   # where it ended
    (500.0, None, "loiter", (1160.0, 0.0, 0.0), (0.0, 0.0, 0.0)),    # obs time = estimate's
])
def test_target_lost(now_s, obs_t, mode, pos, vel):
    d = target_lost(EST, obs_t, now_s, P)
    assert d.mode == mode
    assert_allclose(d.position_enu_m, pos)
    assert_allclose(d.velocity_enu_mps, vel)
    assert d.observation_age_s == pytest.approx(now_s - (obs_t or 100.0))


def test_no_estimate_means_no_aim():
    d = target_lost(None, None, 5.0, P)
    assert d.mode == "none" and d.position_enu_m is None


@pytest.mark.parametrize("bad", [
    {"d_safe_m": 0.0}, {"d_safe_m": 20.0, "peer_timeout_s": -1.0},
    {"d_safe_m": 20.0, "growth_k": math.nan}, {"d_safe_m": 20.0, "radius_max_m": 10.0},
])
def test_bad_params_refused(bad):
    with pytest.raises(ValueError, match="failsafe"):
        FailsafeParams(**bad)


def test_from_config_maps_the_run_config_names():
    @dataclass
    class Cfg:
        peer_state_timeout_s: float = 1.5
        bus_lost_hold_s: float = 4.0
        target_lost_predict_s: float = 12.0

    p = FailsafeParams.from_config(Cfg(), d_safe_m=30.0, growth_k=2.0)
    assert (p.peer_timeout_s, p.bus_timeout_s, p.target_predict_s, p.growth_k) == \
        (1.5, 4.0, 12.0, 2.0)
    assert np.isfinite(p.radius_max_m)
