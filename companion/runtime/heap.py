"""Keep the garbage collector's full collections out of the flight loop.

Owns `frozen_heap()`: a context manager for the flying phase of a live run. By then the
long-lived objects (links, codecs, the planner and its caches, the scenario, the bus) all
exist; CPython's full (generation 2) collection would walk every one of them again and
again, stopping the event loop for tens of milliseconds (measured with `gc.callbacks` in a
10-vehicle `bench_runtime` run: gen-2 pauses of 35 and 52 ms, the run's worst
telemetry→setpoint latencies). `gc.freeze()` moves them to the permanent generation, so a
collection only walks what the flight itself allocates; cycles are still collected.
`gc.unfreeze()` on exit hands them back, so a process that runs several missions (tests)
does not keep them for ever.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def frozen_heap() -> Iterator[int]:
    """Collect once, freeze what survives; yield how many objects were frozen."""
    gc.collect()
    gc.freeze()
    try:
        yield gc.get_freeze_count()
    finally:
        gc.unfreeze()
