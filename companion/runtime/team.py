"""The async supervisor of a live run: vehicles over MAVLink, the planner, the bus.

Owns one process's run, centralised (all vehicles in this process: `own` = the whole
team) or distributed (`own` = one vehicle; the peers' states arrive on the bus). One
`asyncio.TaskGroup` holds named tasks: per vehicle the link (heartbeat, liveness) and
the setpoint streamer; the planner tick; the bus drain; the status board. Every wait is
bounded. Data flow per tick (the setpoint rate, mission time):

    telemetry (ENU) / peers' bus states → failsafe split (fresh team, lost → obstacles)
    → team snapshot (+ target estimate, obstacles) → Planner.step (the object
    `companion sim` uses; rolling settings once per ΔT) → streamer (≥ 10 Hz, stale → hold)

Distributed followers recompute the leaders' ū from the shared states with the same
deterministic planner (docs/runtime.md), so a leader's plan message is informative, not
required. At the end every own vehicle is commanded to hold and the run folder is
written (`flight.tlog` live, the rest from the recorder).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.bus import MemoryHub, StateMsg
from companion.errors import ConfigError, VehicleError
from companion.mavlink import (
    BringUpConfig,
    MissionClock,
    SetpointStreamer,
    TlogWriter,
    VecEnu,
    VehicleLink,
    bring_up,
)
from companion.mavlink import codec as C
from companion.mavlink.bringup import stop_stream
from companion.planner import kernels_distance
from companion.planner.params import PlannerParams
from companion.planner.planner import Planner, TeamSnapshot
from companion.runtime.config import RunConfig
from companion.runtime.failsafe import FailsafeParams, bus_lost, lost_peer_obstacle
from companion.runtime.heap import frozen_heap
from companion.runtime.latency import cpu_latency_request
from companion.runtime.live_guard import LiveGuard, live_params
from companion.runtime.plan_worker import PlanWorker, team_planner
from companion.runtime.recorder import Recorder
from companion.runtime.rolling_worker import RollingWorker
from companion.runtime.status import VehicleStatus
from companion.runtime.tracks import Track, vehicle_tracks
from companion.runtime.wiring import create_buses, create_links, publish_plan, publish_state
from companion.runtime.world import World
from companion.sim import guidance_obstacles

log = logging.getLogger(__name__)


async def serve_io() -> None:
    """Return after the event loop has run one full pass of its I/O: the sockets ready
    now are read (telemetry, the bus) and the timers due run (the streamers).

    One `sleep(0)` is not enough: it resumes this task first in the next loop
    iteration, before that iteration's I/O callbacks, which the selector queues after it;
    the second resumes it in the iteration after, when they have all run.
    """
    await asyncio.sleep(0)
    await asyncio.sleep(0)


@dataclass
class RunOutcome:
    run: Any  # metrics.RunData
    out_dir: Path | None
    counters: dict[str, Any] = field(default_factory=dict)


def failsafe_params(cfg: RunConfig, sc: Any) -> FailsafeParams:
    fs = cfg.failsafe
    return FailsafeParams(d_safe_m=sc.cooperation.d_safe_m, peer_timeout_s=fs.peer_state_timeout_s,
                          bus_timeout_s=fs.bus_lost_hold_s,
                          target_predict_s=fs.target_lost_predict_s)


class TeamRuntime:
    """One process's live run. `await TeamRuntime(cfg, sc, own=[...]).run()`."""

    def __init__(self, cfg: RunConfig, sc: Any, *, own: Sequence[str] | None = None,
                 out_dir: str | Path | None = None, hub: MemoryHub | None = None,
                 start_at_unix_s: float | None = None, duration_s: float | None = None,
                 status: Callable[[list[VehicleStatus], float], None] | None = None,
                 bringup: BringUpConfig | None = None) -> None:
        self.cfg, self.sc = cfg, sc
        self.order = [u.id for u in sc.uavs]
        configured = {v.id for v in cfg.vehicles}
        for vid in configured - set(self.order):
            raise ConfigError(cfg.source, "vehicle", f"vehicle {vid!r} is not a [[uav]] of "
                              f"the scenario {sc.source} (its UAVs: {', '.join(self.order)})")
        self.own = list(own) if own is not None else [v for v in self.order if v in configured]
        for vid in self.own:
            cfg.vehicle(vid)  # raises a ConfigError naming the unknown id
        self.distributed = set(self.own) != set(self.order)
        if self.distributed and cfg.bus.kind == "memory" and hub is None:
            raise ConfigError(cfg.source, "bus.url", "a distributed run (--vehicle) needs a "
                              "bus shared between processes: mqtt://host:port, not memory://")
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.hub = hub or MemoryHub()
        self.start_at_unix_s = start_at_unix_s
        self.duration_s = float(duration_s if duration_s is not None else
                                cfg.duration_s if cfg.duration_s is not None else sc.duration_s)
        self.status_cb = status
        self.bringup_cfg = bringup or BringUpConfig(setpoint_rate_hz=max(10.0,
                                                                         cfg.setpoint_rate_hz))
        self.clock = MissionClock(cfg.speed_factor)
        self.fs = failsafe_params(cfg, sc)
        self.world = World(sc, self.fs, np.random.default_rng(sc.sensing.seed))
        self.recorder = Recorder(sc, self.order)
        # the guard models the vehicles' lag live (live_guard.py)
        self.base_params = live_params(cfg, sc, PlannerParams.from_scenario(sc))
        self._planners: dict[int, Planner] = {}
        self._bridges: list[asyncio.Task] = []  # bring-up pre-streams, until the first plan
        # the paper's rolling optimisation is centralised (5.2): a distributed process
        # (one per airframe) flies the scenario's ρ, σ, θ
        self.rolling = RollingWorker.create(sc) if not self.distributed else None
        # the step on another core while the loop serves the links (plan_worker.py)
        self.plan_worker = (PlanWorker(self.base_params, self._planners)
                            if cfg.plan_in_worker else None)
        # crease closing and what the guard did to the commands sent (metrics.json)
        self.guard = LiveGuard(cfg, sc, self.base_params,
                               [v for v in self.order if v in self.own])
        self.links: dict[str, VehicleLink] = {}
        self.streamers: dict[str, SetpointStreamer] = {}
        self.buses: dict[str, Any] = {}
        self.t0: float | None = None  # clock.now() at mission t = 0
        self.tlog: TlogWriter | None = None
        self.planning_ms: list[float] = []
        self.loop_lag_ms: list[float] = []
        self.latency_ms: dict[str, list[float]] = {}  # telemetry → setpoint, per vehicle
        # per tick and own vehicle: how late its newest position arrived (mission s)
        self.telemetry_delay_s: dict[str, list[float]] = {}
        self._late_warned: set[str] = set()
        self._last_sent_plan: dict[str, Any] = {}
        self._fresh_telemetry: set[str] = set()
        self._telemetry_event = asyncio.Event()
        self._planned: dict[str, np.ndarray] = {}  # ū per vehicle, for the plan messages
        self.last_plan_ms: float | None = None
        self.holding = False
        self.tick_count = 0
        self.tick_span: tuple[float, float] | None = None  # first and last tick (mission s)
        self._sent_prev: dict[str, tuple[float, int]] = {}
        self.lost_at: dict[str, float] = {}
        self.operator_hold: set[str] = set()
        self.mode_lost: set[str] = set()  # out of OFFBOARD/GUIDED by someone else's hand
        self.commands_done: set[str] = set()
        self.events: list[tuple[float, str, str]] = []
        self.leader: str | None = None

    # ---- set-up ----------------------------------------------------------------------
    def planner(self, n: int) -> Planner:
        """The planner for a team of n (a lost vehicle leaves the team: fewer gains)."""
        return team_planner(self._planners, self.base_params, n)

    def mission_t(self) -> float:
        assert self.t0 is not None
        return self.clock.now() - self.t0

    def _bus_clock(self) -> float:
        return self.mission_t() if self.t0 is not None else 0.0

    def _telemetry_listener(self, vid: str, link: VehicleLink) -> Callable[[str, Any], None]:
        """Record each GLOBAL_POSITION_INT at the vehicle's own time (time_boot_ms mapped
        to mission time): arrival times jitter with the event loop and the network, and
        eq. (3) rates computed over jittered intervals would be wrong."""
        def on_message(name: str, msg: Any) -> None:
            if name != "GLOBAL_POSITION_INT" or self.t0 is None:
                return
            tel = link.telemetry
            if tel.position_enu_m is None or tel.velocity_enu_mps is None:
                return
            self.recorder.uav(vid, msg.time_boot_ms / 1000.0, tuple(tel.position_enu_m),
                              tuple(tel.velocity_enu_mps), self.last_plan_ms,
                              arrival_t_s=self.mission_t())
            self._fresh_telemetry.add(vid)
            if self._fresh_telemetry >= set(self.own):
                self._telemetry_event.set()
        return on_message

    def _latency_recorder(self, vid: str) -> Callable[[Any, float], None]:
        """Telemetry arrival → the first send of the setpoint planned from it (wall ms)."""
        def on_sent(action: Any, sent_perf: float) -> None:
            plan = action.plan
            if plan is None or plan.tag is None or plan is self._last_sent_plan.get(vid):
                return
            self._last_sent_plan[vid] = plan
            self.latency_ms.setdefault(vid, []).append((sent_perf - plan.tag) * 1e3)
        return on_sent

    # ---- the run ---------------------------------------------------------------------
    async def run(self) -> RunOutcome:
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self.tlog = TlogWriter(self.out_dir / "flight.tlog")
        # build the team's planner first: its first construction compiles (or loads from
        # numba's cache) the planner's kernels — seconds that must not fall in flight, nor
        # between opening the links and bring-up
        self.planner(self.base_params.n_uavs)
        if self.base_params.escape_guard:   # and the guard's, compiled on its first call
            kernels_distance.kernel("min_distance")
        create_links(self)
        if self.rolling is not None:  # start the workers now, not mid-flight
            await self.rolling.start()
        if self.plan_worker is not None:
            await self.plan_worker.start()
        try:
            async with contextlib.AsyncExitStack() as stack:
                for link in self.links.values():
                    await stack.enter_async_context(link)
                link_tasks = [asyncio.create_task(link.run(), name=f"link {vid}")
                              for vid, link in self.links.items()]
                try:
                    # collect and freeze before bring-up: the collection walks the whole
                    # heap (≈ 60 ms after a first kernel compile), a gap in the setpoint
                    # stream that PX4's 1 s offboard-loss timeout does not survive at 10×
                    stack.enter_context(frozen_heap())  # no full-GC stalls in flight
                    await self._bring_up_all()
                    stack.enter_context(cpu_latency_request(self.cfg.cpu_latency_us))
                    self._start_mission_clock()
                    create_buses(self)
                    for bus in self.buses.values():
                        await stack.enter_async_context(bus)
                    await self._fly()
                finally:
                    await self._stop_bridges()
                    await self._hold_all()
                    for task in link_tasks:
                        task.cancel()
                    for task in link_tasks:
                        with contextlib.suppress(asyncio.CancelledError, Exception):
                            await task
        finally:
            if self.tlog is not None:
                self.tlog.close()
            if self.rolling is not None:
                self.rolling.close()
            if self.plan_worker is not None:
                self.plan_worker.close()
        return self._outcome()

    async def _bring_up_all(self) -> None:
        async def one(vid: str) -> None:
            try:  # each keeps its pre-stream until the first plan is out (_stop_bridges)
                result = await bring_up(self.links[vid], self.bringup_cfg,
                                        keep_streaming=True)
            except VehicleError as err:
                raise VehicleError(f"{vid}: {err}") from err
            if result.stream is not None:
                self._bridges.append(result.stream)
            log.info("%s: up by %s, mode %s", vid, result.path, result.mode)

        async with asyncio.TaskGroup() as tg:
            for vid in self.own:
                tg.create_task(one(vid), name=f"bring-up {vid}")

    def _start_mission_clock(self) -> None:
        now = self.clock.now()
        if self.start_at_unix_s is None:
            self.t0 = now
        else:  # a shared wall-clock start, so every process agrees on mission t
            self.t0 = now - (time.time() - self.start_at_unix_s) * self.clock.speed_factor

    async def _fly(self) -> None:
        async with asyncio.TaskGroup() as tg:
            loops = [tg.create_task(streamer.run(), name=f"streamer {vid}")
                     for vid, streamer in self.streamers.items()]
            loops += [tg.create_task(self._drain(vid, bus), name=f"bus in {vid}")
                      for vid, bus in self.buses.items()]
            if self.status_cb is not None:
                loops.append(tg.create_task(self._status_loop(), name="status"))
            loops.append(tg.create_task(self._lag_monitor(), name="loop lag"))
            await tg.create_task(self._planner_loop(), name="planner")
            for task in loops:  # the mission is over: stop the long-lived loops
                task.cancel()

    async def _lag_monitor(self, period_s: float = 0.01) -> None:
        """How late the event loop wakes a 10 ms (wall) sleep: the stalls that make a
        plan go stale at high speed factors show here (counters: loop_lag_ms)."""
        loop = asyncio.get_running_loop()
        while True:
            t0 = loop.time()
            await asyncio.sleep(period_s)
            self.loop_lag_ms.append((loop.time() - t0 - period_s) * 1e3)

    async def _drain(self, vid: str, bus: Any) -> None:
        """Consume the bus (the receiver keeps the team state); record the peers."""
        async for msg in bus.messages():
            if isinstance(msg, StateMsg) and msg.sender not in self.own and vid == self.own[0]:
                self.recorder.uav(msg.sender, msg.t_s, msg.position_enu_m,
                                  msg.velocity_enu_mps)

    async def _planner_loop(self) -> None:
        """Tick at about plan_rate_hz, locked to the telemetry: after half a period, wait
        for the next position of every vehicle this process flies and plan at once, so a
        setpoint leaves T_p after the sample it answers (not up to a telemetry period
        later); with no fresh telemetry, tick anyway after 1.5 periods (a lost vehicle
        must not stop the others)."""
        period = 1.0 / self.cfg.plan_rate_hz
        last = -period  # the first plan waits for fresh telemetry too (≤ half a period)
        collecting = False
        while True:
            t = self.mission_t()
            if t > self.duration_s:
                return
            since = t - last
            if since < 0.5 * period:
                await self.clock.sleep(0.5 * period - since)
                continue
            if not collecting:  # only samples that arrive from now on count as fresh
                self._fresh_telemetry.clear()
                collecting = True
            if since < 1.5 * period and not self._fresh_telemetry >= set(self.own):
                self._telemetry_event.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(self.clock.wall_s(1.5 * period - since)):
                        await self._telemetry_event.wait()
                continue
            last = self.mission_t()
            collecting = False
            try:
                await self._tick(last, period)
            except (VehicleError, ConfigError):
                raise
            except Exception:  # one bad tick must not end the flight: the streamer holds
                log.exception("planner tick at t = %.2f s failed", last)
            await self._stop_bridges()  # the streamers carry the plans from here on
            # a tick longer than 1.5 periods is followed by the next at once, and neither
            # suspends: without this the loop would read no telemetry and send no
            # setpoint until a tick came out short (measured live: 5 UAVs at 10× beside a
            # threat, 0.3 s wall stalls, every vehicle "lost"; tests/runtime/
            # test_planner_loop.py)
            await serve_io()

    async def _stop_bridges(self) -> None:
        """End the bring-up pre-streams that bridged the mode switch to the first plan."""
        bridges, self._bridges = self._bridges, []
        for stream in bridges:
            await stop_stream(stream)

    async def _tick(self, t: float, period: float) -> None:
        self.tick_count += 1
        self.tick_span = (t if self.tick_span is None else self.tick_span[0], t)
        fresh, lost = vehicle_tracks(self, t)   # (fresh, lost), in mission time
        self._note_delays(t)
        if self.distributed:
            bus = self.buses[self.own[0]]
            decision = bus_lost(bus.connected, bus.receiver.ages_s(
                t, expected=[v for v in self.order if v not in self.own]), self.fs)
            if decision.action == "hold":
                if not self.holding:
                    log.warning("bus lost: %s: holding", decision.reason)
                self.holding = True
                return
        self._note_losses(t, fresh, lost)
        self._note_modes(t)
        team = [vid for vid in self.order if vid in fresh]
        self._operator_commands(t)
        mine = [vid for vid in team if vid in self.own and vid not in self.operator_hold]
        if mine:
            await self._plan(t, team, mine, fresh, lost)
        for vid in team:  # after the setpoints left: every vehicle we fly tells the team
            if vid in self.own:  # where it is (held or not) and what it will fly
                await publish_state(self, vid, t, fresh[vid])
                if vid in self._planned:
                    await publish_plan(self, vid, t, fresh[vid], self._planned.pop(vid))

    async def _plan(self, t: float, team: list[str], mine: list[str],
                    fresh: dict[str, Track], lost: dict[str, Track]) -> None:
        """One planner step for the live team; setpoints to the streamers at once."""
        # fresh peers are extrapolated to now (bus states arrive with an age)
        pos = np.array([fresh[v].position_enu_m + fresh[v].velocity_enu_mps *
                        max(0.0, t - fresh[v].t_s) for v in team])
        vel = np.array([fresh[v].velocity_enu_mps for v in team])
        target = self.world.target(t, pos, self._bus_target())
        obstacles = self.world.obstacles(t)
        lost_obstacles = tuple(lost_peer_obstacle(v, lost[v], t, self.fs) for v in lost)
        snap = TeamSnapshot(t_s=t, positions_m=pos, velocities_mps=vel,
                            target_position_m=target.position_m,
                            target_velocity_mps=target.velocity_mps,
                            obstacles=guidance_obstacles(self.sc, obstacles,
                                                         self.guard.closures)
                            + lost_obstacles)
        t_start = time.perf_counter()
        settings = None
        if self.rolling is not None and len(team) == len(self.order) and not lost_obstacles:
            settings = self.rolling.settings(snap)
        # eq. (3) over the planning step ΔT, not over one tick: the vehicle follows the
        # command with its own lag, so a command limited to what is flyable in 50 ms
        # (1.5° of heading) would make it turn at a fraction of ω_max (docs/runtime.md)
        resp, in_flight = self.guard.inputs(t, team, mine, self.latency_ms)
        tags = {vid: self.links[vid].telemetry.position_rx_perf_s for vid in mine}
        args = (snap, float(self.sc.dt_s), settings)
        kwargs = {"guard_obstacles": obstacles + lost_obstacles, "in_flight": in_flight,
                  "guard_response": resp}
        if self.plan_worker is not None:   # the loop serves the links meanwhile
            step = await self.plan_worker.step(len(team), *args, **kwargs)
        else:
            step = self.planner(len(team)).step(*args, **kwargs)
        self.guard.after_step(t, step.info, obstacles, pos, team, mine)
        self.last_plan_ms = (time.perf_counter() - t_start) * 1e3
        self.planning_ms.append(self.last_plan_ms)
        deadline = self.cfg.failsafe.plan_deadline_s
        for i, vid in enumerate(team):
            if vid not in mine:
                continue
            v = step.velocity_mps[i]
            self.streamers[vid].submit(VecEnu(float(v[0]), float(v[1]), float(v[2])),
                                       valid_for_s=deadline, tag=tags[vid])
            self.guard.sent(vid, t, v)
            self._planned[vid] = step.desired_mps[i]
        self.holding = False
        self.recorder.world(t, target.true_position_m, target.position_m, obstacles)

    def _note_delays(self, t: float) -> None:
        from companion.runtime.events import note_delays
        note_delays(self, t)

    def _operator_commands(self, t: float) -> None:
        from companion.runtime.events import operator_commands
        operator_commands(self, t)

    def _note_losses(self, t: float, fresh: dict[str, Track], lost: dict[str, Track]) -> None:
        from companion.runtime.events import note_losses
        note_losses(self, t, fresh, lost)

    def _note_modes(self, t: float) -> None:
        from companion.runtime.events import note_modes
        note_modes(self, t)

    def _bus_target(self) -> Any:
        if not self.buses:
            return None
        return self.buses[self.own[0]].receiver.target

    async def _hold_all(self) -> None:
        """Every own vehicle to its hold mode, bounded; a refusal is logged, not raised."""
        async def one(vid: str, link: VehicleLink) -> None:
            if "HEARTBEAT" not in link.telemetry.last_heard_s:
                return
            try:
                await link.command(C.hold(link.sysid, link.compid, link.dialect),
                                   step="hold at the end", timeout_s=1.0, retries=3)
            except (VehicleError, OSError) as err:
                log.warning("%s: %s", vid, err)

        for streamer in self.streamers.values():
            streamer.core.plan = None
        with contextlib.suppress(Exception):
            async with asyncio.timeout(self.clock.wall_s(10.0) + 2.0):
                await asyncio.gather(*(one(v, link) for v, link in self.links.items()))

    # ---- status and the result -------------------------------------------------------
    async def _status_loop(self) -> None:
        while True:
            await asyncio.sleep(0.5)
            assert self.status_cb is not None
            self.status_cb(self.status(), self.mission_t())

    def status(self) -> list[VehicleStatus]:
        from companion.runtime.status import vehicle_rows
        return vehicle_rows(self)

    def _outcome(self) -> RunOutcome:
        from companion.runtime.status import plan_rate_warning, run_counters
        run = self.recorder.to_run()
        if self.guard.log is not None:
            run = dataclasses.replace(run, guard=self.guard.log.summary())
        counters = run_counters(self)
        warning = plan_rate_warning(counters, self.cfg)
        if warning is not None:
            log.warning("%s", warning)
        return RunOutcome(run, self.out_dir, counters)
