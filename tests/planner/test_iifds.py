"""Tests of companion.planner.iifds: no penetration, weights, tangent basis, finiteness,
stability, moving obstacles, broadcasting, and the section 6.2 IFDS/IIFDS streamlines."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.planner.iifds import modulate, tangent_basis, weights
from companion.planner.obstacles import (
    ObstacleField,
    ObstacleState,
    build_field,
    gamma,
    gamma_normal,
)
from companion.planner.streamlines import streamline

SETTINGS = settings(max_examples=60, deadline=None)
ZERO = np.zeros(3)
RNG_SEEDS = st.integers(0, 2**32 - 1)


@st.composite
def obstacle_states(draw, moving: bool = False) -> ObstacleState:
    shape = draw(st.sampled_from(["sphere", "cylinder", "cone", "box", "superquadric"]))
    ref = draw(st.tuples(*[st.floats(-3000, 3000)] * 3))
    vel = draw(st.tuples(*[st.floats(-30, 30)] * 3)) if moving else ZERO
    dim = st.floats(50.0, 2000.0)
    kw: dict = {
        "sphere": lambda: {"radius_m": draw(dim)},
        "cylinder": lambda: {"radius_m": draw(dim), "height_m": draw(dim)},
        "cone": lambda: {"radius_m": draw(dim), "height_m": draw(dim)},
        "box": lambda: {"size_m": draw(st.tuples(dim, dim, dim))},
        "superquadric": lambda: {
            "size_m": draw(st.tuples(dim, dim, dim)),
            "exponents": draw(st.tuples(*[st.floats(0.5, 8.0)] * 3)),
        },
    }[shape]()
    return ObstacleState(shape, shape, ref, vel, **kw)


def surface_points(fld: ObstacleField, w: int, dirs: np.ndarray) -> np.ndarray:
    """Points with Γ_w = 1 on rays from obstacle w's centre (Γ increases along each ray)."""
    c = fld.center_m[w]
    one = ObstacleField(("w",), [c], [fld.axes_m[w]], [fld.exponents[w]], [ZERO],
                        [fld.half_space[w]])
    lo, hi = np.zeros(len(dirs)), np.full(len(dirs), 10.0 * fld.axes_m[w].max())
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        out = gamma(one, c + mid[:, None] * dirs)[:, 0] >= 1.0
        hi, lo = np.where(out, mid, hi), np.where(out, lo, mid)
    return c + 0.5 * (lo + hi)[:, None] * dirs


def random_dirs(rng: np.random.Generator, n: int, upper: bool = False) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    if upper:  # the cone's one-sided model is closed only above its centre
        v[:, 2] = np.abs(v[:, 2]) + 0.05
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def params(draw_rng: np.random.Generator, shape: tuple[int, ...]):
    return (draw_rng.uniform(0.1, 5.0, shape), draw_rng.uniform(0.1, 5.0, shape),
            draw_rng.uniform(-np.pi, np.pi, shape))


@SETTINGS
@given(st.lists(obstacle_states(), min_size=1, max_size=4), RNG_SEEDS,
       st.sampled_from(["iifds", "ifds"]))
def test_no_penetration_on_a_static_expanded_surface(states, seed, method):
    """n·(ū − v) = 0 where Γ_w = 1 (v = 0, static): the flow never enters the model.

    (Rounding puts half the points just inside, Γ < 1, where an outward flow is let out.)"""
    rng = np.random.default_rng(seed)
    fld = build_field(states, 1.12, 100.0)
    pts = surface_points(fld, 0, random_dirs(rng, 64, upper=bool(fld.half_space[0])))
    u = rng.normal(scale=50.0, size=pts.shape)
    rho, sigma, theta = params(rng, (64, fld.size))
    ubar = modulate(pts, u, fld, rho, sigma, theta, method)
    g, n_hat = gamma_normal(fld, pts)
    on_0 = np.all(g[:, 1:] > 1.0 + 1e-6, axis=-1)  # not also on/in another model
    normal = (n_hat[:, 0] * ubar).sum(axis=-1)
    tol = 1e-6 * np.linalg.norm(u, axis=-1)
    assert np.all(normal[on_0] >= -tol[on_0])  # never into the model
    # and exactly tangent (Γ ≥ 1, the paper's eq. 20; or an inward flow at Γ < 1)
    paper = on_0 & ((g[:, 0] >= 1.0) | ((n_hat[:, 0] * u).sum(-1) < 0))
    assert np.all(np.abs(normal[paper]) <= tol[paper])


