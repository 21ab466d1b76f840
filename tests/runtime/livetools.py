"""Helpers of the live-run integration tests: free UDP port blocks, bounded process waits,
and reading a run folder back with the project's own readers."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "configs" / "scenarios"


def free_udp_block(n: int, *, lo: int = 20000, hi: int = 60000, tries: int = 200) -> int:
    """A first port p such that UDP p .. p+n-1 on 127.0.0.1 were all free just now."""
    import random

    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(tries):
        base = rnd.randrange(lo, hi - n)
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no block of {n} free UDP ports in {tries} tries")


def companion(*args: str, log: Path | None = None,
              env: dict[str, str] | None = None) -> subprocess.Popen:
    """`companion ARGS` as a child process (its output to `log`; `env` added to ours)."""
    out = open(log, "wb") if log is not None else subprocess.DEVNULL  # noqa: SIM115
    try:
        return subprocess.Popen([sys.executable, "-m", "companion", *args], stdout=out,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=ROOT,
                                env=None if env is None else {**os.environ, **env})
    finally:
        if log is not None:
            out.close()  # type: ignore[union-attr]


def wait(proc: subprocess.Popen, timeout_s: float) -> int:
    """The exit code, or kill the process and fail after `timeout_s` wall seconds."""
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)
        raise AssertionError(f"{proc.args} still running after {timeout_s} s") from None


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def tail(path: Path, n: int = 40) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return f"(no {path})"
