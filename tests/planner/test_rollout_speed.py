"""The rollout's shared-geometry path (rolling_rollout._RealGeometry, _Team, _virtual_stage:
the real obstacles' terms once per sub-step for every UAV) gives exactly the numbers of
the reference path, which modulates each UAV through `iifds.modulate` on a built field."""

from __future__ import annotations

import numpy as np
import pytest

import companion.planner.rolling_rollout as rr
from companion.estimation.prediction import constant_velocity_prediction
from companion.planner.obstacles import ObstacleState, build_field
from companion.planner.params import PlannerParams
from companion.planner.planner import TeamSnapshot


def world(t_s: float = 0.0) -> tuple[ObstacleState, ...]:
    threat = np.array([1200.0, 600.0, 0.0]) + np.array([15.0, -15.0, 0.0]) * t_s
    return (
        ObstacleState("threat", "cylinder", threat, np.array([15.0, -15.0, 0.0]),
                      radius_m=500.0, height_m=3000.0),
        ObstacleState("sphere", "sphere", np.array([700.0, -250.0, 1000.0]), np.zeros(3),
                      radius_m=300.0),
        ObstacleState("cone", "cone", np.array([300.0, 1500.0, 0.0]), np.zeros(3),
                      radius_m=400.0, height_m=1500.0),
    )


def both(params: PlannerParams, virtual: bool, scale: bool, seed: int):
    """(reference rollout, shared-geometry rollout) on the same random candidates: three
    UAVs 150–250 m apart flying at the threat, with their sub-steps' minimum Γ of the real
    models and minimum pair distance."""
    pos = np.array([[400.0, 500.0, 1000.0], [400.0, 650.0, 950.0], [250.0, 420.0, 900.0]])
    vel = np.array([[60.0, 0.0, 0.0], [55.0, -20.0, 0.0], [60.0, 10.0, 0.0]])
    snap = TeamSnapshot(0.0, pos, vel, np.array([3000.0, 0.0, 0.0]),
                        np.array([0.0, 20.0, 0.0]), world())
    pred = constant_velocity_prediction(snap, 4, 1.0)
    field = build_field(snap.obstacles, params.expansion, params.buffer_m)
    rng = np.random.default_rng(seed)
    b = 12
    rho, sigma = rng.uniform(0.2, 4.0, (2, b, 3, 3))
    theta = rng.uniform(-3.0, 3.0, (b, 3, 3))
    virt = None
    if virtual:
        virt = np.stack([rng.uniform(0.2, 4.0, (b, 3, 2)), rng.uniform(0.2, 4.0, (b, 3, 2)),
                         rng.uniform(-3.0, 3.0, (b, 3, 2))])
    ss = rng.uniform(0.8, 1.2, (b, 3)) if scale else None
    out = []
    for shared in (False, True):
        rr._SHARED_GEOMETRY = shared
        try:
            out.append(rr.rollout(params, pos, vel, pred, field, rho, sigma, theta, 1.0, 3,
                                  speed_scale=ss, virtual=virt))
        finally:
            rr._SHARED_GEOMETRY = True
    path = out[0].positions_m
    pair = np.linalg.norm(path[:, :, None] - path[:, None, :], axis=-1)
    pair[:, np.arange(3), np.arange(3)] = np.inf
    return out[0], out[1], float(out[0].gamma_real.min()), float(pair.min())


@pytest.mark.parametrize("method", ["iifds", "ifds"])
@pytest.mark.parametrize("virtual,scale,seed", [(False, False, 0), (True, True, 1),
                                                (False, True, 2)])
def test_shared_geometry_rollout_is_the_reference_bit_for_bit(method, virtual, scale, seed):
    params = PlannerParams(buffer_m=60.0, method=method)
    ref, fast, g_min, d_min = both(params, virtual, scale, seed)
    # the case exercises what the shared path replaces: near an obstacle (flyable acts
    # below Γ = 2) and UAVs within the virtual range of each other
    assert g_min < 2.0
    assert d_min < params.virtual_range_factor * params.d_safe_m
    for name in ("positions_m", "speeds_cmd_mps", "gamma_real", "probe_m", "gamma_probe"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
    if scale:
        np.testing.assert_array_equal(fast.speeds_law_mps, ref.speeds_law_mps)


@pytest.mark.parametrize("method", ["iifds", "ifds"])
def test_inlined_probe_is_the_reference_bit_for_bit(method):
    """The cost-to-go probe's inlined modulation equals `iifds.modulate` on a moved field,
    with the moving threat leaning the flow (lean rule) and a cone's half-space model."""
    import companion.planner.rolling_probe as rp

    params = PlannerParams(buffer_m=60.0, method=method, guidance="goal")
    pos = np.array([[[400.0, 500.0, 1000.0]], [[300.0, 700.0, 900.0]]])       # (B, U, 3)
    vel = np.array([[[60.0, 0.0, 0.0]], [[55.0, 20.0, 0.0]]])
    snap = TeamSnapshot(0.0, pos[0], vel[0], np.array([3000.0, 0.0, 1000.0]),
                        np.zeros(3), world())
    pred = constant_velocity_prediction(snap, 3, 1.0)
    field = build_field(snap.obstacles, params.expansion, params.buffer_m)
    rng = np.random.default_rng(5)
    rho, sigma = rng.uniform(0.2, 4.0, (2, 2, 1, 3))
    theta = rng.uniform(-3.0, 3.0, (2, 1, 3))
    out = []
    for inline in (False, True):
        rp._INLINE_MODULATE = inline
        try:
            out.append(rp.probe(params, pos, vel, pred, field, rho, sigma, theta, 12, 2.0))
        finally:
            rp._INLINE_MODULATE = True
    assert out[0][1].min() < 2.0          # the probe passes near an obstacle
    for ref, fast in zip(out[0], out[1], strict=True):
        np.testing.assert_array_equal(fast, ref)
