"""A bus client run as its own process by the fault tests (not a test module).

    python tests/bus/peer_process.py <port> <mission> <node_id> <keepalive_s>

Connects an MqttBus, prints "ready" and then publishes its state at 10 Hz until killed
(or 60 s pass: bounded).
"""

from __future__ import annotations

import asyncio
import sys
import time

from companion.bus import MqttBus, MqttSettings, StateMsg, Topics


async def main(port: int, mission: str, node_id: str, keepalive_s: int) -> None:
    settings = MqttSettings(port=port, keepalive_s=keepalive_s)
    async with MqttBus(node_id, Topics(mission), settings) as bus:
        print("ready", flush=True)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60.0:
            await bus.publish(StateMsg(node_id, 0, time.monotonic(), (0.0, 0.0, 100.0),
                                       (20.0, 0.0, 0.0), 0.0, 0.0, "offboard", True, True,
                                       0.0))
            await asyncio.sleep(0.1)


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4])))