@SETTINGS
@given(st.integers(1, 7), RNG_SEEDS)
def test_weights_are_normalised_and_pick_the_touched_surface(w, seed):
    rng = np.random.default_rng(seed)
    g = 1.0 + rng.exponential(scale=rng.choice([1e-3, 1.0, 1e3, 1e200]), size=(50, w))
    om = weights(g)
    assert np.all(np.isfinite(om)) and np.all(om >= 0)
    assert np.allclose(om.sum(axis=-1), 1.0)
    k = rng.integers(w, size=50)
    g[np.arange(50), k] = 1.0  # on surface k
    om = weights(g)
    assert np.allclose(om[np.arange(50), k], 1.0)
    g[np.arange(50), k] = 1.0 + 1e-9  # just outside: still ≈ 1
    near = weights(g)[np.arange(50), k]
    farthest_other = np.where(np.arange(w) == k[:, None], np.inf, g).min(axis=-1)
    assert np.all(near[farthest_other > 1.1] > 1.0 - 1e-6)


def test_weights_edge_cases():
    assert np.allclose(weights([[3.0, 3.0, 3.0]]), 1.0 / 3.0)  # the paper's ω sum to 0.75 here
    assert np.allclose(weights([[1.0, 1.0, 5.0]]), [[0.5, 0.5, 0.0]])  # two surfaces at once
    assert np.allclose(weights([[0.2, 7.0]]), [[1.0, 0.0]])  # Γ < 1 counts as on the surface
    assert weights(np.ones((2, 0))).shape == (2, 0)
    assert np.allclose(weights([[42.0]]), 1.0)


def _check_orthonormal(n_hat, t1, t2):
    for a, b in ((n_hat, t1), (n_hat, t2), (t1, t2)):
        assert np.allclose((a * b).sum(axis=-1), 0.0, atol=1e-12)
    for a in (n_hat, t1, t2):
        assert np.allclose(np.linalg.norm(a, axis=-1), 1.0)


@SETTINGS
@given(RNG_SEEDS)
def test_tangent_basis_is_orthonormal_including_vertical_normals(seed):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(100, 3))
    n[:10, :2] = 0.0  # straight above/below
    n[10:20, :2] *= 1e-9
    n_hat = n / np.linalg.norm(n, axis=-1, keepdims=True)
    u = rng.normal(size=(100, 3))
    u[:3, :2] = 0.0  # vertical flow over a vertical normal
    t1, t2 = tangent_basis(n_hat, u)
    _check_orthonormal(n_hat, t1, t2)
    assert np.allclose(t1[:, 2], 0.0)  # t1 = [Γy, −Γx, 0] is horizontal
    # regular normals: t1 ∥ [ny, −nx, 0] and t2 ∥ eq. (17) (same sense)
    g = n_hat[20:]
    t2_paper = np.stack([g[:, 0] * g[:, 2], g[:, 1] * g[:, 2], -(g[:, 0] ** 2 + g[:, 1] ** 2)], -1)
    assert np.allclose(np.cross(t2[20:], t2_paper), 0.0, atol=1e-12)
    assert np.all((t2[20:] * t2_paper).sum(-1) > 0)
    # degenerate fallback: horizontal and orthogonal to u
    assert np.allclose((t1[3:10] * u[3:10]).sum(axis=-1), 0.0, atol=1e-12)


