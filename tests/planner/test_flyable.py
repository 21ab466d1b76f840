"""Tests of iifds.flyable (flyable tangent, reversal, flyable speed), virtual_rules._escape and
virtual_rules._keep_clear (the spacing guard): what the planner relies on near an obstacle, inside
an earlier UAV's sphere and between the two."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.planner.iifds import NEAR_GAMMA, _escape, _keep_clear, flyable, modulate
from companion.planner.limits import FlightLimits
from companion.planner.obstacles import ObstacleState, build_field, gamma_normal

SETTINGS = settings(max_examples=50, deadline=None)
LIM = FlightLimits()
GLIM = (LIM.gamma_min_rad, LIM.gamma_max_rad)
SPHERE = build_field((ObstacleState("s", "sphere", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                    radius_m=1000.0),), 1.12, 100.0)


def _at(elev_rad: float, az_rad: float, gamma_value: float):
    """A point at Γ = gamma_value of the sphere model, elevation/azimuth from its centre;
    its Γ (1,) and n̂ (1, 3)."""
    r = SPHERE.axes_m[0, 0] * math.sqrt(gamma_value)
    p = r * np.array([math.cos(elev_rad) * math.cos(az_rad),
                      math.cos(elev_rad) * math.sin(az_rad), math.sin(elev_rad)])
    g, n = gamma_normal(SPHERE, p)
    return p, g, n


@SETTINGS
@given(st.floats(0.15, 1.2), st.floats(-math.pi, math.pi), st.floats(1.0, 1.9),
       st.floats(-1.0, 1.0), st.floats(20.0, 70.0))
def test_a_steep_climb_over_the_top_is_turned_within_the_tangent_plane(elev, az, g0, side,
                                                                        speed):
    """Above the equator the tangent that climbs over the top (γ = 90° − elevation, often
    beyond γ_max) is rotated until it flies at γ_max: still tangent (n̂·ū kept), same
    speed, |γ| ≤ γ_max (+ rounding)."""
    p, g, n = _at(elev, az, g0)
    nn = n[0]
    t1 = np.array([nn[1], -nn[0], 0.0]) / math.hypot(nn[0], nn[1])
    t2 = np.cross(nn, t1)                       # points down: −t2 climbs over the top
    u = speed * (side * 0.3 * t1 - t2)
    u = u / np.linalg.norm(u) * speed
    out = flyable(u[None], 0.0, g, n, GLIM)[0]
    assert abs(out @ nn - u @ nn) < 1e-9 * speed
    assert abs(np.linalg.norm(out) - speed) < 1e-9 * speed
    gam_out = math.atan2(out[2], math.hypot(out[0], out[1]))
    gam_in = math.atan2(u[2], math.hypot(u[0], u[1]))
    assert gam_out <= LIM.gamma_max_rad + 1e-9
    if gam_in <= LIM.gamma_max_rad:
        assert np.allclose(out, u)                  # flyable already: unchanged
    # the horizontal part no longer points more inward than before
    assert out[:2] @ nn[:2] >= u[:2] @ nn[:2] - 1e-9 * speed


def test_far_from_every_obstacle_nothing_changes():
    p, g, n = _at(0.8, 0.3, NEAR_GAMMA + 0.5)
    u = np.array([[0.0, 5.0, 60.0]])                 # steep, slow, and reversing
    assert flyable(u, 0.0, g, n, GLIM, np.array([[0.0, -40.0, 0.0]]), v_min_mps=30.0) is u


def test_a_reversal_toward_the_obstacle_asks_for_the_outward_side():
    """On the sphere's east side, heading north, asked to fly south-west: the shortest
    turn (counter-clockwise, through west) curves into the sphere, so the heading turned
    90° outward (east) is asked instead; the same reversal asked south-east is kept."""
    p, g, n = _at(0.0, 0.0, 1.2)                     # n̂ = +x (east)
    heading = np.array([[0.0, 40.0, 0.0]])
    into = np.array([[-30.0, -40.0, 0.0]])
    out = flyable(into, 0.0, g, n, GLIM, heading)[0]
    assert out[0] > 0 and abs(out[1]) < 1e-9 and math.isclose(np.hypot(*out[:2]), 50.0)
    away = np.array([[30.0, -40.0, 0.0]])
    assert np.array_equal(flyable(away, 0.0, g, n, GLIM, heading), away)


@SETTINGS
@given(st.floats(-1.2, 1.2), st.floats(-math.pi, math.pi), st.floats(1.0, 1.9),
       st.floats(1.0, 29.0))
def test_a_slow_tangent_flow_is_sped_up_along_itself(elev, az, g0, speed):
    """‖ū_xy‖ < v_min near the obstacle: ū is scaled to ‖ū_xy‖ = v_min, direction and
    so tangency kept (static obstacle, v = 0), instead of the filter's horizontal lift."""
    p, g, n = _at(elev, az, g0)
    nn = n[0]
    t1 = np.array([nn[1], -nn[0], 0.0]) / math.hypot(nn[0], nn[1])
    u = speed * t1 + 0.1 * speed * np.cross(nn, t1)
    out = flyable(u[None], 0.0, g, n, (-1.5, 1.5), v_min_mps=LIM.v_min_mps)[0]
    assert math.isclose(math.hypot(out[0], out[1]), LIM.v_min_mps, rel_tol=1e-9)
    assert np.allclose(np.cross(out, u), 0.0, atol=1e-9 * LIM.v_min_mps ** 2)


