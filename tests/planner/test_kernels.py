"""Edge cases of the compiled kernels (companion/planner/kernels*.py) behind the public
functions: any array layout the callers hand over, NaN passing through as in numpy, the
weights' sum order for many obstacles, and `flyable`'s "unchanged" contract."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.planner.iifds import flyable, weights
from companion.planner.limits import FlightLimits, limit_velocity
from companion.planner.obstacles import ObstacleState, build_field, gamma, gamma_normal


def _field():
    states = [ObstacleState("s", "sphere", (0, 0, 500), (5, 0, 0), radius_m=400),
              ObstacleState("c", "cylinder", (1500, 300, 0), (0, 0, 0), radius_m=300,
                            height_m=900),
              ObstacleState("k", "cone", (-900, 900, 0), (0, 3, 0), radius_m=500,
                            height_m=900)]
    return build_field(states, 1.12, 60.0)


def _reference_weights(g: np.ndarray) -> np.ndarray:
    """Table 1's normalised weights written out in numpy (the formula of iifds.weights)."""
    gg = np.maximum(g - 1.0, 0.0) + 1e-300
    gi = gg[..., None, :]
    om = (gi / (gi + gg[..., :, None])).prod(axis=-1)
    return om / om.sum(axis=-1, keepdims=True)


@pytest.mark.parametrize("w", [2, 3, 9, 20, 130])
def test_weights_match_the_formula_for_many_obstacles(w):
    rng = np.random.default_rng(w)
    g = 1.0 + rng.exponential(2.0, (7, w))
    g[0, 1] = 1.0                       # one row on a surface: that obstacle takes it all
    om = weights(g)
    np.testing.assert_allclose(om, _reference_weights(g), rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(om.sum(axis=-1), 1.0, rtol=1e-14)
    assert om[0, 1] == pytest.approx(1.0, abs=1e-12)


def test_views_f_order_and_read_only_arrays_give_the_same_numbers():
    fld = _field()
    rng = np.random.default_rng(3)
    pts = rng.uniform(-2000, 2000, (6, 3))
    g, n = gamma_normal(fld, pts)
    # a strided view, a Fortran-ordered copy and a read-only array of the same points
    wide = np.zeros((6, 5))
    wide[:, 1:4] = pts
    fortran = np.asfortranarray(pts)
    frozen = pts.copy()
    frozen.flags.writeable = False
    for other in (wide[:, 1:4], fortran, frozen):
        g2, n2 = gamma_normal(fld, other)
        assert np.array_equal(g, g2) and np.array_equal(n, n2)
    # weights on a column slice and on its transpose's transpose
    assert np.array_equal(weights(g[:, :2]), weights(np.ascontiguousarray(g[:, :2])))
    assert np.array_equal(weights(g.T.copy().T), weights(g))


def test_nan_input_propagates_instead_of_becoming_a_number():
    fld = _field()
    g = gamma(fld, np.array([[np.nan, 0.0, 500.0], [0.0, 0.0, 3000.0]]))
    assert np.isnan(g[0]).all()
    assert np.isfinite(g[1]).all()
    # the eq. (3) filter's own fallbacks still hold: a NaN wish holds the current velocity
    lim = FlightLimits()
    out = limit_velocity(np.array([50.0, 0.0, 0.0]), np.array([np.nan, 1.0, 0.0]), 0.5, lim,
                         1000.0)
    assert np.all(np.isfinite(out))
    assert out[0] == pytest.approx(50.0) and out[1] == pytest.approx(0.0)


def test_flyable_hands_back_the_same_object_when_nothing_is_near():
    fld = _field()
    pts = np.array([[20000.0, 0.0, 1000.0], [0.0, 20000.0, 1000.0]])
    g, n = gamma_normal(fld, pts)
    ubar = np.array([[0.0, 0.0, 60.0], [10.0, 0.0, -50.0]])   # steep, but far from all
    assert flyable(ubar, 0.0, g, n, (math.radians(-30), math.radians(30)),
                   np.array([[50.0, 0.0, 0.0]] * 2), v_min_mps=30.0) is ubar
    # near the sphere's top with a steep climb: bent, as a new array
    top = np.array([[0.0, 100.0, 500.0 + 520.0]])
    g, n = gamma_normal(fld, top)
    up = np.array([[5.0, 0.0, 60.0]])
    out = flyable(up, 0.0, g, n, (math.radians(-30), math.radians(30)), None, v_min_mps=0.0)
    assert out is not up and np.all(np.isfinite(out))