def test_basis_straight_above_a_sphere_and_a_cylinder():
    fld = build_field([ObstacleState("s", "sphere", (0, 0, 0), ZERO, radius_m=300.0),
                       ObstacleState("c", "cylinder", (5000, 0, 0), ZERO, radius_m=300,
                                     height_m=900)], 1.12, 100.0)
    pts = np.array([[0, 0, 800.0], [0, 0, -800.0], [5000, 0, 2000.0], [0, 0, 399.9]])
    u = np.array([[30.0, 40, -5], [0, 0, 50], [-3, 2, 0], [1, 1, 1]])
    _, n_hat = gamma_normal(fld, pts)
    t1, t2 = tangent_basis(n_hat, u[:, None, :])
    _check_orthonormal(n_hat, t1, t2)
    ubar = modulate(pts, u, fld, 1.0, 1.0, 0.7)
    assert np.all(np.isfinite(ubar))


def test_finite_everywhere_in_a_large_domain():
    states = [
        ObstacleState("s", "sphere", (0, 0, 500), (3, 0, 0), radius_m=400),
        ObstacleState("c", "cylinder", (2000, 0, 0), (0, -9, 0), radius_m=500, height_m=3000),
        ObstacleState("k", "cone", (0, 3000, 0), ZERO, radius_m=600, height_m=2500),
        ObstacleState("b", "box", (-2000, 0, 800), ZERO, size_m=(300, 200, 100)),
        ObstacleState("q", "superquadric", (0, -2000, 900), (1, 1, 1), size_m=(1e-2, 5, 1e3),
                      exponents=(100.0, 0.5, 40.0)),
    ]
    fld = build_field(states, 1.12, 100.0)
    rng = np.random.default_rng(11)
    pts = np.concatenate([
        fld.center_m,
        rng.uniform(-1e6, 1e6, (300, 3)),
        rng.uniform(-5000, 5000, (2000, 3)),
        np.array([[1e6, 1e6, 1e6], [0, 0, 1e6], [0, 0, -1e6], [1e12, 0, 0]]),
    ])
    u = rng.normal(scale=50, size=pts.shape)
    u[:5] = 0.0
    for rho, sigma in ((0.1, 0.1), (5.0, 5.0), (0.1, 5.0)):
        for method in ("iifds", "ifds"):
            ubar = modulate(pts, u, fld, rho, sigma, rng.uniform(-np.pi, np.pi, fld.size), method)
            assert np.all(np.isfinite(ubar))
            # the modulation never amplifies the flow beyond 1 + 1 (repulsion ≤ 1, tangent ≤ 1)
            speed = np.linalg.norm(u, axis=-1) + np.linalg.norm(fld.velocity_mps, axis=-1).max()
            assert np.all(np.linalg.norm(ubar, axis=-1) <= 3.0 * speed + 1e-9)
    far = modulate(np.array([1e9, 0, 0]), np.array([50.0, 0, 0]), fld, 1.0, 1.0, 0.3)
    assert np.allclose(far, [50.0, 0, 0])  # far away the flow is untouched


@SETTINGS
@given(obstacle_states(), RNG_SEEDS)
def test_stability_u_dot_ubar_nonnegative(state, seed):
    """Paper 4.2.2: uᵀū ≥ 0 always for IFDS, and for IIFDS where cos<u,n>·cos<u,t> ≥ 0."""
    rng = np.random.default_rng(seed)
    fld = build_field([state], 1.12, 100.0)
    pts = fld.center_m[0] + rng.uniform(-3, 3, (500, 3)) * fld.axes_m[0]
    u = rng.normal(scale=50, size=pts.shape)
    rho, sigma, theta = params(rng, (500, 1))
    ifds = modulate(pts, u, fld, rho, sigma, theta, "ifds")
    assert np.all((ifds * u).sum(-1) >= -1e-9 * (u * u).sum(-1))
    ubar = modulate(pts, u, fld, rho, sigma, theta, "iifds")
    _, n_hat = gamma_normal(fld, pts)
    t1, t2 = tangent_basis(n_hat, u[:, None, :])
    t = np.cos(theta)[..., None] * t1 + np.sin(theta)[..., None] * t2
    holds = ((n_hat[:, 0] * u).sum(-1) * (t[:, 0] * u).sum(-1)) >= 0
    assert np.all((ubar * u).sum(-1)[holds] >= -1e-9 * (u * u).sum(-1)[holds])