@SETTINGS
@given(st.floats(0.05, 0.99), st.tuples(*[st.floats(-1.0, 1.0)] * 3),
       st.tuples(*[st.floats(-60.0, 60.0)] * 3), st.tuples(*[st.floats(-60.0, 60.0)] * 3))
def test_inside_a_virtual_sphere_the_flow_leaves_it(depth, d, u, v_w):
    """Inside an earlier UAV's sphere (Γ = depth² < 1) the flow's outward speed relative
    to that UAV is at least (v_max − v_min)(1 − Γ); outside nothing changes."""
    dvec = np.asarray(d) + np.array([1e-3, 0.0, 0.0])
    n = dvec / np.linalg.norm(dvec)
    g = np.array([depth ** 2])
    e = LIM.v_max_mps - LIM.v_min_mps
    ubar = np.asarray(u)
    out = _escape(ubar, g, n[None], np.ones(1), np.asarray(v_w)[None], e)
    assert n @ (out - np.asarray(v_w)) >= e * (1.0 - g[0]) - 1e-9
    assert np.array_equal(_escape(ubar, np.array([1.0]), n[None], np.ones(1),
                                  np.asarray(v_w)[None], e), ubar)


def test_modulate_with_limits_is_the_planners_field_and_without_is_eq20():
    """`modulate(..., limits)` bends the steep climb over the sphere; without limits it is
    eq. (20) alone (the section 6.2 streamlines and tests keep the paper's field)."""
    p, g, n = _at(0.6, 0.0, 1.0)
    u = np.array([-50.0, 0.0, 0.0])        # straight at the sphere, above its equator,
    up = math.pi / 2        # θ = π/2: the push −(n̂·u) t̂ = (n̂·u) t̂2 climbs over the top
    plain = modulate(p, u, SPHERE, 1.0, 1.0, up)
    bent = modulate(p, u, SPHERE, 1.0, 1.0, up, limits=LIM)
    assert math.atan2(plain[2], math.hypot(*plain[:2])) > LIM.gamma_max_rad + 0.1
    assert math.atan2(bent[2], math.hypot(*bent[:2])) <= LIM.gamma_max_rad + 1e-9
    assert abs(bent @ n[0]) < 1e-9 * 50.0 and abs(plain @ n[0]) < 1e-9 * 50.0


unit3 = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: np.linalg.norm(v) > 0.1)


@SETTINGS
@given(unit3, st.tuples(*[st.floats(-60.0, 60.0)] * 3), st.tuples(*[st.floats(-60.0, 60.0)] * 3),
       st.floats(0.0, 1.0), unit3, st.floats(1.0, 4.0))
def test_the_guard_takes_back_closing_the_real_stage_added(nv, first, ubar, coef, nr, g_r):
    """ū after the real stage, `first` after the virtual stage: the guard removes the
    fraction coef of the extra closing on the sphere (all of it at coef = 1 far from a
    real obstacle), never adds closing, and never pushes into a near real obstacle."""
    n_v = np.asarray(nv) / np.linalg.norm(nv)
    n_r = np.asarray(nr) / np.linalg.norm(nr)
    first, ubar = np.asarray(first), np.asarray(ubar)
    out = _keep_clear(ubar, first, n_v[None], np.array([coef]), np.array([g_r]), n_r[None])
    short = n_v @ (first - ubar)
    assert n_v @ out >= n_v @ ubar - 1e-9                      # never more closing
    if short <= 0.0 or coef == 0.0:
        assert np.array_equal(out, ubar)                       # nothing to take back
    if g_r >= NEAR_GAMMA:                                      # no real obstacle near
        assert n_v @ out == pytest.approx(n_v @ ubar + coef * max(short, 0.0), abs=1e-9)
    else:                                                      # near: not into it
        assert n_r @ out >= n_r @ ubar - 1e-9


