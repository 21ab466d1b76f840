"""Hold a CPU wake-up latency request while flying (Linux PM QoS, `/dev/cpu_dma_latency`).

Owns `cpu_latency_request(max_us)`: a context manager that, while open, asks the kernel
to keep every CPU out of idle states whose exit latency exceeds `max_us` microseconds
(`0`: poll, never sleep). The request lasts as long as the file stays open — the
kernel's documented interface (Documentation/power/pm_qos_interface.rst), the one
`cyclictest` and real-time audio use. A bus message or a telemetry packet then wakes the
process that waits for it without first bringing a CPU out of a deep idle state:
measured with `benchmarks/bench_bus.py --cpu-latency-us 0` on the 2-core build VM
(cpuidle `haltpoll`), docs/bus.md "Third round". The price is power: idle CPUs spin.

Off unless asked for (`[companion] cpu_latency_us` in a run config). Opening the device
needs root or a udev rule; when it cannot be opened the run goes on without the request
and says so once (a warning), since a slower wake-up is not a reason to stay grounded.
"""

from __future__ import annotations

import contextlib
import logging
import os
import struct
from collections.abc import Iterator

log = logging.getLogger("companion.runtime.latency")

DEVICE = "/dev/cpu_dma_latency"
MAX_US = 2_000_000_000  # the kernel's PM_QOS_DEFAULT_VALUE ceiling (s32)


@contextlib.contextmanager
def cpu_latency_request(max_us: int | None, device: str = DEVICE) -> Iterator[bool]:
    """Hold a PM QoS request of `max_us` µs while open; yield whether it is held.

    `None` asks for nothing (yields False). A value outside 0..2e9 is a ValueError."""
    if max_us is None:
        yield False
        return
    if isinstance(max_us, bool) or not isinstance(max_us, int) or not 0 <= max_us <= MAX_US:
        raise ValueError(f"cpu latency request must be an integer 0..{MAX_US} µs, "
                         f"got {max_us!r}")
    try:
        fd = os.open(device, os.O_WRONLY)
    except OSError as err:
        log.warning("cpu latency request of %d µs not held: cannot open %s (%s)",
                    max_us, device, err.strerror)
        yield False
        return
    try:
        os.write(fd, struct.pack("=i", max_us))
    except OSError as err:
        os.close(fd)
        log.warning("cpu latency request of %d µs not held: %s refused it (%s)",
                    max_us, device, err.strerror)
        yield False
        return
    log.info("cpu latency request of %d µs held (%s)", max_us, device)
    try:
        yield True
    finally:
        os.close(fd)  # closing the file is what ends the request