@SETTINGS
@given(st.lists(obstacle_states(moving=True), min_size=1, max_size=3), RNG_SEEDS,
       st.floats(0.5, 100.0))
def test_relative_velocity_never_points_into_a_moving_obstacle(states, seed, decay):
    """On the surface of moving obstacle w: n·ū ≥ n·v_w (the UAV does not fall behind the
    approaching surface). The paper's exp(−Γ/λ_m) gives only exp(−1/λ_m)·n·v_w here."""
    rng = np.random.default_rng(seed)
    fld = build_field(states, 1.12, 100.0)
    pts = surface_points(fld, 0, random_dirs(rng, 64, upper=bool(fld.half_space[0])))
    u = rng.normal(scale=50.0, size=pts.shape)
    rho, sigma, theta = params(rng, (64, fld.size))
    ubar = modulate(pts, u, fld, rho, sigma, theta, "iifds", moving_decay=decay)
    g, n_hat = gamma_normal(fld, pts)
    on_0 = np.all(g[:, 1:] > 1.0 + 1e-6, axis=-1)
    rel_normal = (n_hat[:, 0] * (ubar - fld.velocity_mps[0])).sum(axis=-1)
    assert np.all(rel_normal[on_0] >= -1e-6 * (np.linalg.norm(u, axis=-1)[on_0] + 30.0))


def test_moving_obstacle_pushes_less_with_distance():
    """u = 0, an obstacle approaching along the normal: ū = e^{−(Γ−1)/λ_m} Γ^{−1/ρ} v_w."""
    fld = build_field([ObstacleState("s", "sphere", (0, 0, 0), (0, -20.0, 0), radius_m=100)],
                      1.0, 0.0)
    pts = np.array([[0, 100.0, 0], [0, 300.0, 0], [0, 3e5, 0]])
    ubar = modulate(pts, np.zeros((3, 3)), fld, 2.0, 1.0, 0.0, "ifds", moving_decay=10.0)
    g = np.array([1.0, 9.0, 9e6])
    assert np.allclose(ubar[:, 1], -20.0 * np.exp(-(g - 1) / 10.0) / g**0.5, rtol=1e-9)
    assert np.allclose(ubar[:, [0, 2]], 0.0)
    assert ubar[0, 1] == pytest.approx(-20.0)  # on the surface: carried along, not entered


def test_no_obstacles_returns_u_and_bad_input_is_rejected():
    u = np.array([[1.0, 2, 3], [4, 5, 6]])
    out = modulate(np.zeros((2, 3)), u, ObstacleField.empty(), 1.0, 1.0, 0.0)
    assert np.array_equal(out, u) and out is not u
    fld = build_field([ObstacleState("s", "sphere", (0, 0, 0), ZERO, radius_m=1)], 1.1, 0.0)
    with pytest.raises(ValueError, match="method"):
        modulate(u, u, fld, 1.0, 1.0, 0.0, method="apf")
    with pytest.raises(ValueError, match="rho"):
        modulate(u, u, fld, 0.0, 1.0, 0.0)
    with pytest.raises(ValueError, match="sigma"):
        modulate(u, u, fld, 1.0, np.array([[np.nan], [1.0]]), 0.0)
    with pytest.raises(ValueError, match="moving_decay"):
        modulate(u, u, fld, 1.0, 1.0, 0.0, moving_decay=0.0)


