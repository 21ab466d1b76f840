"""Fixtures of the bus tests: a mosquitto broker on a free loopback port (real broker).

`mosquitto_broker` yields a `Broker` with `.port`, `.stop()` and `.restart()` (same port).
The launcher itself is tests/brokers.py (`start_mosquitto(tmp_path) -> (port, stop)`),
so other test folders can use it without this conftest.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from brokers import mosquitto_available, start_mosquitto  # noqa: E402


class Broker:
    """A running mosquitto; `restart()` brings it back on the same port."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.port, self._stop = start_mosquitto(tmp_path)

    def stop(self) -> None:
        self._stop()

    def restart(self) -> None:
        self._stop()
        self.port, self._stop = start_mosquitto(self.tmp_path, port=self.port)


@pytest.fixture
def mosquitto_broker(tmp_path: Path) -> Iterator[Broker]:
    if not mosquitto_available():
        pytest.skip("mosquitto is not installed (/usr/sbin/mosquitto)")
    broker = Broker(tmp_path)
    try:
        yield broker
    finally:
        broker.stop()


class FakeClock:
    """Mission time the test sets by hand."""

    def __init__(self, now_s: float = 100.0) -> None:
        self.now_s = now_s

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture
def clock() -> Callable[[], float]:
    return FakeClock()
