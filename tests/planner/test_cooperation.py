"""Cluster keeping (eqs. 21–25): f(d) shape, weights w_ij, the blended fluid, saturation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.planner.cooperation import cluster_velocity, cluster_weights, saturate, switch

D_INF, DD, V0 = 2000.0, 200.0, 50.0


def test_switch_shape():
    d = np.linspace(0, 4000, 4001)
    f = switch(d, D_INF, DD)
    assert (np.diff(f) >= 0).all()                         # monotone
    assert f[d <= D_INF - DD].max() < 1e-3                 # off well inside
    assert f[d >= D_INF].min() > 1 - 1e-3                  # on at d_inf
    assert switch(D_INF - DD / 2, D_INF, DD) == pytest.approx(0.5)  # centre of transition
    with pytest.raises(ValueError, match="delta_d"):
        switch(1.0, D_INF, 0.0)


def test_weights_single_and_pair():
    np.testing.assert_array_equal(cluster_weights([0.3]), [1.0])
    w = cluster_weights([0.2, 0.6])
    np.testing.assert_allclose(w, [0.4 / 1.2, 0.8 / 1.2])
    assert w.sum() == pytest.approx(1.0)


def test_weights_the_farthest_dominates_and_zero_over_zero_is_guarded():
    w = cluster_weights([1.0, 0.1, 0.0])
    np.testing.assert_allclose(w, [1.0, 0.0, 0.0])
    w = cluster_weights([1.0, 1.0, 0.2])
    assert np.isfinite(w).all()
    np.testing.assert_allclose(w, [0.5, 0.5, 0.0])


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=1, max_size=6))
def test_weights_bounded(fs):
    w = cluster_weights(np.array(fs))
    assert np.isfinite(w).all() and (w >= 0).all() and (w <= 1 + 1e-12).all()
    assert np.sum(w * np.array(fs)) <= 1 + 1e-12


def test_leader_and_close_followers_keep_their_own_field():
    p = np.array([[0.0, 0, 500], [300, 0, 500], [0, 400, 500]])
    planned = np.array([[10.0, 20, 0], [5, 5, 5], [0, 0, 0]])
    ub = np.array([0.0, 50.0, 1.0])
    np.testing.assert_array_equal(cluster_velocity(0, p, planned, ub, D_INF, DD, V0), ub)
    np.testing.assert_allclose(cluster_velocity(2, p, planned, ub, D_INF, DD, V0), ub,
                               atol=1e-9)


def test_follower_at_d_inf_is_pulled_back_toward_the_leader():
    p = np.array([[0.0, 0, 500], [D_INF + 100, 0, 500]])
    planned = np.array([[0.0, 30.0, 0.0], [0, 0, 0]])
    ub = np.array([50.0, 0.0, 0.0])       # own field would fly farther away
    u = cluster_velocity(1, p, planned, ub, D_INF, DD, V0)
    np.testing.assert_allclose(u, [-V0, 30.0, 0.0], atol=1e-3)  # u_ij + ū_1 only
    assert np.dot(u, p[0] - p[1]) > 0


def test_saturation_and_batch_axis():
    p = np.array([[[0.0, 0, 500], [D_INF + 500, 0, 500]]] * 4)
    planned = np.array([[[-60.0, 0, 0], [0, 0, 0]]] * 4)
    ub = np.zeros((4, 3))
    u = cluster_velocity(1, p, planned, ub, D_INF, DD, V0, v_max_mps=70.0)
    assert u.shape == (4, 3)
    np.testing.assert_allclose(np.linalg.norm(u, axis=-1), 70.0)  # ‖−50 − 60‖ = 110 → 70
    np.testing.assert_allclose(u[:, 0], -70.0)
    np.testing.assert_allclose(saturate([[3.0, 4, 0], [0, 0, 0]], 1.0), [[0.6, 0.8, 0], [0, 0, 0]])


def test_co_located_uavs_are_finite():
    p = np.zeros((3, 3))
    u = cluster_velocity(2, p, np.ones((3, 3)), np.array([1.0, 0, 0]), D_INF, DD, V0, 70.0)
    assert np.isfinite(u).all()


def test_bad_index_is_an_error():
    with pytest.raises(ValueError, match="out of range"):
        cluster_velocity(3, np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(3), D_INF, DD, V0)


def test_virtual_centers_active_only_when_closing_and_near():
    from companion.planner.cooperation import VIRTUAL_PARK_M, virtual_centers

    p_i = np.array([0.0, 0.0, 1000.0])
    p_prev = np.array([[100.0, 0, 1000], [-100.0, 0, 1000], [900.0, 0, 1000]])
    ubar = np.zeros((3, 3))
    u_i = np.array([50.0, 0.0, 0.0])  # flying +x: toward 0 and 2, away from 1
    c, active = virtual_centers(p_i, u_i, p_prev, ubar, 500.0)
    np.testing.assert_array_equal(active, [True, False, False])  # 2 is out of range
    np.testing.assert_array_equal(c[0], p_prev[0])
    np.testing.assert_allclose(c[1:], np.tile(p_i + [0, 0, VIRTUAL_PARK_M], (2, 1)))
    # what counts is the relative velocity: a leader running away faster is no threat
    c, active = virtual_centers(p_i, u_i, p_prev[:1], np.array([[60.0, 0, 0]]), 500.0)
    assert not active.any()
    # batch axis
    cb, ab = virtual_centers(np.tile(p_i, (4, 1)), np.tile(u_i, (4, 1)),
                             np.tile(p_prev, (4, 1, 1)), np.zeros((4, 3, 3)), 500.0)
    assert cb.shape == (4, 3, 3) and ab.shape == (4, 3) and (ab == [True, False, False]).all()


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-600.0, 600.0), min_size=3, max_size=3),
       st.lists(st.floats(-80.0, 80.0), min_size=3, max_size=3))
def test_hits_sphere_is_the_straight_closest_approach(diff, rel):
    """hits_sphere says whether ‖d + r t‖ < radius for some t ≥ 0 (checked on a fine grid
    of t, away from the boundary where the grid cannot decide)."""
    from companion.planner.cooperation import hits_sphere

    d, r = np.array(diff), np.array(rel)
    radius = 120.0
    t = np.linspace(0.0, 100.0, 200001)
    dist = np.linalg.norm(d[None] + r[None] * t[:, None], axis=-1).min()
    if abs(dist - radius) < 1.0 or (r @ r < 1e-6):
        return
    got = hits_sphere(d @ d, r @ d, r @ r, radius**2)
    assert bool(got) == (dist < radius), (dist, got)


def test_hits_sphere_cases_and_batch():
    from companion.planner.cooperation import hits_sphere

    d = np.array([[300.0, 0, 0], [300.0, 200.0, 0], [300.0, 0, 0], [50.0, 0, 0]])
    r = np.array([[-40.0, 0, 0], [-40.0, 0, 0], [40.0, 0, 0], [40.0, 0, 0]])
    got = hits_sphere((d * d).sum(-1), (r * d).sum(-1), (r * r).sum(-1), 120.0**2)
    # head-on: hits; passing 200 m aside: misses; separating: misses; inside: hits
    np.testing.assert_array_equal(got, [True, False, False, True])


def test_hits_sphere_within_a_horizon_and_deflects():
    """A head-on approach from 300 m at 40 m/s reaches a 120 m sphere after 4.5 s: inside a
    5 s horizon, not a 4 s one. `deflects` asks for the near zone (Γ < NEAR_GAMMA, radius
    √2 · 120 ≈ 170 m) within a half turn at ω_max (π/ω_max = 6 s at 30°/s)."""
    from companion.planner.cooperation import deflects, hits_sphere

    d2, c, r2 = 300.0**2, -40.0 * 300.0, 40.0**2
    assert hits_sphere(d2, c, r2, 120.0**2, 5.0) and not hits_sphere(d2, c, r2, 120.0**2, 4.0)
    w = np.radians(30.0)
    # passing 150 m aside (near, not inside) from 300 m ahead: deflects; 200 m aside: not
    for aside, want in ((150.0, True), (200.0, False)):
        d = np.array([300.0, aside, 0.0])
        r = np.array([-40.0, 0.0, 0.0])
        assert bool(deflects(d @ d, r @ d, r @ r, 120.0**2, w)) == want
    # the same 150 m pass but 2000 m ahead (50 s away, beyond 6 s): not yet
    d = np.array([2000.0, 150.0, 0.0])
    assert not deflects(d @ d, r @ d, r @ r, 120.0**2, w)