def test_batch_with_per_row_parameters_equals_single_calls():
    states = [ObstacleState("s", "sphere", (0, 0, 500), (5, 0, 0), radius_m=400),
              ObstacleState("c", "cylinder", (1500, 300, 0), ZERO, radius_m=300, height_m=900),
              ObstacleState("k", "cone", (-900, 900, 0), (0, 3, 0), radius_m=500, height_m=900)]
    fld = build_field(states, 1.12, 60.0)
    rng = np.random.default_rng(5)
    b = 16
    pts = rng.uniform(-2000, 2000, (b, 3))
    u = rng.normal(scale=50, size=(b, 3))
    rho, sigma, theta = params(rng, (b, 3))
    batch = modulate(pts, u, fld, rho, sigma, theta)
    single = np.stack([modulate(pts[i], u[i], fld, rho[i], sigma[i], theta[i]) for i in range(b)])
    assert np.allclose(batch, single, rtol=1e-12, atol=1e-12)
    # one point, a batch of parameter rows (B, W): one ū per row
    fan = modulate(pts[0], u[0], fld, rho, sigma, theta)
    assert fan.shape == (b, 3)
    assert np.allclose(fan, [modulate(pts[0], u[0], fld, rho[i], sigma[i], theta[i])
                             for i in range(b)], rtol=1e-12, atol=1e-12)
    # a batched (moved) field, one row per candidate, matches per-row fields
    shift = rng.normal(scale=100, size=(b, 1, 3))
    moved = fld.moved(fld.center_m + shift, np.broadcast_to(fld.velocity_mps, (b, 3, 3)))
    per_row = np.stack([modulate(pts[i] - shift[i, 0], u[i], fld, rho[i], sigma[i], theta[i])
                        for i in range(b)])
    assert np.allclose(modulate(pts, u, moved, rho, sigma, theta), per_row, rtol=1e-10)


# --- section 6.2: IFDS streamlines lie in a plane, IIFDS ones fill 3-D (acceptance) ---
START = np.array([0.0, 0.0, 500.0])
GOAL = np.array([4000.0, 4000.0, 500.0])
SPHERE = ObstacleState("sphere", "sphere", (2000.0, 1850.0, 600.0), ZERO, radius_m=600.0)
BUFFER_M = 100.0


def sink_flow(p: np.ndarray, v0_mps: float = 50.0) -> np.ndarray:
    """Table 1's sink fluid toward GOAL, slowed inside 100 m so that RK4 settles."""
    d = p - GOAL
    return -v0_mps * d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 100.0)


def _out_of_plane_m(paths: np.ndarray) -> np.ndarray:
    """Max distance (per streamline) from the plane through START, GOAL and the centre."""
    normal = np.cross(GOAL - START, SPHERE.reference_m - START)
    normal /= np.linalg.norm(normal)
    return np.abs(((paths - START) * normal).sum(axis=-1)).max(axis=0)


def _fly(rho, sigma, theta, method):
    fld = build_field([SPHERE], 1.12, BUFFER_M)
    b = len(rho)
    p0 = np.broadcast_to(START, (b, 3))
    as_w = lambda x: np.asarray(x, dtype=float)[:, None]  # noqa: E731  (B, W = 1)
    paths = streamline(p0, sink_flow, fld, as_w(rho), as_w(sigma), as_w(theta), method,
                       dt_s=1.0, steps=400)
    clearance = np.linalg.norm(paths - SPHERE.reference_m, axis=-1) - SPHERE.radius_m
    return paths, clearance


def test_ifds_streamlines_lie_in_one_plane_and_iifds_ones_do_not():
    rho = [0.2, 0.5, 1.0, 2.0, 5.0, 0.5, 1.0, 5.0]
    sigma = [1.0, 1.0, 1.0, 1.0, 1.0, 0.2, 3.0, 5.0]
    paths, clearance = _fly(rho, sigma, [0.0] * 8, "ifds")
    assert _out_of_plane_m(paths).max() < 1e-6
    assert clearance.min() >= BUFFER_M  # around the sphere, not through it
    assert np.all(np.linalg.norm(paths[-1] - GOAL, axis=-1) < 50.0)  # and on to the goal
    theta = [-np.pi / 2, -np.pi / 4, 0.0, np.pi / 4, np.pi / 2, 3 * np.pi / 4]
    ipaths, iclear = _fly([1.0] * 6, [1.0] * 6, theta, "iifds")
    off = _out_of_plane_m(ipaths)
    assert np.all(off > 200.0), off  # ≫ 0: the streamlines leave the IFDS plane
    assert iclear.min() >= BUFFER_M
    assert np.all(np.linalg.norm(ipaths[-1] - GOAL, axis=-1) < 50.0)
    # and different θ give different routes (the 3-D fan of Fig. 13b)
    spread = np.linalg.norm(ipaths[:, :, None] - ipaths[:, None, :], axis=-1).max(axis=0)
    assert np.all(spread[~np.eye(6, dtype=bool)] > 100.0)


