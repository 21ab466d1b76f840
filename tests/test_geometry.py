"""Signed distance to the true obstacle shapes: hand cases and Hypothesis invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from companion.geometry import signed_distance_m
from companion.scenario import Motion, ObstacleSpec

ORIGIN = np.zeros(3)


def _spec(shape: str, **kw) -> ObstacleSpec:
    return ObstacleSpec(id="o", shape=shape, motion=Motion.constant((0.0, 0.0, 0.0)), **kw)


SPHERE = _spec("sphere", radius_m=100.0)
CYL = _spec("cylinder", radius_m=100.0, height_m=300.0)
CONE = _spec("cone", radius_m=300.0, height_m=400.0)
BOX = _spec("box", size_m=(100.0, 50.0, 20.0))
SQ_SPHERE = _spec("superquadric", size_m=(100.0, 100.0, 100.0), exponents=(1.0, 1.0, 1.0))
SQ_BLOCK = _spec("superquadric", size_m=(100.0, 60.0, 80.0), exponents=(1.0, 1.0, 4.0))

# (spec, point, expected signed distance) worked out by hand.
HAND = [
    (SPHERE, (300, 0, 0), 200.0),
    (SPHERE, (0, 0, 0), -100.0),
    (SPHERE, (30, 40, 0), -50.0),
    (CYL, (0, 0, 400), 100.0),                       # above the flat top
    (CYL, (250, 0, 150), 150.0),                     # beside the wall
    (CYL, (0, 0, 150), -100.0),                      # on the axis, mid-height: wall nearest
    (CYL, (0, 0, 20), -20.0),                        # just above the base disc
    (CYL, (130, 0, -40), 50.0),                      # below and outside: to the base rim
    (CYL, (0, 0, -10), 10.0),                        # under the base
    (CONE, (0, 0, 500), 100.0),                      # above the apex: apex nearest
    (CONE, (0, 0, -50), 50.0),                       # under the base disc
    (CONE, (340, 0, -30), 50.0),                     # beyond the rim, below: rim nearest
    (CONE, (0, 0, 10), -10.0),                       # inside just above base
    # on the slant's outward normal (4, 3)/5 from its midpoint (150, 200): 50 m out
    (CONE, (150 + 40, 0, 200 + 30), 50.0),
    (CONE, (0, 150 + 40, 200 + 30), 50.0),           # same, another meridian
    (BOX, (0, 0, 50), 30.0),
    (BOX, (130, 90, 20), 50.0),                      # edge region: (30, 40, 0) → 50
    (BOX, (0, 0, 0), -20.0),
    (SQ_SPHERE, (0, 0, 250), 150.0),
    (SQ_SPHERE, (60, 0, 0), -40.0),
    (SQ_BLOCK, (0, 0, 130), 50.0),                   # above the flat-ish top face
    (SQ_BLOCK, (0, 160, 0), 100.0),                  # off the elliptic side at y = 60
]


@pytest.mark.parametrize(("spec", "point", "expected"), HAND)
def test_hand_cases(spec: ObstacleSpec, point, expected: float) -> None:
    got = signed_distance_m(spec, ORIGIN, np.array(point, dtype=float))
    assert_allclose(got, expected, atol=1e-6)


def test_reference_point_moves_the_shape() -> None:
    ref = np.array([1000.0, -500.0, 50.0])
    pts = np.array([[0, 0, 400], [250, 0, 150]], dtype=float)
    assert_allclose(signed_distance_m(CYL, ref, pts + ref), [100.0, 150.0], atol=1e-9)


def test_vectorised_shape_kept() -> None:
    pts = np.zeros((4, 5, 3))
    for spec in (SPHERE, CYL, CONE, BOX, SQ_BLOCK):
        assert signed_distance_m(spec, ORIGIN, pts).shape == (4, 5)


def test_superquadric_sphere_matches_sphere() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-400, 400, size=(500, 3))
    assert_allclose(signed_distance_m(SQ_SPHERE, ORIGIN, pts),
                    signed_distance_m(SPHERE, ORIGIN, pts), atol=1e-6)


def test_superquadric_high_exponent_approaches_box() -> None:
    # Γ with exponents 10 is within a few metres of the box of the same half sizes.
    sq = _spec("superquadric", size_m=(100.0, 50.0, 20.0), exponents=(10.0, 10.0, 10.0))
    rng = np.random.default_rng(4)
    pts = rng.uniform(-300, 300, size=(300, 3))
    assert_allclose(signed_distance_m(sq, ORIGIN, pts), signed_distance_m(BOX, ORIGIN, pts),
                    atol=12.0)


def _inside(spec: ObstacleSpec, p: np.ndarray) -> bool:
    x, y, z = p
    if spec.shape == "sphere":
        return math.dist(p, (0, 0, 0)) < spec.radius_m
    if spec.shape == "cylinder":
        return math.hypot(x, y) < spec.radius_m and 0 < z < spec.height_m
    if spec.shape == "cone":
        return 0 < z < spec.height_m and math.hypot(x, y) < spec.radius_m * (1 - z / spec.height_m)
    if spec.shape == "box":
        return all(abs(c) < h for c, h in zip(p, spec.size_m, strict=True))
    a, p_e = spec.size_m, spec.exponents
    return sum(abs(c / s) ** (2 * e) for c, s, e in zip(p, a, p_e, strict=True)) < 1


SHAPES = [SPHERE, CYL, CONE, BOX, SQ_SPHERE, SQ_BLOCK]
coord = st.floats(-600, 600, allow_nan=False)
point = st.tuples(coord, coord, coord).map(lambda v: np.array(v))


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(SHAPES), point)
def test_sign_matches_inside(spec: ObstacleSpec, p: np.ndarray) -> None:
    d = float(signed_distance_m(spec, ORIGIN, p))
    if abs(d) > 1e-6:
        assert (d < 0) == _inside(spec, p)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(SHAPES), point, point)
def test_one_lipschitz(spec: ObstacleSpec, p: np.ndarray, q: np.ndarray) -> None:
    dp, dq = signed_distance_m(spec, ORIGIN, np.stack([p, q]))
    assert abs(dp - dq) <= np.linalg.norm(p - q) + 1e-6


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(SHAPES), point)
def test_ball_of_radius_d_is_clear(spec: ObstacleSpec, p: np.ndarray) -> None:
    # Points at distance < |d| from p lie on the same side: |d| is not an over-estimate.
    d = float(signed_distance_m(spec, ORIGIN, p))
    if abs(d) < 1e-6:
        return  # on the surface to rounding: no side to keep
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    near = p + 0.999 * abs(d) * dirs
    assert all(_inside(spec, x) == (d < 0) for x in near)
