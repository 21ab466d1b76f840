"""The live planner step in a worker process, so the event loop serves I/O meanwhile.

Owns `team_planner` (the planner for a team of n: a lost vehicle leaves the team, so
fewer phase gains) and `PlanWorker`, a spawned worker process holding those planners.
A planner step is CPU-bound and holds the process while it runs: in the loop, telemetry
waits in the sockets and the streamers' timers wait too. Measured with py-spy, five UAVs
at 10× beside a threat in generated world 156 (`companion demo`, 2 cores): the step (the
escape guard's lagged scores most of it) took 44 % of the loop's process, the telemetry,
setpoints and bus 35 %; that process was 100 % busy, the emulators 15 %, and the
second core idle. In a worker, the step runs on the other core, and the loop keeps
reading and sending while it waits for the result.

The worker holds the same `Planner` objects the loop would, built from the same
parameters, so its steps are the loop's bit for bit (tests/runtime/test_plan_worker.py).
If the worker dies or a step takes longer than `STEP_TIMEOUT_S` (wall), the run goes on
planning in the loop, with a warning: the vehicles must not wait for a broken process.
`[companion] plan_in_worker = true` (run config) or `--plan-in-worker on` asks for it;
off by default: live on this 2-vCPU machine the worker's steps came slower than the
loop's (world 111, 3 UAVs: planning p50 6.3–9.0 against 4.4–5.3 ms, fewer plans,
static buffers lost), though the loop stays on time (docs/runtime.md, "The planner in
a worker, off by default").
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import multiprocessing
import os
from typing import Any

from companion.planner import kernels_distance
from companion.planner.params import PlannerParams
from companion.planner.planner import Planner, PlanStep

log = logging.getLogger(__name__)

#: a step slower than this (wall seconds) counts as a hung worker
STEP_TIMEOUT_S = 5.0


def team_planner(planners: dict[int, Planner], base: PlannerParams, n: int) -> Planner:
    """The planner for a team of n (built once into `planners`): the base parameters
    with n UAVs and the first n − 1 phase gains."""
    if n not in planners:
        p = base
        if n != p.n_uavs:
            p = dataclasses.replace(p, n_uavs=n, phase_gains=p.phase_gains[: n - 1])
        planners[n] = Planner(p)
    return planners[n]


# ---- in the worker process -------------------------------------------------------------
def _serve(conn: Any, base: PlannerParams) -> None:
    """The worker: build the planner (kernels compiled or loaded), say so, then answer
    each (n, args, kwargs) with ("ok", step) or ("err", exception) until None or EOF."""
    planners: dict[int, Planner] = {}
    team_planner(planners, base, base.n_uavs)
    if base.escape_guard:                        # the guard's kernel too
        kernels_distance.kernel("min_distance")
    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        n, args, kwargs = msg
        try:
            out: tuple[str, Any] = ("ok", eager(team_planner(planners, base, n).step(
                *args, **kwargs)))
        except Exception as err:  # noqa: BLE001 - the loop re-raises it as its own
            out = ("err", err)
        try:
            conn.send(out)
        except Exception as err:  # noqa: BLE001 - e.g. an exception that does not pickle
            conn.send(("err", RuntimeError(f"planner worker: {out[0]} not sent: {err!r}")))


def eager(step: PlanStep) -> PlanStep:
    """The step with the info entries computed so far only (the guard's flags, …): the
    lazy obstacle entries (`snapshot.LazyInfo`) hold a closure over the planner's
    arrays, which neither pickles nor is read live."""
    return PlanStep(step.velocity_mps, step.desired_mps, dict(dict.items(step.info)))


class PlanWorker:
    """`await step(n, *args, **kwargs)` → `Planner.step` of the team-of-n planner, in the
    worker while it works, else in this process. One step in flight at a time (the
    planner loop awaits each); a pipe to a spawned process, read by the event loop (a
    round trip of ≈ 0.05 ms here, against 1.6 ms through a ProcessPoolExecutor)."""

    def __init__(self, base: PlannerParams, local: dict[int, Planner] | None = None) -> None:
        """local: this process's planners by team size (`team_planner`), for after a
        failure (the runtime's own, already built)."""
        self.base = base
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc: Any = ctx.Process(target=_serve, args=(child, base), daemon=True,
                                      name="planner worker")
        self._proc.start()
        child.close()
        self.alive = True
        self.local: dict[int, Planner] = {} if local is None else local
        self.steps = 0          # computed in the worker
        self.local_steps = 0    # in this process, after the worker failed
        self.failure: str | None = None

    async def start(self, timeout_s: float = 120.0) -> None:
        """Wait until the worker has built its planner (kernels loaded), before anything
        flies; a worker that cannot start is a failure like any other."""
        try:
            kind, _ = await self._recv(timeout_s)
            if kind != "ready":
                raise RuntimeError(f"unexpected first message {kind!r}")
        except (EOFError, OSError, TimeoutError, RuntimeError) as err:
            self._fail(_why(err))

    async def step(self, n: int, *args: Any, **kwargs: Any) -> PlanStep:
        if self.alive:
            try:
                self._conn.send((n, args, kwargs))
                kind, out = await self._recv(STEP_TIMEOUT_S)
            except (EOFError, OSError, TimeoutError) as err:
                self._fail(_why(err))
            else:
                if kind == "err":
                    raise out               # the planner's own error, as in the loop
                self.steps += 1
                return out
        self.local_steps += 1
        return team_planner(self.local, self.base, n).step(*args, **kwargs)

    async def _recv(self, timeout_s: float) -> Any:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        fd = self._conn.fileno()

        def readable() -> None:
            if not fut.done():
                try:
                    fut.set_result(self._conn.recv())
                except BaseException as err:  # noqa: BLE001 - EOF: the worker died
                    fut.set_exception(err)

        loop.add_reader(fd, readable)
        try:
            async with asyncio.timeout(timeout_s):
                return await fut
        finally:
            loop.remove_reader(fd)

    def _fail(self, why: str) -> None:
        self.failure = why
        log.warning("the planner worker failed (%s): planning in the loop from now on", why)
        self.close()

    def counters(self) -> dict[str, Any]:
        return {"worker_steps": self.steps, "loop_steps": self.local_steps,
                "failure": self.failure}

    def close(self) -> None:
        """End the worker (asked to, then killed if it does not within a second)."""
        if not self.alive:
            return
        self.alive = False
        with contextlib.suppress(Exception):
            if self.failure is None:
                self._conn.send(None)
                self._proc.join(timeout=1.0)
        with contextlib.suppress(Exception):
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(timeout=5.0)
        with contextlib.suppress(Exception):
            self._conn.close()


def _why(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}" if str(err) else type(err).__name__
