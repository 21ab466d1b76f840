"""Serial (issue 5): a live `companion run` over a pseudo-terminal pair, not UDP.

Two ptys whose masters a relay thread copies to each other make a null-modem cable
between two serial device paths: `sim-vehicle --serial` (its own process) on one,
the companion's `serial://<device>:57600` link on the other. One PX4 fixed-wing, a short
mission: bring-up succeeds, setpoints flow (metrics.json counters, flight.tlog frames,
the emulator's own log), and the vehicle reports OFFBOARD over the serial line.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import numpy as np
import pytest
from livetools import ROOT, companion, stop, tail, wait

pytestmark = pytest.mark.integration

SPEED = 2.0  # a 57600-baud radio carries the default telemetry at 2x, not much more
DURATION_S = 12.0
BAUD = 57600
PX4_OFFBOARD = 6 << 16  # custom_mode main 6
COMPANION_SYSID = 245
RELAY_MAX_S = 120.0


class PtyCable:
    """Two pseudo-terminals, masters relayed both ways by a thread (bounded: stops on
    `close()` or after `max_s`). Bytes for an end nobody reads are dropped, as on a line
    with no listener; `copied` counts the bytes moved each way (a->b, b->a) and `log`
    holds (monotonic s, bytes) of each copy for rates."""

    def __init__(self, max_s: float = RELAY_MAX_S) -> None:
        self._fds: list[int] = []
        ends = []
        for _ in range(2):
            master, slave = os.openpty()
            self._fds += [master, slave]
            tty.setraw(slave)  # no echo / line editing before the users configure it
            os.set_blocking(master, False)
            ends.append((master, os.ttyname(slave)))
        (self._ma, self.path_a), (self._mb, self.path_b) = ends
        self.copied = {"a->b": 0, "b->a": 0}
        self.log: dict[str, list[tuple[float, int]]] = {"a->b": [], "b->a": []}
        self.dropped = 0
        self._stop = threading.Event()
        self._max_s = max_s
        self._thread = threading.Thread(target=self._run, name="pty cable", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        route = {self._ma: (self._mb, "a->b"), self._mb: (self._ma, "b->a")}
        deadline = time.monotonic() + self._max_s
        while not self._stop.is_set() and time.monotonic() < deadline:
            ready, _, _ = select.select(list(route), [], [], 0.05)
            for src in ready:
                try:
                    data = os.read(src, 65536)
                except (BlockingIOError, OSError):
                    continue
                dst, way = route[src]
                try:
                    n = os.write(dst, data)
                except (BlockingIOError, OSError):
                    n = 0
                self.copied[way] += n
                self.log[way].append((time.monotonic(), n))
                self.dropped += len(data) - n

    def peak_bytes_per_s(self, way: str, window_s: float = 3.0) -> float:
        """The most bytes moved `way` in any `window_s` of wall time, per second."""
        if not self.log[way]:
            return 0.0
        t, n = np.array(self.log[way]).T
        total = np.concatenate(([0.0], np.cumsum(n)))
        end = np.searchsorted(t, t + window_s, side="right")
        return float((total[end] - total[np.arange(len(t))]).max() / window_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> PtyCable:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _scenario(path: Path) -> Path:
    path.write_text(f"""
[scenario]
name = "serial-one"
duration_s = {DURATION_S}
dt_s = 1.0

[tracking]
phase_gains = []

[rolling]
enabled = false

[[uav]]
id = "uav1"
start = [0, 0, 1000]
heading_deg = 0

[target]
known = true
position = [2500, 1500, 0]
""")
    return path


def _config(path: Path, scenario: Path, device: str) -> Path:
    path.write_text(f"""
[mission]
scenario = "{scenario}"
speed_factor = {SPEED}

[companion]
cpu_latency_us = 0  # the PM QoS request in a live run: held (root) or warned about