def test_streamline_validates_its_step():
    with pytest.raises(ValueError, match="dt_s"):
        streamline(START, sink_flow, ObstacleField.empty(), dt_s=0.0, steps=3)
    path = streamline(START, sink_flow, ObstacleField.empty(), dt_s=1.0, steps=3)
    assert path.shape == (4, 3)
    assert np.allclose(np.linalg.norm(np.diff(path, axis=0), axis=-1), 50.0)


@pytest.mark.parametrize(
    "state",
    [
        ObstacleState("cyl", "cylinder", (2000, 1900, 0), ZERO, radius_m=500, height_m=3000),
        ObstacleState("cone", "cone", (2000, 2100, 0), ZERO, radius_m=600, height_m=2500),
        ObstacleState("box", "box", (2000, 1900, 500), ZERO, size_m=(400, 300, 600)),
        ObstacleState("sq", "superquadric", (2000, 1900, 450), ZERO, size_m=(500, 300, 400),
                      exponents=(2.0, 0.8, 3.0)),
    ],
    ids=lambda s: s.id,
)
def test_streamlines_keep_the_buffer_from_the_true_shape(state):
    """What a run is judged by: RK4 (1 s) streamlines of both methods over a sweep of
    parameters never come closer than buffer_m to the true shape (companion.geometry)."""
    from companion.geometry import signed_distance_m

    fld = build_field([state], 1.12, BUFFER_M)
    rho = np.array([0.2, 1.0, 5.0, 1.0, 1.0, 0.5])[:, None]
    sigma = np.array([1.0, 1.0, 1.0, 0.2, 5.0, 2.0])[:, None]
    theta = np.array([0.0, np.pi / 2, -np.pi / 2, np.pi / 4, -3.0, 2.0])[:, None]
    p0 = np.broadcast_to(START, (6, 3))
    for method in ("ifds", "iifds"):
        paths = streamline(p0, sink_flow, fld, rho, sigma, theta, method, dt_s=1.0, steps=300)
        clearance = signed_distance_m(state, state.reference_m, paths.reshape(-1, 3))
        assert clearance.min() >= BUFFER_M, (method, clearance.min())


@pytest.mark.parametrize("method", ["ifds", "iifds"])
def test_a_threat_crossing_the_path_is_avoided_with_the_buffer(method):
    """Section 6.3-like: a 500 m cylinder threat crosses ahead at 15 m/s (toward the UAV
    track) while the UAV flies east at 50 m/s; Euler sub-steps of 0.1 s with the field
    moved to the threat's position each step. The true clearance stays ≥ buffer_m."""
    from companion.geometry import signed_distance_m

    threat = ObstacleState("cyl", "cylinder", (3300, 900, 0), (-5.0, -15.0, 0.0),
                           radius_m=500, height_m=3000)
    fld0 = build_field([threat], 1.12, BUFFER_M)
    goal = np.array([8000.0, 0.0, 1000.0])
    thetas = np.array([0.0, np.pi / 2, -np.pi / 2, 2.5])[:, None]
    pos = np.broadcast_to(np.array([0.0, 0.0, 1000.0]), (5, 3)).copy()  # row 4: no field
    dt = 0.1
    worst = np.full(5, np.inf)
    for k in range(3000):  # 300 s
        t = k * dt
        ref = threat.reference_m + t * threat.velocity_mps
        fld = fld0.moved(fld0.center_m + t * threat.velocity_mps, fld0.velocity_mps)
        d = goal - pos
        u = 50.0 * d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 50.0)
        step = u.copy()
        step[:4] = modulate(pos[:4], u[:4], fld, 1.0, 1.0, thetas, method, moving_decay=10.0)
        pos = pos + dt * step
        worst = np.minimum(worst, signed_distance_m(threat, ref, pos))
    assert worst[4] < 0.0  # unmodulated, the UAV would fly into the threat
    assert worst[:4].min() >= BUFFER_M, worst
    assert np.all(np.linalg.norm(pos - goal, axis=-1) < 100.0)  # and it got there


