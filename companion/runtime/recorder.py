"""Recording a live run into the run folder of `spec/run-output.md`.

Owns the samples of a live run: one row per vehicle per telemetry sample (each vehicle
at its own arrival times: the metrics interpolate where two series meet), the target's
truth (emulated runs) and the team's estimate, the obstacles' reference points, and the
planning time of the step that used each sample. `to_run()` gives the same `RunData` a
headless simulation returns, so `write_run`, `companion check` and `companion plot`
treat both alike. `flight.tlog` is written live by the links, not here.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from companion.metrics import MAVLINK_TELEMETRY, ObstacleTrack, RunData, TargetTrack, UavTrack


class Recorder:
    """Collects samples in memory (a 300 s run at 20 Hz × 10 UAVs is 60 000 rows)."""

    def __init__(self, sc: Any, uav_ids: Iterable[str]) -> None:
        self.sc = sc
        self._uav: dict[str, list[tuple[float, ...]]] = {u: [] for u in uav_ids}
        self._target: list[tuple[float, ...]] = []
        self._obstacles: dict[str, list[tuple[float, ...]]] = {o.id: [] for o in sc.obstacles}
        self._last_t: dict[str, float] = {}
        self._offset: dict[str, float] = {}

    def uav(self, uav_id: str, t_s: float, position_m: Any, velocity_mps: Any,
            planning_ms: float | None = None, *, arrival_t_s: float | None = None) -> None:
        """One telemetry sample (ENU). `t_s` is the sample's time on the vehicle's own
        clock when `arrival_t_s` (mission time of arrival) is given: `to_run` maps it to
        mission time with the smallest arrival − stamp offset seen (the least-delayed
        sample), so jitter in delivery never distorts the rates of eq. (3). Samples not
        newer than the last are ignored."""
        if t_s <= self._last_t.get(uav_id, -np.inf):
            return
        self._last_t[uav_id] = t_s
        if arrival_t_s is not None:
            best = self._offset.get(uav_id, np.inf)
            self._offset[uav_id] = min(best, arrival_t_s - t_s)
        p, v = np.asarray(position_m, dtype=float), np.asarray(velocity_mps, dtype=float)
        self._uav[uav_id].append((t_s, *p, *v, np.nan if planning_ms is None else planning_ms))

    def world(self, t_s: float, target_true_m: Any | None, target_est_m: Any,
              obstacles: Iterable[Any]) -> None:
        """The target and the obstacles at a planner tick."""
        true = (np.nan,) * 3 if target_true_m is None else tuple(np.asarray(target_true_m))
        self._target.append((t_s, *true, *np.asarray(target_est_m, dtype=float)))
        for o in obstacles:
            if o.id in self._obstacles:
                self._obstacles[o.id].append((t_s, *np.asarray(o.reference_m, dtype=float)))

    def samples(self, uav_id: str) -> int:
        return len(self._uav[uav_id])

    def to_run(self, sc: Any | None = None) -> RunData:
        sc = sc or self.sc
        uavs = {}
        for uid, rows in self._uav.items():
            a = np.asarray(rows, dtype=float).reshape(-1, 8)
            a[:, 0] += self._offset.get(uid, 0.0)
            uavs[uid] = UavTrack(t_s=a[:, 0], position_m=a[:, 1:4], velocity_mps=a[:, 4:7],
                                 planning_ms=a[:, 7])
        ta = np.asarray(self._target, dtype=float).reshape(-1, 7)
        target = TargetTrack(t_s=ta[:, 0], true_m=ta[:, 1:4], estimate_m=ta[:, 4:7])
        obstacles = {}
        for oid, rows in self._obstacles.items():
            oa = np.asarray(rows, dtype=float).reshape(-1, 4)
            obstacles[oid] = ObstacleTrack(t_s=oa[:, 0], position_m=oa[:, 1:4])
        return RunData(scenario=sc, uavs=uavs, target=target, obstacles=obstacles,
                       quantisation=MAVLINK_TELEMETRY)
