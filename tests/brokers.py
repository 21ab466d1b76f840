"""Start Debian's mosquitto on a free 127.0.0.1 port for tests and benchmarks.

    port, stop = start_mosquitto(tmp_path)            # or port=... to restart on it
    with mosquitto(tmp_path) as port: ...

The config (spec/bus.md): `listener <port> 127.0.0.1`, `allow_anonymous true`,
`persistence false`, `log_dest stdout`, `set_tcp_nodelay true` (false on request). No pid
file and no log file: started as root, mosquitto drops to user `mosquitto` after reading
its config, so it must not need to write anywhere; its stdout goes to
`<dir>/mosquitto-<port>.log`, a file the parent (not the broker) opens.
Readiness is a bounded poll of the port; `stop()` terminates, then kills after 5 s.
Import from tests: `from brokers import start_mosquitto` needs tests/ on sys.path
(tests/bus/conftest.py does it); or load the file by path.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path

MOSQUITTO = os.environ.get("MOSQUITTO", "/usr/sbin/mosquitto")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def mosquitto_available() -> bool:
    return Path(MOSQUITTO).exists() or shutil.which("mosquitto") is not None


def _wait_listening(port: int, proc: subprocess.Popen[bytes], log: Path, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"mosquitto exited with {proc.returncode}:\n{log.read_text()}")
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
            return
        time.sleep(0.02)
    proc.kill()
    proc.wait(5)
    raise RuntimeError(f"mosquitto not listening on 127.0.0.1:{port} within {timeout_s} s:\n"
                       f"{log.read_text()}")


def start_mosquitto(
    tmp_path: Path | str,
    port: int | None = None,
    *,
    tcp_nodelay: bool = True,
    timeout_s: float = 10.0,
) -> tuple[int, Callable[[], None]]:
    """Start mosquitto; return `(port, stop)`. `stop()` is idempotent."""
    d = Path(tmp_path)
    d.mkdir(parents=True, exist_ok=True)
    exe = MOSQUITTO if Path(MOSQUITTO).exists() else (shutil.which("mosquitto") or MOSQUITTO)
    last_err: Exception | None = None
    for _ in range(3 if port is None else 1):  # a chosen free port may be taken meanwhile
        p = free_port() if port is None else port
        conf = d / f"mosquitto-{p}.conf"
        conf.write_text(
            f"listener {p} 127.0.0.1\nallow_anonymous true\npersistence false\n"
            f"log_dest stdout\nset_tcp_nodelay {'true' if tcp_nodelay else 'false'}\n"
        )
        log = d / f"mosquitto-{p}.log"
        with open(log, "ab") as out:
            proc = subprocess.Popen([exe, "-c", str(conf)], stdout=out,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        try:
            _wait_listening(p, proc, log, timeout_s)
        except RuntimeError as err:
            last_err = err
            continue

        def stop(proc: subprocess.Popen[bytes] = proc) -> None:
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(5)

        return p, stop
    raise RuntimeError(f"could not start mosquitto: {last_err}")


@contextlib.contextmanager
def mosquitto(tmp_path: Path | str, **kw: object) -> Iterator[int]:
    """Context manager form of `start_mosquitto`: yields the port, stops on exit."""
    port, stop = start_mosquitto(tmp_path, **kw)  # type: ignore[arg-type]
    try:
        yield port
    finally:
        stop()
