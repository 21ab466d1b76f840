"""Tests of companion.planner.obstacles: eq. (5) models, buffer containment, finite Γ/∇Γ."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.planner.obstacles import (
    GAMMA_MAX,
    ObstacleField,
    ObstacleState,
    build_field,
    gamma,
    gamma_gradient,
    gamma_normal,
    virtual_spheres,
)

SETTINGS = settings(max_examples=60, deadline=None)
ZERO = np.zeros(3)


# --- exact (unsigned, 0 inside) distances to the TRUE shapes, independent of the module ---
def _seg_dist(px, pz, ax, az, bx, bz):
    """Distance from 2-D points (px, pz) to the segment a–b."""
    dx, dz = bx - ax, bz - az
    t = np.clip(((px - ax) * dx + (pz - az) * dz) / (dx * dx + dz * dz), 0.0, 1.0)
    return np.hypot(px - ax - t * dx, pz - az - t * dz)


def true_distance(s: ObstacleState, pts: np.ndarray) -> np.ndarray:
    ref = s.reference_m
    d = pts - ref
    if s.shape == "sphere":
        return np.maximum(np.linalg.norm(d, axis=-1) - s.radius_m, 0.0)
    if s.shape == "box":
        return np.linalg.norm(np.maximum(np.abs(d) - np.asarray(s.size_m), 0.0), axis=-1)
    rho = np.hypot(d[..., 0], d[..., 1])
    z = d[..., 2]
    r, h = s.radius_m, s.height_m
    if s.shape == "cylinder":
        q = np.maximum(rho - r, 0.0)
        v = np.maximum(np.maximum(-z, z - h), 0.0)
        return np.hypot(q, v)
    assert s.shape == "cone"
    # solid of revolution of the triangle (0,0), (r,0), (0,h) in the (ρ, z) half-plane
    inside = (z >= 0) & (rho / r + z / h <= 1.0)
    dist = np.minimum(_seg_dist(rho, z, 0.0, 0.0, r, 0.0), _seg_dist(rho, z, r, 0.0, 0.0, h))
    return np.where(inside, 0.0, dist)


def interior_point(s: ObstacleState) -> np.ndarray:
    if s.shape in ("cylinder",):
        return s.reference_m + [0, 0, s.height_m / 2]
    if s.shape == "cone":
        return s.reference_m + [0, 0, s.height_m / 4]
    return s.reference_m.copy()


def shell_points(s: ObstacleState, buffer_m: float, dirs: np.ndarray) -> np.ndarray:
    """Points at exact distance buffer_m from the true (convex) shape, one per ray."""
    c = interior_point(s)
    lo = np.zeros(len(dirs))
    hi = np.full(len(dirs), 1.0)
    for _ in range(80):  # grow hi until outside the shell (bounded)
        far = true_distance(s, c + hi[:, None] * dirs) < buffer_m
        if not far.any():
            break
        hi = np.where(far, hi * 2.0, hi)
    for _ in range(100):  # bisection on the convex distance along the ray
        mid = 0.5 * (lo + hi)
        out = true_distance(s, c + mid[:, None] * dirs) >= buffer_m
        hi = np.where(out, mid, hi)
        lo = np.where(out, lo, mid)
    return c + hi[:, None] * dirs


def unit_dirs(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    # include the axes and the diagonals: the corners/rims of the true shapes
    extra = np.array(
        [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
        + [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)],
        dtype=float,
    )
    v = np.concatenate([v, extra])
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@st.composite
def true_shapes(draw) -> ObstacleState:
    shape = draw(st.sampled_from(["sphere", "cylinder", "cone", "box"]))
    ref = draw(st.tuples(*[st.floats(-5000, 5000)] * 3))
    dim = st.floats(20.0, 3000.0)
    if shape == "sphere":
        return ObstacleState("o", shape, ref, ZERO, radius_m=draw(dim))
    if shape in ("cylinder", "cone"):
        return ObstacleState("o", shape, ref, ZERO, radius_m=draw(dim), height_m=draw(dim))
    return ObstacleState("o", shape, ref, ZERO, size_m=draw(st.tuples(dim, dim, dim)))


@SETTINGS
@given(
    true_shapes(),
    st.floats(0.0, 300.0),
    st.floats(1.0, 1.3),
    st.integers(0, 2**32 - 1),
)
def test_model_contains_true_shape_grown_by_buffer(s, buffer_m, expansion, seed):
    fld = build_field([s], expansion, buffer_m)
    pts = shell_points(s, buffer_m, unit_dirs(np.random.default_rng(seed), 200))
    assert np.allclose(true_distance(s, pts), buffer_m, rtol=1e-6, atol=1e-6)
    g = gamma(fld, pts)[:, 0]
    assert np.all(g <= 1.0 + 1e-9), f"{s.shape}: max Γ' on the buffer shell {g.max()}"


@SETTINGS
@given(
    st.tuples(*[st.floats(20.0, 2000.0)] * 3),
    st.tuples(*[st.floats(0.5, 6.0)] * 3),
    st.floats(0.0, 300.0),
    st.integers(0, 2**32 - 1),
)
def test_superquadric_model_contains_buffer_shell(size, ex, buffer_m, seed):
    """Surface points of the true superquadric pushed out by buffer_m along the normal are
    at distance buffer_m (convex shape): they must lie inside the model (Γ' ≤ 1)."""
    s = ObstacleState("q", "superquadric", (10.0, -20.0, 300.0), ZERO, size_m=size, exponents=ex)
    true = ObstacleField(("q",), [s.reference_m], [size], [ex], [ZERO], [False])
    rng = np.random.default_rng(seed)
    share = rng.dirichlet(np.ones(3), size=300)  # |x_i/a_i|^{2p_i} on the simplex
    sign = rng.choice([-1.0, 1.0], size=(300, 3))
    surf = s.reference_m + sign * np.asarray(size) * share ** (1.0 / (2.0 * np.asarray(ex)))
    _, n_hat = gamma_normal(true, surf)
    pts = surf + buffer_m * n_hat[:, 0]
    g = gamma(build_field([s], 1.0, buffer_m), pts)[:, 0]
    assert np.all(g <= 1.0 + 1e-9), g.max()


def test_paper_expansion_alone_is_too_small_and_ours_is_not():
    """λ_d = 1.12 gives 60 m on a 500 m cylinder: less than a 100 m buffer (the brief)."""
    cyl = ObstacleState("c", "cylinder", (0, 0, 0), ZERO, radius_m=500, height_m=3000)
    fld = build_field([cyl], 1.12, 100.0)
    side = np.array([[500 + 100.0, 0, 1500], [0, -600.0, 200], [424.3, 424.3, 2900]])
    assert np.all(gamma(fld, side) <= 1.0)
    assert fld.axes_m[0, 0] >= 1.12 * 500


def test_model_is_at_least_the_paper_scaling():
    s = ObstacleState("s", "sphere", (0, 0, 0), ZERO, radius_m=1000.0)
    assert build_field([s], 1.12, 10.0).axes_m[0, 0] == pytest.approx(1120.0)
    assert build_field([s], 1.0, 100.0).axes_m[0, 0] > 1100.0


def test_cone_is_one_sided_and_flagged():
    k = ObstacleState("k", "cone", (0, 0, 0), ZERO, radius_m=600, height_m=2500)
    fld = build_field([k], 1.12, 100.0)
    assert fld.half_space.tolist() == [True]
    assert fld.exponents[0, 2] == 0.5
    z0 = fld.center_m[0, 2]
    below = np.array([[100.0, 0.0, z0 - 50.0], [100.0, 0.0, z0 - 5000.0]])
    # below the centre only the horizontal terms count
    assert np.allclose(gamma(fld, below)[:, 0], (100.0 / fld.axes_m[0, 0]) ** 2)
    _, grad = gamma_gradient(fld, below)
    assert np.all(grad[:, 0, 2] == 0.0)


@SETTINGS
@given(
    st.sampled_from(["sphere", "cylinder", "cone", "box", "superquadric"]),
    st.integers(0, 2**32 - 1),
)
def test_gamma_and_gradient_match_the_direct_formula(shape, seed):
    rng = np.random.default_rng(seed)
    kw = {
        "sphere": {"radius_m": 300.0},
        "cylinder": {"radius_m": 300.0, "height_m": 900.0},
        "cone": {"radius_m": 300.0, "height_m": 900.0},
        "box": {"size_m": (200.0, 300.0, 400.0)},
        "superquadric": {"size_m": (200.0, 300.0, 400.0), "exponents": (0.7, 1.5, 3.0)},
    }[shape]
    fld = build_field([ObstacleState("o", shape, (50, 60, 70), ZERO, **kw)], 1.1, 50.0)
    pts = fld.center_m[0] + rng.uniform(-1500, 1500, size=(200, 3))
    d = (pts - fld.center_m[0]) / fld.axes_m[0]
    if fld.half_space[0]:
        d[:, 2] = np.where(d[:, 2] < 0, 0.0, d[:, 2])
    direct = (np.abs(d) ** (2 * fld.exponents[0])).sum(axis=-1)
    g, grad = gamma_gradient(fld, pts)
    assert np.allclose(g[:, 0], direct, rtol=1e-12)
    h = 1e-3
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (gamma(fld, pts + e) - gamma(fld, pts - e))[:, 0] / (2 * h)
        assert np.allclose(grad[:, 0, k], fd, rtol=1e-5, atol=1e-9 * np.abs(direct).max())
    _, n_hat = gamma_normal(fld, pts)
    unit = grad[:, 0] / np.linalg.norm(grad[:, 0], axis=-1, keepdims=True)
    assert np.allclose(n_hat[:, 0], unit, atol=1e-12)


def test_finite_everywhere_including_centres_far_points_and_huge_exponents():
    states = [
        ObstacleState("s", "sphere", (0, 0, 0), ZERO, radius_m=1.0),
        ObstacleState("c", "cylinder", (10, 0, 0), ZERO, radius_m=1.0, height_m=1.0),
        ObstacleState("k", "cone", (0, 10, 0), ZERO, radius_m=1.0, height_m=1.0),
        ObstacleState("b", "box", (0, 0, 10), ZERO, size_m=(1.0, 1.0, 1.0)),
        ObstacleState("q", "superquadric", (5, 5, 5), ZERO, size_m=(1e-3, 1.0, 1e3),
                      exponents=(200.0, 0.5, 50.0)),
    ]
    fld = build_field(states, 1.12, 0.0)
    rng = np.random.default_rng(3)
    pts = np.concatenate([
        fld.center_m,  # exact centres
        rng.uniform(-1e6, 1e6, size=(500, 3)),
        np.array([[1e6, 1e6, 1e6], [-1e6, 0, 0], [0, 0, -1e6], [1e9, -1e9, 1e9]]),
        fld.center_m + rng.normal(scale=1e-6, size=fld.center_m.shape),
    ])
    g, grad = gamma_gradient(fld, pts)
    g2, n_hat = gamma_normal(fld, pts)
    assert np.all(np.isfinite(g)) and np.all(np.isfinite(grad)) and np.all(np.isfinite(n_hat))
    assert np.all((g >= 0) & (g <= GAMMA_MAX))
    assert np.array_equal(g, g2)
    assert g.max() > 1e250  # the huge-exponent model really reaches the clamp
    centre_grad = grad[np.arange(5), np.arange(5)]
    assert np.all(centre_grad == 0.0)
    norms = np.linalg.norm(n_hat, axis=-1)
    assert np.all((np.abs(norms - 1.0) < 1e-12) | (norms == 0.0))


def test_virtual_spheres_concat_and_empty():
    v = virtual_spheres([[0, 0, 0], [500, 0, 0]], [[1, 0, 0], [0, 2, 0]], 100.0, ("u1", "u2"))
    assert v.size == 2 and v.ids == ("u1", "u2")
    assert np.allclose(gamma(v, [[100.0, 0, 0]])[0, 0], 1.0)  # radius IS the model
    real = build_field([ObstacleState("s", "sphere", (0, 0, 900), ZERO, radius_m=50)], 1.1, 10)
    both = real.concat(v)
    assert both.ids == ("s", "u1", "u2") and both.center_m.shape == (3, 3)
    assert np.allclose(gamma(both, [[0, 0, 0]])[0, 1:], gamma(v, [[0, 0, 0]])[0])
    e = ObstacleField.empty()
    assert e.size == 0
    assert gamma(e, np.zeros((4, 3))).shape == (4, 0)
    assert e.concat(v).size == 2
    assert build_field([], 1.12, 100.0).size == 0


def test_moved_field_broadcasts_over_a_batch():
    fld = build_field([ObstacleState("s", "sphere", (0, 0, 0), ZERO, radius_m=100.0),
                       ObstacleState("b", "box", (900, 0, 0), ZERO, size_m=(50, 50, 50))],
                      1.12, 10.0)
    shift = np.array([[0.0, 0, 0], [10, 20, 30], [-400, 0, 7]])
    batch = fld.moved(fld.center_m + shift[:, None, :], np.zeros((3, 2, 3)))
    pts = np.array([[1, 2, 3], [40, 50, 60], [700, 8, 9.0]])
    expect = np.stack([gamma(fld, pts[k] - shift[k]) for k in range(3)])
    assert np.allclose(gamma(batch, pts), expect)
    with pytest.raises(ValueError, match="end in"):
        fld.moved(np.zeros((3, 3)), np.zeros((3, 3)))
    # a batched field concatenated with virtual spheres at batched positions
    vc = np.array([[[0, 0, 500.0]], [[0, 0, 600]], [[0, 0, 700]]])
    virt = virtual_spheres(vc[0], np.zeros((1, 3)), 100.0, ("u1",)).moved(vc, np.ones((3, 1, 3)))
    both = batch.concat(virt)
    assert both.ids == ("s", "b", "u1") and both.center_m.shape == (3, 3, 3)
    expect_v = np.stack([gamma(virtual_spheres(vc[k], np.zeros((1, 3)), 100.0, ("u1",)),
                               pts[k]) for k in range(3)])
    assert np.allclose(gamma(both, pts), np.concatenate([expect, expect_v], axis=-1))
    assert np.allclose(both.velocity_mps[:, 2], 1.0)
    assert batch.concat(ObstacleField.empty()).center_m.shape == (3, 2, 3)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"shape": "torus"}, "not one of"),
        ({"shape": "sphere"}, "needs radius_m"),
        ({"shape": "sphere", "radius_m": -1.0}, "radius_m must be"),
        ({"shape": "cone", "radius_m": 1.0}, "needs height_m"),
        ({"shape": "box", "size_m": (1.0, 2.0)}, "size_m must be 3"),
        ({"shape": "superquadric", "size_m": (1, 1, 1), "exponents": (0.3, 1, 1)}, "≥ 0.5"),
        ({"shape": "sphere", "radius_m": 1.0, "reference_m": (0, np.nan, 0)}, "finite"),
        ({"shape": "cylinder", "radius_m": "wide", "height_m": 3.0}, "radius_m must be"),
    ],
)
def test_bad_obstacle_states_are_rejected_with_a_reason(kwargs, match):
    base = {"id": "bad", "reference_m": (0, 0, 0), "velocity_mps": (0, 0, 0)}
    with pytest.raises(ValueError, match=match):
        ObstacleState(**(base | kwargs))


