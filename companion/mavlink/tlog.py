"""The `flight.tlog` recorder: the standard telemetry-log format, both directions.

Each record is an 8-byte big-endian timestamp (microseconds since the Unix epoch)
followed by one raw MAVLink frame, exactly what MAVProxy/QGroundControl write and what
pymavlink's `mavutil.mavlink_connection("flight.tlog")` reads back.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

_TS = struct.Struct(">Q")


class TlogWriter:
    """Append frames with their wall-clock time; flushes on close (and every N frames)."""

    def __init__(self, path: str | Path, *, wall_clock: Callable[[], float] = time.time,
                 flush_every: int = 50) -> None:
        self.path = Path(path)
        self._f: BinaryIO | None = open(self.path, "ab")  # noqa: SIM115 (closed in close())
        self._wall = wall_clock
        self._flush_every = max(1, flush_every)
        self.frames = 0

    def write(self, frame: bytes) -> None:
        if self._f is None:
            return
        self._f.write(_TS.pack(int(self._wall() * 1e6)) + bytes(frame))
        self.frames += 1
        if self.frames % self._flush_every == 0:
            self._f.flush()

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
