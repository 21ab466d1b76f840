"""The CPU wake-up latency request: what it writes, how long it holds, bad values."""

from __future__ import annotations

import logging
import os
import struct

import pytest

from companion.runtime.latency import cpu_latency_request


def _open_fds() -> set[str]:
    return {os.readlink(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")
            if os.path.exists(f"/proc/self/fd/{fd}")}


def test_writes_the_request_as_a_native_int_and_holds_it_open(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    with cpu_latency_request(0, device=str(dev)) as held:
        assert held is True
        assert str(dev) in _open_fds()  # the request lasts while the file is open
        assert struct.unpack("=i", dev.read_bytes()) == (0,)
    assert str(dev) not in _open_fds()  # closed on exit: the request ends
    with cpu_latency_request(75, device=str(dev)):
        pass
    assert struct.unpack("=i", dev.read_bytes()[:4]) == (75,)


def test_closes_the_file_when_the_body_raises(tmp_path):
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    with pytest.raises(RuntimeError), cpu_latency_request(0, device=str(dev)):
        raise RuntimeError("flight loop failed")
    assert str(dev) not in _open_fds()


def test_none_asks_for_nothing(tmp_path):
    dev = tmp_path / "never"
    with cpu_latency_request(None, device=str(dev)) as held:
        assert held is False
    assert not dev.exists()


def test_an_unopenable_device_warns_and_the_run_goes_on(tmp_path, caplog):
    caplog.set_level(logging.WARNING, "companion.runtime.latency")
    with cpu_latency_request(0, device=str(tmp_path / "missing" / "dev")) as held:
        assert held is False
    assert "not held" in caplog.text and "cannot open" in caplog.text


@pytest.mark.parametrize("bad", [-1, 2_000_000_001, 1.5, True, "0"])
def test_bad_values_are_refused(bad, tmp_path):
    with pytest.raises(ValueError, match="cpu latency request"), \
            cpu_latency_request(bad, device=str(tmp_path / "d")):
        pass