def test_state_dims_become_plain_values():
    s = ObstacleState("q", "superquadric", [1, 2, 3], np.zeros(3), size_m=np.array([1, 2, 3]),
                      exponents=[1, 2, 3])
    assert s.size_m == (1.0, 2.0, 3.0) and s.exponents == (1.0, 2.0, 3.0)
    assert s.reference_m.dtype == np.float64 and not s.reference_m.flags.writeable
    c = ObstacleState("c", "cylinder", (0, 0, 0), ZERO, radius_m=np.float32(5), height_m=7)
    assert type(c.radius_m) is float and type(c.height_m) is float


def test_bad_build_arguments():
    s = ObstacleState("s", "sphere", (0, 0, 0), ZERO, radius_m=1.0)
    with pytest.raises(ValueError, match="expansion"):
        build_field([s], 0.9, 10.0)
    with pytest.raises(ValueError, match="buffer_m"):
        build_field([s], 1.1, -1.0)
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        gamma(build_field([s], 1.1, 1.0), np.zeros((4, 2)))


@settings(max_examples=25, deadline=None)
@given(
    st.sampled_from(["sphere", "cylinder", "cone", "box", "superquadric"]),
    st.tuples(*[st.floats(50.0, 2000.0)] * 3),
    st.tuples(*[st.floats(0.5, 6.0)] * 3),
    st.floats(10.0, 300.0),
    st.integers(0, 2**32 - 1),
)
def test_every_point_within_the_buffer_of_the_true_shape_is_inside_the_model(
    shape, dims, ex, buffer_m, seed
):
    """Cross-check with companion.geometry's signed distance (the metric runs are judged
    by): random points closer than buffer_m to the true shape all have Γ' ≤ 1."""
    from companion.geometry import signed_distance_m

    kw = {
        "sphere": {"radius_m": dims[0]},
        "cylinder": {"radius_m": dims[0], "height_m": dims[1]},
        "cone": {"radius_m": dims[0], "height_m": dims[1]},
        "box": {"size_m": dims},
        "superquadric": {"size_m": dims, "exponents": ex},
    }[shape]
    s = ObstacleState("o", shape, (100.0, -200.0, 50.0), ZERO, **kw)
    rng = np.random.default_rng(seed)
    span = max(dims) + buffer_m
    pts = interior_point(s) + rng.uniform(-2 * span, 2 * span, size=(1500, 3))
    near = signed_distance_m(s, s.reference_m, pts) <= buffer_m
    g = gamma(build_field([s], 1.0, buffer_m), pts[near])[:, 0]
    assert np.all(g <= 1.0), (shape, g.max())