def _reference_modulate(p, u, fld, rho, sigma, theta, method, decay):
    """Eq. (20) and Table 1 written out with 3×3 matrices, one point at a time (slow);
    with the lean rule for a moving obstacle (iifds module docstring)."""
    gam, grad = (np.asarray(x) for x in gamma_normal(fld, p))
    g = np.maximum(gam - 1.0, 0.0)
    w_n = fld.size
    om = np.array([np.prod([g[i] / (g[i] + g[w]) if g[i] + g[w] > 0 else 1.0
                            for i in range(w_n) if i != w]) for w in range(w_n)])
    om /= om.sum()
    v = sum(om[w] * np.exp(-(max(gam[w], 1.0) - 1.0) / decay) * fld.velocity_mps[w]
            for w in range(w_n))
    m_bar = np.zeros((3, 3))
    for w in range(w_n):
        n = grad[w]
        # vertical below n̂x² + n̂y² < 1e-200 as iifds._DEGENERATE (a normal 1e-273 off
        # the vertical is vertical: its t̂1 would be the rounding error's direction)
        horizontal = n[0] ** 2 + n[1] ** 2 >= 1e-200
        if horizontal:
            t1 = np.array([n[1], -n[0], 0.0])
        else:
            t1 = np.array([u[1], -u[0], 0.0]) if np.hypot(u[0], u[1]) > 0 else np.array([1, 0, 0.])
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        lean = horizontal and t1 @ (u - v) > 0  # none for a vertical normal
        if np.any(fld.velocity_mps[w] != 0) and lean:  # the lean rule
            t1 = -t1        # t̂2 kept: θ's vertical sense is unchanged
        t = np.cos(theta[w]) * t1 + np.sin(theta[w]) * t2
        gm = max(gam[w], 1.0)
        m = np.eye(3) - np.outer(n, n) / gm ** (1.0 / rho[w])
        if method == "iifds":
            m += np.outer(t, n) / gm ** (1.0 / sigma[w])
        if gam[w] < 1.0 and n @ (u - v) > 0:  # the lee-side rule
            m = np.eye(3)
        m_bar += om[w] * m
    return m_bar @ (u - v) + v


@SETTINGS
@given(st.lists(obstacle_states(moving=True), min_size=1, max_size=4), RNG_SEEDS,
       st.sampled_from(["iifds", "ifds"]))
def test_modulate_equals_the_matrix_form_of_eq_20(states, seed, method):
    rng = np.random.default_rng(seed)
    fld = build_field(states, 1.12, 100.0)
    pts = fld.center_m[0] + rng.uniform(-2, 2, (20, 3)) * fld.axes_m[0]
    pts[:2] = fld.center_m[0] + [0.0, 0.0, 1.5 * fld.axes_m[0, 2]]  # straight above
    u = rng.normal(scale=50, size=(20, 3))
    rho, sigma, theta = params(rng, (20, fld.size))
    got = modulate(pts, u, fld, rho, sigma, theta, method, moving_decay=7.0)
    want = np.stack([_reference_modulate(pts[i], u[i], fld, rho[i], sigma[i], theta[i], method,
                                         7.0) for i in range(20)])
    assert np.allclose(got, want, rtol=1e-9, atol=1e-9 * np.abs(u).max())