[[vehicle]]
id = "uav1"
url = "serial://{device}:{BAUD}"
sysid = 1
autopilot = "px4"
airframe = "fixed-wing"
""")
    return path


def _sim_vehicle(scenario: Path, device: str, log_jsonl: Path, out: Path) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "sim_vehicle.cli", "--count", "1", "--autopilot", "px4",
           "--airframe", "fixed-wing", "--scenario", str(scenario), "--speed-factor",
           str(SPEED), "--serial", f"{device}:{BAUD}", "--base-port", "0", "--api-port", "0",
           "--gcs-port", "0", "--bind-host", "127.0.0.1", "--log-jsonl", str(log_jsonl),
           "--no-status", "--duration", "600"]  # stops by itself if the test dies
    with open(out, "wb") as f:
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, cwd=ROOT)


def _tlog_frames(path: Path) -> dict:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path))
    found = {"setpoints": 0, "bad_setpoints": 0, "offboard_heartbeats": 0, "positions": 0}
    for _ in range(1_000_000):  # bounded read of the whole file
        msg = conn.recv_match(blocking=False)
        if msg is None:
            break
        name, src = msg.get_type(), msg.get_srcSystem()
        if name == "SET_POSITION_TARGET_LOCAL_NED" and src == COMPANION_SYSID:
            ok = msg.target_system == 1 and msg.coordinate_frame == 1 and \
                msg.type_mask == 0x0DC7
            found["setpoints" if ok else "bad_setpoints"] += 1
        elif name == "HEARTBEAT" and src == 1 and msg.custom_mode == PX4_OFFBOARD:
            found["offboard_heartbeats"] += 1
        elif name == "GLOBAL_POSITION_INT" and src == 1:
            found["positions"] += 1
    return found


def test_a_run_over_a_serial_pseudo_terminal_pair(tmp_path: Path) -> None:
    scenario = _scenario(tmp_path / "serial.toml")
    out = tmp_path / "run"
    with PtyCable() as cable:
        cfg = _config(tmp_path / "field.toml", scenario, cable.path_a)
        emu = _sim_vehicle(scenario, cable.path_b, tmp_path / "sim.jsonl",
                           tmp_path / "sim-vehicle.out")
        t0 = time.monotonic()
        try:
            proc = companion("run", str(cfg), "--out", str(out), "--quiet", "--no-plots", "-v",
                             log=tmp_path / "companion.log")
            try:
                rc = wait(proc, DURATION_S / SPEED + 40.0)
            finally:
                stop(proc)
            wall_s = time.monotonic() - t0
        finally:
            stop(emu)
        copied, dropped = dict(cable.copied), cable.dropped
        peak = {way: cable.peak_bytes_per_s(way) for way in copied}
    log = tail(tmp_path / "companion.log")
    assert rc == 0, log + "\n" + tail(tmp_path / "sim-vehicle.out")
    assert "uav1: up by" in (tmp_path / "companion.log").read_text(), log
    assert "cpu latency request of 0 µs" in (tmp_path / "companion.log").read_text(), log
    assert (tmp_path / "companion.log").read_text().count("mode OFFBOARD") >= 1, log

    live = json.loads((out / "metrics.json").read_text())["live"]["uav1"]
    frames = _tlog_frames(out / "flight.tlog")
    records = [json.loads(line) for line in (tmp_path / "sim.jsonl").read_text().splitlines()]
    flown_s = DURATION_S  # the companion flies from bring-up's end for DURATION_S
    print(f"serial run: {wall_s:.1f} s wall, relayed {copied} bytes (dropped {dropped}), "
          f"peak {', '.join(f'{w} {b:.0f} B/s' for w, b in peak.items())}, "
          f"{live['setpoints_sent']} setpoints streamed, tlog {frames}")
    # setpoints flowed at >= 10 Hz of mission time, all of them on the wire and in the log
    assert live["setpoints_sent"] >= 0.8 * 10.0 * flown_s, live
    assert frames["setpoints"] >= live["setpoints_sent"], (frames, live)
    assert frames["bad_setpoints"] == 0, frames
    accepted = [r for r in records if r["kind"] == "setpoint" and r["rejected"] is None]
    assert len(accepted) >= live["setpoints_sent"], (len(accepted), live)
    # telemetry came back over the same line, intact
    assert live["samples"] >= 0.8 * 10.0 * flown_s and live["bad_frames"] == 0, live
    assert frames["positions"] >= live["samples"]
    # the vehicle went OFFBOARD: the emulator accepted the mode switch and said so on the line
    modes = [r for r in records if r["kind"] == "command" and r["command"] == 176]
    assert any(r["result"] == 0 and r["params"][1] == 6 for r in modes), modes
    assert frames["offboard_heartbeats"] >= 0.5 * flown_s, frames  # HEARTBEAT at 1 Hz
    # both directions fit the configured baud rate over every 3 s (10 bits a byte)
    assert all(b < BAUD / 10 for b in peak.values()), peak
    assert dropped == 0, dropped
