"""What the escape guard did in a run: per UAV, how long its commands were turned from
the planner's (the obstacles left it no escape) or changed to give way to a team-mate,
and when it first turned one. The simulation and the live runtime both keep a
`GuardLog`; the run's metrics.json carries its `summary()` as "escape_guard"
(docs/scenario-extensions.md, `avoidance.escape_guard`), so a run says when the paper's
planner was overridden. `companion check` cannot recompute it (the CSVs do not hold it).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


class GuardLog:
    """Accumulates `Planner.step` infos ("escape_guard", "guard_gave_way")."""

    def __init__(self, ids: Sequence[str]) -> None:
        self._turned_s = dict.fromkeys(ids, 0.0)
        self._gave_way_s = dict.fromkeys(ids, 0.0)
        self._first_t_s: dict[str, float | None] = dict.fromkeys(ids, None)

    def note(self, info: Mapping[str, Any], team: Sequence[str], t_s: float,
             dt_s: float) -> None:
        """One planned step of `team` (the ids of the step's rows, in order) at mission
        time t_s whose commands held for dt_s; a step without the guard's keys is
        ignored (no static obstacle to judge)."""
        if "escape_guard" not in info:
            return
        turned = np.asarray(info["escape_guard"], dtype=bool)
        gave = np.asarray(info.get("guard_gave_way", np.zeros_like(turned)), dtype=bool)
        for i, uid in enumerate(team):
            if uid not in self._turned_s:
                continue
            if turned[i]:
                self._turned_s[uid] += dt_s
                if self._first_t_s[uid] is None:
                    self._first_t_s[uid] = float(t_s)
            if gave[i]:
                self._gave_way_s[uid] += dt_s

    def summary(self) -> dict[str, dict[str, float | None]]:
        """Per UAV: "turned_s", "gave_way_s" (mission seconds) and "first_turned_t_s"."""
        return {uid: {"turned_s": round(self._turned_s[uid], 6),
                      "gave_way_s": round(self._gave_way_s[uid], 6),
                      "first_turned_t_s": (None if self._first_t_s[uid] is None
                                           else round(self._first_t_s[uid], 3))}
                for uid in self._turned_s}


def guard_line(activity: Mapping[str, Mapping[str, Any]]) -> str:
    """One line for the terminal summary."""
    acted = {u: a for u, a in activity.items() if a["turned_s"] or a["gave_way_s"]}
    if not acted:
        return "escape guard: on, never changed a command"
    parts = []
    for uid, a in acted.items():
        s = f"{uid} turned {a['turned_s']:.1f} s"
        if a["first_turned_t_s"] is not None:
            s += f" (first at t = {a['first_turned_t_s']:g} s)"
        parts.append(s + f", gave way {a['gave_way_s']:.1f} s")
    return "escape guard: " + "; ".join(parts)
