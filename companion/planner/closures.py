"""Creases closed after the escape guard refused them: the option `avoidance.close_creases`.

Owns `CreaseClosures`, the one piece of state the escape guard's users keep between
steps (the simulation and the live team; the `Planner` stays stateless). Why: with
`avoidance.escape_guard` a UAV is never let into the crease between two overlapping
static cylinders (docs/iifds.md, "Overlapping models"), but the guidance field still
points there, so the UAV is turned away, loiters and comes back — a local minimum that
holds it back while the team flies on (the team-splitting stall: world 59, uav3, 3.4–3.9
km out). Merging every overlapping pair from the start (`avoidance.merge_overlaps`) cures
that and breaks other runs: its enclosing cylinders are big and UAVs start or fly inside
them. So close a crease only where the guard found it:

- after a step in which the guard changed UAV i's command, the static vertical cylinders
  whose true surfaces lie within NEAR_M of UAV i and whose planner models overlap
  (`merge.models_overlap`) are joined, with any closed group they touch, into one closed
  group (a union of overlapping pairs; a lone obstacle is never closed);
- from the next step on, the whole team's guidance (the IIFDS field, the rolling
  optimiser) sees each closed group as its `merge.merged_cylinder`, so every UAV goes
  round the same way; the escape guard and the judging keep the true shapes, so the
  guard's invariant (docs/iifds.md) is untouched;
- a group stays closed for the rest of the run (no hysteresis to oscillate on).

Measured against two variants on worlds 0–79 (docs/iifds.md): a closure for the guarded
UAV alone kept 143 of 160 runs, and one also for each other UAV once it is outside the
merged model 141, against this rule's 143 — with different failures, and 1.1–1.5× its
planning time (a second planner step while the UAVs' views differ). The team-wide rule
is the simplest and the cheapest.

Deterministic: the same snapshots and guard decisions give the same groups.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from companion.geometry import signed_distance_m
from companion.planner.merge import merged_cylinder, models_overlap
from companion.planner.obstacles import ObstacleState

#: a guarded UAV closes the overlapping cylinders whose true surface is this near (m)
NEAR_M = 400.0


def _closable(s: ObstacleState) -> bool:
    return s.shape == "cylinder" and not np.any(s.velocity_mps)


class CreaseClosures:
    """The groups closed in one run (`note` adds, `view` applies)."""

    def __init__(self, expansion: float, buffer_m: float, near_m: float = NEAR_M) -> None:
        self._expansion = float(expansion)
        self._buffer_m = float(buffer_m)
        self._near_m = float(near_m)
        self._groups: list[frozenset[str]] = []
        self._overlap: dict[tuple[str, str], bool] = {}
        self._models: dict[tuple, ObstacleState] = {}

    @property
    def groups(self) -> tuple[frozenset[str], ...]:
        """The closed groups, in the order they were closed (or last grew)."""
        return tuple(self._groups)

    def view(self, states: Sequence[ObstacleState]) -> tuple[ObstacleState, ...]:
        """`states` as the guidance sees them: each closed group whose members are all
        present is replaced by one merged cylinder (appended after the others); the
        input tuple itself while none is."""
        states = tuple(states)
        if not self._groups:
            return states
        by_id = {s.id: s for s in states if _closable(s)}
        gone: set[str] = set()
        models = []
        for g in self._groups:
            if not g <= by_id.keys():
                continue
            members = sorted(g)
            key = tuple((i, *map(float, by_id[i].reference_m), float(by_id[i].radius_m or 0.0),
                         float(by_id[i].height_m or 0.0)) for i in members)
            model = self._models.get(key)
            if model is None:
                model = self._models[key] = merged_cylinder([by_id[i] for i in members])
            models.append(model)
            gone |= g
        if not models:
            return states
        return tuple(s for s in states if s.id not in gone) + tuple(models)

    def note(self, states: Sequence[ObstacleState], positions_m: NDArray[np.float64],
             guarded: NDArray[np.bool_]) -> bool:
        """After a step: for each guarded UAV, close the overlapping cylinders near it
        (joined with any closed group they touch). `states` are the true shapes the
        guard judged; returns whether a group was added or grew."""
        idx = np.flatnonzero(np.asarray(guarded, dtype=bool))
        if idx.size == 0:
            return False
        cyl = [s for s in states if _closable(s)]
        if len(cyl) < 2:
            return False
        changed = False
        for i in idx:
            p = np.asarray(positions_m[i], dtype=np.float64)[None]
            near = [s for s in cyl
                    if float(signed_distance_m(s, s.reference_m, p)[0]) < self._near_m]
            joined: set[str] = set()
            for a in range(len(near)):
                for b in range(a + 1, len(near)):
                    if self._overlaps(near[a], near[b]):
                        joined |= {near[a].id, near[b].id}
            if not joined:
                continue
            keep = []
            for g in self._groups:
                if g & joined:
                    joined |= g
                else:
                    keep.append(g)
            new = frozenset(joined)
            if new not in self._groups:
                self._groups = keep + [new]
                changed = True
        return changed

    def _overlaps(self, a: ObstacleState, b: ObstacleState) -> bool:
        key = (a.id, b.id) if a.id < b.id else (b.id, a.id)
        hit = self._overlap.get(key)
        if hit is None:
            top = max(float(s.reference_m[2]) + float(s.height_m or 0.0) for s in (a, b))
            hit = self._overlap[key] = models_overlap(a, b, self._expansion, self._buffer_m,
                                                      top)
        return hit




__all__ = ["NEAR_M", "CreaseClosures"]
