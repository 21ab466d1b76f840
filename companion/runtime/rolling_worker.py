"""The rolling optimisation of a live run, in a worker process.

Owns the one-worker process pool that runs `planner.rolling.make_settings_fn` for a
live run: the search (section 5.2) is CPU-bound Python + numpy, and in a thread it held
the GIL in slices long enough to starve the setpoint loop (measured: stale plans and
holds at 10×). One search per ΔT, one in flight; the planner tick uses the newest
settings whose obstacle set still matches the snapshot (docs/runtime.md).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import math
import multiprocessing
from typing import Any

log = logging.getLogger(__name__)

_SETTINGS_FN: Any = None  # in the worker process


def _init(sc: Any) -> None:
    global _SETTINGS_FN
    from companion.planner.rolling import make_settings_fn
    _SETTINGS_FN = make_settings_fn(sc)


def _ready() -> bool:
    return _SETTINGS_FN is not None


def _search(snap: Any) -> Any:
    return _SETTINGS_FN(snap)


class RollingWorker:
    """`settings(snapshot)` → the newest AvoidanceSettings (or None), never blocking."""

    def __init__(self, sc: Any) -> None:
        self.dt_s = float(sc.dt_s)
        self.pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=1, mp_context=multiprocessing.get_context("spawn"),
            initializer=_init, initargs=(sc,))
        self.job: concurrent.futures.Future | None = None
        self.step = -1
        self.latest: Any = None
        self.searches = 0
        self.failures = 0

    @classmethod
    def create(cls, sc: Any) -> RollingWorker | None:
        """A worker when the scenario asks for rolling optimisation over obstacles."""
        if sc.rolling.enabled and sc.rolling.horizon > 1 and sc.obstacles:
            return cls(sc)
        return None

    async def start(self, timeout_s: float = 60.0) -> None:
        """Spawn the worker and build its settings function before anything flies."""
        async with asyncio.timeout(timeout_s):
            await asyncio.wrap_future(self.pool.submit(_ready))

    def settings(self, snap: Any) -> Any:
        k = math.floor(snap.t_s / self.dt_s + 1e-9)
        job = self.job
        if job is not None and job.done():
            self.job = None
            if job.exception() is None:
                self.latest = job.result()
                self.searches += 1
            else:
                self.failures += 1
                log.warning("rolling optimisation failed: %s", job.exception())
        if k != self.step and self.job is None:
            self.step = k
            self.job = self.pool.submit(_search, snap)
        s = self.latest
        if s is None or s.rho.shape != (snap.n_uavs, len(snap.obstacles)):
            return None  # the world changed since the search: the scenario's parameters
        return s

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
