"""Transports: URL parsing, backoff, and real loopback UDP / TCP / pty byte moving."""

import asyncio
import contextlib
import os
import tty

import pytest

from companion.mavlink.transport import (
    Endpoint,
    UrlError,
    backoff_s,
    create_transport,
    parse_url,
)


@pytest.mark.parametrize(("url", "ep"), [
    ("udpin://0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
    ("udpin://:14541", Endpoint("udpin", "0.0.0.0", 14541)),
    ("udpout://127.0.0.1:14580", Endpoint("udpout", "127.0.0.1", 14580)),
    ("tcp://192.168.1.5:5760", Endpoint("tcp", "192.168.1.5", 5760)),
    ("serial:///dev/ttyAMA0:921600", Endpoint("serial", device="/dev/ttyAMA0", baud=921600)),
    ("serial:///dev/serial/by-id/usb-Cube:57600",
     Endpoint("serial", device="/dev/serial/by-id/usb-Cube", baud=57600)),
])
def test_parse_url(url, ep):
    assert parse_url(url) == ep


@pytest.mark.parametrize(("url", "why"), [
    ("14540", "expected scheme://"),
    ("udp://:14540", "unknown scheme 'udp'"),
    ("udpin://0.0.0.0", "a port 0-65535 is required"),
    ("udpout://:14540", "a host is required"),
    ("tcp://host:99999", "99999"),
    ("serial:///dev/ttyS0", "expected serial:///dev/ttyX:baud"),
    ("serial:///dev/ttyS0:fast", "baud 'fast' is not an integer"),
    ("serial://ttyS0:57600", "expected serial:///dev/ttyX:baud"),
])
def test_bad_urls_name_the_url_and_the_reason(url, why):
    with pytest.raises(UrlError) as err:
        parse_url(url)
    assert repr(url) in str(err.value) and why in str(err.value)


def test_backoff_grows_and_is_capped():
    delays = [backoff_s(n, base_s=0.2, cap_s=5.0) for n in range(10)]
    assert delays[:4] == [0.2, 0.4, 0.8, 1.6]
    assert max(delays) == 5.0 and delays == sorted(delays)
    assert backoff_s(0, jitter=0.1) == pytest.approx(0.22)


async def _wait(pred, timeout_s=2.0):
    async with asyncio.timeout(timeout_s):
        while not pred():
            await asyncio.sleep(0.005)


@pytest.mark.integration
async def test_udpin_learns_its_peer_from_the_first_datagram():
    got = []
    server = create_transport("udpin://127.0.0.1:0", lambda d, dg: got.append((d, dg)))
    await server.open()
    port = server.local_address[1]
    assert not server.send(b"nobody yet") and server.dropped_out == 1
    back = []
    client = create_transport(f"udpout://127.0.0.1:{port}", lambda d, dg: back.append(d))
    await client.open()
    try:
        assert client.send(b"hello")
        await _wait(lambda: got)
        assert got[0] == (b"hello", True)
        assert server.send(b"reply")
        await _wait(lambda: back)
        assert back == [b"reply"]
    finally:
        await client.close()
        await server.close()


@pytest.mark.integration
async def test_tcp_reconnects_after_the_server_drops():
    conns = []

    async def handle(reader, writer):
        conns.append(writer)
        writer.write(b"hi")
        await writer.drain()

    srv = await asyncio.start_server(handle, "127.0.0.1", 0)
    port = srv.sockets[0].getsockname()[1]
    got = []
    tcp = create_transport(f"tcp://127.0.0.1:{port}", lambda d, dg: got.append(d))
    await tcp.open()
    try:
        await _wait(lambda: got == [b"hi"])
        conns[0].close()  # the server side drops the connection
        await _wait(lambda: len(conns) == 2, timeout_s=5.0)
        await _wait(lambda: got == [b"hi", b"hi"])
        assert tcp.reconnects == 1 and tcp.connected
    finally:
        await tcp.close()
        srv.close()
        await srv.wait_closed()


@pytest.mark.integration
async def test_tcp_first_connection_failure_is_an_error():
    tcp = create_transport("tcp://127.0.0.1:1", lambda d, dg: None)
    with pytest.raises(OSError):
        await tcp.open()


@pytest.mark.integration
async def test_serial_over_a_pseudo_terminal():
    master, slave = os.openpty()
    tty.setraw(slave)
    got = []
    ser = create_transport(f"serial://{os.ttyname(slave)}:115200",
                           lambda d, dg: got.append((d, dg)))
    await ser.open()
    try:
        os.write(master, b"abc")
        await _wait(lambda: got)
        assert got[0] == (b"abc", False)
        assert ser.send(b"xyz")
        loop = asyncio.get_running_loop()
        data = await asyncio.wait_for(loop.run_in_executor(None, os.read, master, 3), 2.0)
        assert data == b"xyz"
    finally:
        await ser.close()
        with contextlib.suppress(OSError):
            os.close(master)
            os.close(slave)


@pytest.mark.integration
@pytest.mark.parametrize("scheme", ["udpin", "udpout"])
async def test_udp_reads_every_queued_datagram_when_the_loop_wakes(scheme):
    """100 datagrams queue while the loop is busy: the next wake-up reads them all
    (asyncio's datagram transport alone reads one per wake-up, so a busy loop fell
    seconds behind its vehicles; docs/runtime.md, "Telemetry age")."""
    import socket

    got = []
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    if scheme == "udpin":
        tr = create_transport("udpin://127.0.0.1:0", lambda d, dg: got.append(d))
        await tr.open()
        dest = ("127.0.0.1", tr.local_address[1])
    else:
        tr = create_transport(f"udpout://127.0.0.1:{peer.getsockname()[1]}",
                              lambda d, dg: got.append(d))
        await tr.open()
        dest = ("127.0.0.1", tr.local_address[1])
    try:
        for k in range(100):            # no await: the loop cannot read in between
            peer.sendto(b"%03d" % k, dest)
        for _ in range(3):
            await asyncio.sleep(0)
            if len(got) == 100:
                break
        assert got == [b"%03d" % k for k in range(100)]
    finally:
        peer.close()
        await tr.close()
