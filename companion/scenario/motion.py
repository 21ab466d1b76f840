"""How a target or obstacle moves: a constant point, three expressions in t, or waypoints.

`Motion` is one frozen value with a `kind` ("constant" | "expressions" | "waypoints") and
the `source` it was written as (so it can be written back to TOML and compared).
Positions and velocities are ENU metres and m/s, vectorised over numpy arrays of t:
`position_m(t)` has shape t.shape + (3,). Expression velocities are the exact symbolic
derivative; waypoint paths are piecewise linear (the first/last point is held outside
the time range) with a piecewise-constant velocity (zero outside the range; at a
waypoint time the velocity of the segment that starts there).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.scenario import expr


@dataclass(frozen=True)
class Motion:
    """A position as a function of time; compare/hash by `kind` and `source`."""

    kind: str
    source: tuple[Any, ...]
    _trees: tuple[Any, ...] = field(default=(), compare=False, repr=False)
    _dtrees: tuple[Any, ...] = field(default=(), compare=False, repr=False)

    # -- constructors ------------------------------------------------------------------
    @classmethod
    def constant(cls, xyz: tuple[float, float, float]) -> Motion:
        return cls("constant", tuple(float(v) for v in xyz))

    @classmethod
    def expressions(cls, texts: tuple[str, str, str]) -> Motion:
        """Parse three expressions (raises expr.ExpressionError with the column)."""
        trees = tuple(expr.parse(s) for s in texts)
        dtrees = tuple(expr.derivative(n) for n in trees)
        return cls("expressions", tuple(texts), trees, dtrees)

    @classmethod
    def waypoints(cls, rows: tuple[tuple[float, float, float, float], ...]) -> Motion:
        """Rows (t, x, y, z) with strictly increasing t (the loader checks)."""
        return cls("waypoints", tuple(tuple(float(v) for v in r) for r in rows))

    # -- queries -----------------------------------------------------------------------
    @property
    def is_static(self) -> bool:
        if self.kind == "constant":
            return True
        if self.kind == "expressions":
            return not any(expr.uses_t(n) for n in self._trees)
        pts = np.asarray(self.source)[:, 1:]
        return bool(np.all(pts == pts[0]))

    def position_m(self, t: float | np.ndarray) -> np.ndarray:
        """Position (ENU m) at times t: shape t.shape + (3,)."""
        t_arr = np.asarray(t, dtype=np.float64)
        if self.kind == "constant":
            return np.broadcast_to(np.asarray(self.source), t_arr.shape + (3,)).copy()
        if self.kind == "expressions":
            return np.stack([expr.evaluate(n, t_arr) for n in self._trees], axis=-1)
        rows = np.asarray(self.source)
        return np.stack([np.interp(t_arr, rows[:, 0], rows[:, k]) for k in (1, 2, 3)], axis=-1)

    def velocity_mps(self, t: float | np.ndarray) -> np.ndarray:
        """Velocity (ENU m/s) at times t: shape t.shape + (3,)."""
        t_arr = np.asarray(t, dtype=np.float64)
        if self.kind == "constant":
            return np.zeros(t_arr.shape + (3,))
        if self.kind == "expressions":
            return np.stack([expr.evaluate(n, t_arr) for n in self._dtrees], axis=-1)
        rows = np.asarray(self.source)
        if len(rows) < 2:
            return np.zeros(t_arr.shape + (3,))
        seg_v = np.diff(rows[:, 1:], axis=0) / np.diff(rows[:, 0])[:, None]  # (K-1, 3)
        idx = np.searchsorted(rows[:, 0], t_arr, side="right") - 1
        inside = (idx >= 0) & (idx < len(rows) - 1)
        out = seg_v[np.clip(idx, 0, len(seg_v) - 1)]
        return np.where(inside[..., None], out, 0.0)

    def to_toml_value(self) -> Any:
        """The value to write back (a list of 3 numbers/strings, or of waypoint rows)."""
        if self.kind == "waypoints":
            return [list(r) for r in self.source]
        return list(self.source)
