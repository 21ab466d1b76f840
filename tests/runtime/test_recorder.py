"""The live-run recorder and world: sample times from the vehicle's clock, target view."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from companion.runtime.failsafe import FailsafeParams
from companion.runtime.recorder import Recorder
from companion.runtime.world import World
from companion.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def _sc(name: str = "paper-6.3.toml"):
    return load_scenario(ROOT / "configs" / "scenarios" / name)


def test_sample_times_follow_the_vehicle_clock_not_the_arrival_jitter() -> None:
    sc = _sc()
    rec = Recorder(sc, ["uav1", "uav2", "uav3"])
    rng = np.random.default_rng(3)
    boot0 = 123.4  # the vehicle booted before the mission started
    stamps = boot0 + 0.1 * np.arange(50)
    delays = 0.002 + rng.exponential(0.03, size=50)  # network + event-loop jitter
    delays[7] = 0.0015  # the least-delayed sample fixes the offset
    for k, (b, d) in enumerate(zip(stamps, delays, strict=True)):
        rec.uav("uav1", float(b), (50.0 * k * 0.1, 0.0, 1000.0), (50.0, 0.0, 0.0),
                arrival_t_s=float(b - boot0 + d))
    track = rec.to_run().uavs["uav1"]
    dt = np.diff(track.t_s)
    np.testing.assert_allclose(dt, 0.1, atol=1e-9)  # jitter gone
    np.testing.assert_allclose(track.t_s[0], 0.0015, atol=1e-9)  # offset: smallest delay


def test_repeated_or_older_samples_are_ignored() -> None:
    rec = Recorder(_sc(), ["uav1"])
    rec.uav("uav1", 1.0, (0, 0, 0), (1, 0, 0))
    rec.uav("uav1", 1.0, (5, 0, 0), (1, 0, 0))
    rec.uav("uav1", 0.5, (5, 0, 0), (1, 0, 0))
    assert rec.samples("uav1") == 1


def test_world_obstacles_match_the_scenario_motion() -> None:
    sc = _sc()
    world = World(sc, FailsafeParams(d_safe_m=100.0), np.random.default_rng(1))
    for t in (0.0, 0.1, 1.0, 37.5):
        states = {o.id: o for o in world.obstacles(t)}
        for spec in sc.obstacles:
            np.testing.assert_allclose(states[spec.id].reference_m, spec.motion.position_m(t))


def test_known_target_is_tracked_unseen_target_is_predicted_then_loitered() -> None:
    sc = _sc()  # 6.3: target known to the team
    fs = FailsafeParams(d_safe_m=100.0, target_timeout_s=2.0, target_predict_s=10.0)
    world = World(sc, fs, np.random.default_rng(1))
    view = world.target(5.0, np.array([[0.0, 0.0, 1000.0]]))
    assert view.mode == "track"
    np.testing.assert_allclose(view.position_m, sc.target.motion.position_m(5.0), atol=1e-9)

    sc4 = _sc("paper-6.1.toml")
    import dataclasses
    sc4 = dataclasses.replace(sc4, target=dataclasses.replace(sc4.target, known=False),
                              estimation=dataclasses.replace(sc4.estimation, enabled=False))
    world = World(sc4, fs, np.random.default_rng(1))
    near = np.array([[1000.0, 0.0, 500.0]])
    far = np.array([[1e5, 1e5, 500.0]])
    assert world.target(0.0, near).mode == "track"
    assert world.target(4.0, far).mode == "predict"
    late = world.target(30.0, far)
    assert late.mode == "loiter"
    np.testing.assert_allclose(late.velocity_mps, 0.0)
