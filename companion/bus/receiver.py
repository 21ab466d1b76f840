"""What a bus node keeps of what it hears: the filter and the team state. Pure (time is an
argument).

`Receiver.accept(msg, now_s)` applies the rules of spec/bus.md that need memory: a
sequence number not above the last one seen from that sender on that kind of topic is a
repeat or old and dropped; a command past its expiry, already seen (same id) or from a
sender that may not command is dropped. Accepted messages update the team state, "latest
value wins": the newest state and plan per vehicle, the newest target message, each
vehicle's alive status, the live commands. Ages are judged from message time (`t_s`),
never from arrival. Every drop is counted by reason in `BusStats.dropped` and logged
(rate-limited). `Receiver.reject(err)` counts a message that failed to decode.

Sequence numbers and restarts: a bus starts its counter where it likes; `MqttBus` starts
it at the wall clock in microseconds so a restarted process is always ahead of its
previous run (see docs/bus.md).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Collection, Iterable
from dataclasses import dataclass, field

from companion.bus.messages import (
    AliveMsg,
    BusMessageError,
    CommandMsg,
    Message,
    PlanMsg,
    StateMsg,
    TargetMsg,
)

log = logging.getLogger("companion.bus")

_LOG_FIRST = 10
_LOG_EVERY = 1000


@dataclass
class BusStats:
    """Counters of one bus node. `dropped` and `publish_dropped` count by reason."""

    published: int = 0
    received: int = 0
    delivered: int = 0
    own: int = 0
    connects: int = 0
    reconnects: int = 0
    dropped: Counter[str] = field(default_factory=Counter)
    publish_dropped: Counter[str] = field(default_factory=Counter)

    def count_drop(self, reason: str, what: str) -> None:
        """Count a dropped incoming message and log it (first few, then 1 in 1000)."""
        self.dropped[reason] += 1
        n = self.dropped[reason]
        if n <= _LOG_FIRST or n % _LOG_EVERY == 0:
            log.warning("bus: dropped %s (%s; %d so far for this reason)", what, reason, n)


def _what(msg: Message) -> str:
    """How a drop's log line names the message (built only when one is dropped)."""
    return f"{msg.kind} from {msg.sender!r} seq {msg.seq}"


class Receiver:
    """Sequence / expiry / sender filter and latest-value team state of one node."""

    def __init__(
        self,
        stats: BusStats | None = None,
        *,
        commanders: Collection[str] | None = None,
        vehicles: Collection[str] | None = None,
        max_commands: int = 256,
    ) -> None:
        """`commanders`: senders allowed on the command topic (None: anyone).
        `vehicles`: the team's ids; per-vehicle messages from others are dropped
        (None: any id)."""
        self.stats = stats if stats is not None else BusStats()
        self.commanders = frozenset(commanders) if commanders is not None else None
        self.vehicles = frozenset(vehicles) if vehicles is not None else None
        self.max_commands = max_commands
        self._last_seq: dict[tuple[str, str], int] = {}
        self.states: dict[str, StateMsg] = {}
        self.plans: dict[str, PlanMsg] = {}
        self.alive: dict[str, str] = {}
        self.target: TargetMsg | None = None
        self.commands: dict[str, CommandMsg] = {}

    def reject(self, err: BusMessageError) -> None:
        """Count (and log) a payload that failed to decode."""
        self.stats.count_drop(err.reason, f"message on {err.topic!r}: {err.detail}")

    def accept(self, msg: Message, now_s: float) -> bool:
        """True if `msg` is new and valid now (and the team state took it in)."""
        if self.vehicles is not None and msg.kind in ("state", "plan", "alive") \
                and msg.sender not in self.vehicles:
            self.stats.count_drop("unknown_vehicle", _what(msg))
            return False
        if isinstance(msg, CommandMsg):
            if self.commanders is not None and msg.sender not in self.commanders:
                self.stats.count_drop("unauthorised", _what(msg))
                return False
            if now_s > msg.expires_s:
                self.stats.count_drop("expired",
                                      f"{_what(msg)} (expired {msg.expires_s}, now {now_s})")
                return False
        key = (msg.kind, msg.sender)
        last = self._last_seq.get(key)
        if last is not None and msg.seq <= last:
            self.stats.count_drop("repeat" if msg.seq == last else "old_seq",
                                  f"{_what(msg)} <= {last}")
            return False
        if isinstance(msg, CommandMsg):
            if msg.id in self.commands:
                self.stats.count_drop("duplicate_command", f"{_what(msg)} id {msg.id!r}")
                return False
            self._prune_commands(now_s)
            self.commands[msg.id] = msg
        self._last_seq[key] = msg.seq
        if isinstance(msg, StateMsg):
            self.states[msg.sender] = msg
        elif isinstance(msg, PlanMsg):
            self.plans[msg.sender] = msg
        elif isinstance(msg, AliveMsg):
            self.alive[msg.sender] = msg.status
        elif isinstance(msg, TargetMsg):
            self.target = msg
        return True

    def _prune_commands(self, now_s: float) -> None:
        for cid in [c for c, m in self.commands.items() if now_s > m.expires_s]:
            del self.commands[cid]
        while len(self.commands) >= self.max_commands:
            del self.commands[next(iter(self.commands))]

    def ages_s(self, now_s: float, expected: Iterable[str] | None = None) -> dict[str, float]:
        """Age of each vehicle's newest state, from its message time: {id: now - t_s}.

        With `expected` (the peers' ids), exactly those, `math.inf` for one never heard
        (what `failsafe.bus_lost` wants)."""
        if expected is None:
            return {vid: now_s - m.t_s for vid, m in self.states.items()}
        return {vid: (now_s - self.states[vid].t_s) if vid in self.states else math.inf
                for vid in expected}

    def live_commands(self, now_s: float) -> list[CommandMsg]:
        """Commands accepted and not yet expired at `now_s`, oldest first."""
        return [m for m in self.commands.values() if now_s <= m.expires_s]
