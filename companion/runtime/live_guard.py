"""The escape guard in a live run: the vehicles' response, what is in flight, the record.

Owns `LiveGuard`, the part of `TeamRuntime` that serves the escape guard
(`avoidance.escape_guard`; companion/planner/escape_guard.py) and the crease closing
(`avoidance.close_creases`) against vehicles that follow a command with a lag:

- `live_params`: the planner parameters with the run config's `[response]` at the plan
  rate (its latency is wall time, so in mission time it grows with the speed factor); a
  plan tick the vehicle cannot turn within is a ConfigError naming
  `companion.plan_rate_hz`; above `GUARD_SPEED_FACTOR_MAX` a warning;
- `inputs`: per plan, that response with the latency measured so far, and the commands
  each UAV was sent within it (`SentLog`), for `Planner.step`;
- `after_step`: the creases the guard refused closed for the guidance, and the guard's
  record (a plan's flags count for the time until the next plan; metrics.json
  "escape_guard");
- `sent`: a command handed to a vehicle's streamer.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from typing import Any

from companion.errors import ConfigError
from companion.guard_log import GuardLog
from companion.planner.escape_lagged import SentLog, VehicleResponse, live_latency_s
from companion.sim import crease_closures

log = logging.getLogger(__name__)
#: live, the escape guard kept every static buffer on the generated worlds measured up
#: to this speed factor on a 2-core machine (worlds 2, 12 and 59 and paper-6.3 / 6.4 at
#: 10×, since the UDP transports drain their sockets; docs/runtime.md, Known limits)
GUARD_SPEED_FACTOR_MAX = 10.0


def live_params(cfg: Any, sc: Any, params: Any) -> Any:
    """`params` (PlannerParams) with the guard's vehicle response, when the guard is on."""
    if not params.escape_guard:
        return params
    rs = dataclasses.asdict(cfg.response)   # the latency is wall time: in mission
    rs["latency_s"] *= cfg.speed_factor     # time it grows with the speed factor
    resp = VehicleResponse(tick_s=1.0 / cfg.plan_rate_hz, **rs)
    try:                                    # a tick the vehicle cannot turn within
        resp.turn_rate_rad_s(params.limits.omega_max_rad_s, float(sc.dt_s))
    except ValueError as err:
        raise ConfigError(cfg.source, "companion.plan_rate_hz", str(err)) from err
    if cfg.speed_factor > GUARD_SPEED_FACTOR_MAX:
        log.warning("the escape guard was validated live up to speed factor %g "
                    "(docs/runtime.md, Known limits); at %g it can let a UAV into "
                    "an obstacle", GUARD_SPEED_FACTOR_MAX, cfg.speed_factor)
    return dataclasses.replace(params, guard_response=resp)


class LiveGuard:
    """The guard's live state for one run (see the module docstring)."""

    def __init__(self, cfg: Any, sc: Any, params: Any, own: Sequence[str]) -> None:
        self.cfg = cfg
        self.response: VehicleResponse | None = params.guard_response
        self.closures = crease_closures(sc)    # avoidance.close_creases (closures.py)
        self.log = GuardLog(list(own)) if params.escape_guard else None
        self._prev: tuple[dict, list[str], float] | None = None  # noted at the next plan
        self._sent = SentLog()     # the setpoints in flight, for the guard's vehicle model

    def inputs(self, t: float, team: Sequence[str], mine: Sequence[str],
               latency_ms: dict[str, list[float]]) -> tuple[Any, Any]:
        """(response, in_flight) for `Planner.step`: None, None without the guard's
        vehicle model; else the link's latency plus the companion's own, measured."""
        resp = self.response
        if resp is None:
            return None, None
        recent = [ms for vid in mine for ms in latency_ms.get(vid, [])[-20:]]
        resp = dataclasses.replace(resp, latency_s=live_latency_s(
            resp.latency_s, recent, self.cfg.speed_factor))
        return resp, [self._sent.rows(v, t, resp.latency_s + resp.tick_s) for v in team]

    def after_step(self, t: float, info: dict, obstacles: Any, positions_m: Any,
                   team: Sequence[str], mine: Sequence[str]) -> None:
        if (self.closures is not None and "escape_guard" in info
                and self.closures.note(obstacles, positions_m, info["escape_guard"])):
            log.info("t=%.1f s: crease closed for the guidance: %s", t,
                     "+".join(sorted(self.closures.groups[-1])))
        if self.log is not None:   # a plan's commands hold until the next plan's
            if self._prev is not None:
                prev_info, rows, t_prev = self._prev
                self.log.note(prev_info, rows, t_prev, max(0.0, t - t_prev))
            self._prev = (info, [v if v in mine else "" for v in team], t)

    def sent(self, vid: str, t: float, v: Any) -> None:
        self._sent.note(vid, t, v)