def test_modulate_keeps_a_follower_from_being_turned_into_an_earlier_uav():
    """A follower just outside an earlier UAV's sphere (Γ_v = 1.05²), both flying east at
    the same speed, heads for a real sphere whose tangential push turns it north, toward
    that UAV. Eq. (20) alone (no limits) closes on the UAV at tens of m/s; the planner's
    field (limits) takes back the fraction ω̃ Γ_v^{-1/ρ} = 1/1.05² of that closing."""
    from companion.planner.obstacles import virtual_spheres

    r_v = 120.0
    p = np.array([0.0, 0.0, 1000.0])
    leader = p + np.array([0.0, 1.05 * r_v, 0.0])           # north of the follower
    real = build_field((ObstacleState("s", "sphere", (1400.0, 0.0, 1000.0), (0.0, 0.0, 0.0),
                                      radius_m=1000.0),), 1.12, 100.0)     # east, Γ ≈ 1.3
    u = ubar_j = np.array([45.0, 0.0, 0.0])
    fld = virtual_spheres(leader[None], ubar_j[None], r_v, ["uav0"]).concat(real)
    n_v = (p - leader) / np.linalg.norm(p - leader)
    closing = {}
    for theta in (0.0, math.pi):           # the real sphere's push north, or south
        plain = modulate(p, u, fld, 1.0, 1.0, theta)
        kept = modulate(p, u, fld, 1.0, 1.0, theta, limits=LIM)
        closing[theta] = (-(n_v @ (plain - ubar_j)), -(n_v @ (kept - ubar_j)))
    north = max(closing, key=lambda t: closing[t][0])
    c_plain, c_kept = closing[north]
    assert c_plain > 10.0, closing                         # the real stage turns it in
    assert c_kept == pytest.approx(c_plain * (1.0 - 1.0 / 1.05 ** 2), rel=1e-6), closing
    south = min(closing, key=lambda t: closing[t][0])
    assert closing[south][1] <= 0.0                        # pushed away: nothing to undo


def test_a_guard_only_sphere_does_not_bend_the_flow_but_still_guards():
    """`modulate(..., guard_only=[True])`: the earlier UAV's sphere is not in the first
    stage (the flow is the real field's alone) but the closing on it that the real stage
    adds is still taken back by ω̃ Γ_v^{-1/ρ} = 1/1.05² (docs/planner.md, "Deflect only a
    motion that comes near")."""
    from companion.planner.obstacles import virtual_spheres

    r_v = 120.0
    p = np.array([0.0, 0.0, 1000.0])
    leader = p + np.array([0.0, 1.05 * r_v, 0.0])
    real = build_field((ObstacleState("s", "sphere", (1400.0, 0.0, 1000.0), (0.0, 0.0, 0.0),
                                      radius_m=1000.0),), 1.12, 100.0)
    u, ubar_j = np.array([45.0, 0.0, 0.0]), np.array([40.0, 3.0, 0.0])
    fld = virtual_spheres(leader[None], ubar_j[None], r_v, ["uav0"]).concat(real)
    n_v = (p - leader) / np.linalg.norm(p - leader)
    seen = set()
    for theta in (0.0, math.pi):
        alone = modulate(p, u, real, 1.0, 1.0, theta, limits=LIM)
        both = modulate(p, u, fld, 1.0, 1.0, theta, limits=LIM)
        guard = modulate(p, u, fld, 1.0, 1.0, theta, limits=LIM, guard_only=np.array([True]))
        add = n_v @ (u - alone)                   # closing the real stage added
        if add > 1.0:
            seen.add("in")
            assert n_v @ (guard - alone) == pytest.approx(add / 1.05 ** 2, rel=1e-6)
        elif add < 0.0:
            seen.add("out")
            np.testing.assert_allclose(guard, alone, rtol=0, atol=1e-9)
        assert not np.allclose(both, guard)       # the full sphere does bend the flow
    assert seen == {"in", "out"}
