"""Benchmark: telemetry arrival -> setpoint sent, per vehicle, over loopback UDP.

N fake vehicles run in a child process (pymavlink codec, one UDP socket each, sending
HEARTBEAT at 1 Hz and GLOBAL_POSITION_INT at `--rate-hz`). The companion side runs one
VehicleLink + SetpointStreamer per vehicle in this process; a trivial planner runs on
every new GLOBAL_POSITION_INT of that vehicle and submits a velocity. Latency is
perf_counter at datagram arrival (the link's receive callback) to perf_counter just
after the setpoint left through the transport, for setpoints that carry a new plan.

    .venv/bin/python benchmarks/bench_link.py --vehicles 3 10 --seconds 10
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import subprocess
import sys
import time

import numpy as np


# ---- the child process: N fake vehicles ---------------------------------------------
async def _fakes(n: int, rate_hz: float, seconds: float) -> None:
    from pymavlink.dialects.v20 import ardupilotmega as mav2

    loop = asyncio.get_running_loop()
    vehicles = []

    class Proto(asyncio.DatagramProtocol):
        def __init__(self, v):
            self.v = v

        def datagram_received(self, data, addr):
            self.v["peers"].add(addr)

    for i in range(n):
        v = {"mav": mav2.MAVLink(None, srcSystem=i + 1, srcComponent=1), "peers": set()}
        v["tr"], _ = await loop.create_datagram_endpoint(lambda v=v: Proto(v),
                                                         local_addr=("127.0.0.1", 0))
        vehicles.append(v)
    print(json.dumps([v["tr"].get_extra_info("sockname")[1] for v in vehicles]), flush=True)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        for i, v in enumerate(vehicles):
            mav = v["mav"]
            frames = []
            if k % int(rate_hz) == 0:
                frames.append(mav.heartbeat_encode(2, 12, 129, 6 << 16, 4).pack(mav))
                mav.seq = (mav.seq + 1) % 256
            lat = int((47.3977 + 1e-5 * k) * 1e7)
            frames.append(mav.global_position_int_encode(
                k, lat, int(8.5456e7) + i * 1000, 538_000, 50_000, 1000, 0, 0, 0).pack(mav))
            mav.seq = (mav.seq + 1) % 256
            for p in v["peers"]:
                v["tr"].sendto(b"".join(frames), p)
        k += 1
        await asyncio.sleep(max(0.0, t0 + k / rate_hz - time.monotonic()))


# ---- the companion side ----------------------------------------------------------
async def _measure(ports: list[int], seconds: float) -> dict:
    from companion.mavlink import (
        Geodetic,
        Px4Dialect,
        SetpointStreamer,
        StreamerCore,
        VecEnu,
        VehicleLink,
        running,
    )

    origin = Geodetic(47.3977, 8.5456, 488.0)
    lat_ms: list[list[float]] = [[] for _ in ports]
    sent = [0 for _ in ports]
    async with contextlib.AsyncExitStack() as stack:
        streamers = []
        for i, port in enumerate(ports):
            link = await stack.enter_async_context(running(VehicleLink(
                f"udpout://127.0.0.1:{port}", vehicle_sysid=i + 1, dialect=Px4Dialect(),
                origin=origin)))

            def on_sent(action, perf, i=i):
                sent[i] += 1
                plan = action.plan
                if plan is not None and plan.tag is not None and not plan.tag[1]:
                    lat_ms[i].append((perf - plan.tag[0]) * 1e3)
                    plan.tag[1] = True  # count only the first send of each plan

            st = SetpointStreamer(link, StreamerCore(rate_hz=10.0), on_sent=on_sent)
            streamers.append(st)

            def planner(name, msg, link=link, st=st):
                if name != "GLOBAL_POSITION_INT":
                    return
                p = link.telemetry.position_enu_m  # the trivial planner: fly home
                v = VecEnu(-0.01 * p.east, -0.01 * p.north, 0.0)
                st.submit(v, valid_for_s=0.5, tag=[link.telemetry.position_rx_perf_s, False])

            link.add_listener(planner)
        tasks = [asyncio.create_task(s.run()) for s in streamers]
        await asyncio.sleep(seconds)
        for t in tasks:
            t.cancel()
    allv = np.concatenate([np.asarray(x) for x in lat_ms if x]) if any(lat_ms) else np.zeros(1)
    per = [(float(np.percentile(x, 50)), float(np.percentile(x, 99))) if x else (None, None)
           for x in lat_ms]
    return {"vehicles": len(ports), "samples": int(allv.size),
            "p50_ms": float(np.percentile(allv, 50)), "p99_ms": float(np.percentile(allv, 99)),
            "max_ms": float(allv.max()), "per_vehicle_p50_p99_ms": per,
            "setpoints_per_s_per_vehicle": [s / seconds for s in sent]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[3, 10])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate-hz", type=float, default=20.0, help="telemetry rate per vehicle")
    ap.add_argument("--fake", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.fake:
        asyncio.run(_fakes(a.fake, a.rate_hz, a.seconds + 5.0))
        return 0
    for n in a.vehicles:
        child = subprocess.Popen([sys.executable, __file__, "--fake", str(n), "--seconds",
                                  str(a.seconds), "--rate-hz", str(a.rate_hz)],
                                 stdout=subprocess.PIPE, text=True)
        try:
            ports = json.loads(child.stdout.readline())
            r = asyncio.run(_measure(ports, a.seconds))
        finally:
            child.kill()
            child.wait()
        rates = r["setpoints_per_s_per_vehicle"]
        print(f"{n:3d} vehicles: telemetry->setpoint p50 {r['p50_ms']:.3f} ms, "
              f"p99 {r['p99_ms']:.3f} ms, max {r['max_ms']:.3f} ms over {r['samples']} "
              f"samples; setpoints/s per vehicle min {min(rates):.1f} max {max(rates):.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
