"""The planner step in a worker process (companion/runtime/plan_worker.py).

- the worker's steps are the loop's bit for bit: the same planners from the same
  parameters, the live escape guard (vehicle model, commands in flight) included, on
  seeded teams placed beside the obstacles of a generated world;
- a worker that dies hands the planning to the loop with a warning, and the run goes on
  with the same commands; a planner error in the worker is raised in the loop, as it
  would be there.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
from plan_cases import RESP, beside_obstacles  # tests/ is on the path (conftest.py)
from worlds import generated_world

from companion.planner.params import PlannerParams
from companion.runtime.plan_worker import PlanWorker, eager, team_planner


def _params(sc):
    return dataclasses.replace(PlannerParams.from_scenario(sc), guard_response=RESP)


def _cases(sc, rng: np.random.Generator, n: int):
    return beside_obstacles(sc, rng, n)


@pytest.mark.integration
async def test_the_workers_steps_are_the_loops_bit_for_bit() -> None:
    sc = generated_world(156, rolling=False)[0]
    params = _params(sc)
    cases = _cases(sc, np.random.default_rng(7), 12)
    worker = PlanWorker(params)
    try:
        await worker.start()
        local: dict = {}
        guarded = 0
        for args, kwargs in cases:
            n = len(sc.uavs)
            got = await worker.step(n, *args, **kwargs)
            want = eager(team_planner(local, params, n).step(*args, **kwargs))
            assert np.array_equal(got.velocity_mps, want.velocity_mps)
            assert np.array_equal(got.desired_mps, want.desired_mps)
            assert got.info.keys() == want.info.keys()
            for key in want.info:
                assert np.array_equal(np.asarray(got.info[key]), np.asarray(want.info[key])), key
            guarded += int(np.any(want.info.get("escape_guard", False)))
        assert worker.steps == len(cases) and worker.local_steps == 0
        assert guarded > 0, "no case made the guard act: the test would not cover it"
    finally:
        worker.close()


@pytest.mark.integration
async def test_a_dead_worker_hands_the_planning_to_the_loop(caplog) -> None:
    sc = generated_world(156, rolling=False)[0]
    params = _params(sc)
    (args, kwargs), = _cases(sc, np.random.default_rng(3), 1)
    worker = PlanWorker(params)
    try:
        await worker.start()
        first = await worker.step(len(sc.uavs), *args, **kwargs)
        assert worker.alive
        worker._proc.kill()
        worker._proc.join(timeout=10)
        with caplog.at_level(logging.WARNING, logger="companion.runtime.plan_worker"):
            again = await worker.step(len(sc.uavs), *args, **kwargs)
        assert np.array_equal(again.velocity_mps, first.velocity_mps)
        assert worker.local_steps == 1 and not worker.alive
        assert worker.failure is not None   # EOF or a broken pipe, as the kill fell
        assert "planning in the loop" in caplog.text
        await worker.step(len(sc.uavs), *args, **kwargs)    # and it stays there
        assert worker.counters() == {"worker_steps": 1, "loop_steps": 2,
                                     "failure": worker.failure}
    finally:
        worker.close()


def test_the_team_planner_drops_the_gains_of_a_lost_vehicle() -> None:
    sc = generated_world(2, rolling=False)[0]
    base = PlannerParams.from_scenario(sc)
    planners: dict = {}
    small = team_planner(planners, base, base.n_uavs - 1)
    assert small.params.n_uavs == base.n_uavs - 1
    assert small.params.phase_gains == base.phase_gains[: base.n_uavs - 2]
    assert team_planner(planners, base, base.n_uavs - 1) is small    # built once


@pytest.mark.integration
async def test_a_planner_error_in_the_worker_is_raised_in_the_loop() -> None:
    """As in the loop: the tick fails (and the streamers hold), the worker goes on."""
    sc = generated_world(156, rolling=False)[0]
    params = _params(sc)
    (args, kwargs), = _cases(sc, np.random.default_rng(5), 1)
    bad = (args[0], -1.0, args[2])      # a negative planning step
    with pytest.raises(Exception) as in_loop:
        team_planner({}, params, len(sc.uavs)).step(*bad, **kwargs)
    worker = PlanWorker(params)
    try:
        await worker.start()
        with pytest.raises(type(in_loop.value)):
            await worker.step(len(sc.uavs), *bad, **kwargs)
        assert worker.alive and worker.failure is None
        good = await worker.step(len(sc.uavs), *args, **kwargs)
        assert good.velocity_mps.shape == (len(sc.uavs), 3)
    finally:
        worker.close()
