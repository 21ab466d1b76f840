"""Compiled least true-surface distance over static obstacles (numba; see `kernels`).

Owns `min_distance` (the kernel) and `static_min_distance_m`, the escape guard's
distance from many sample points to the nearest of its near static obstacles: the same
exact formulas as companion.geometry for spheres, boxes and vertical cylinders (tested
against it), fused into one loop over points × obstacles with no temporaries. The lagged
escapes of escape_lagged.py sample tens of thousands of points per guarded UAV and step;
in numpy (`geometry.signed_distance_m` per obstacle) that took 150 ms for a 5-UAV team
beside world 59's field, more than a live tick. Other shapes (cone, superquadric) and
moving obstacles are left to geometry (the caller falls back). Same rules as `kernels`:
explicit any-layout signatures, no fastmath, pure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planner import kernels as _kk

_PENDING: list = []
_NAMES: set[str] = set()
_LOADED = False
_kernel = _kk._registrar(_PENDING, _NAMES)
_F8: Any = None
_B1: Any = None
_I8: Any = None
_ro: Any = None
_rw: Any = None
_void: Any = None

#: the shapes the kernel computes, by code
SHAPES = {"sphere": 0, "box": 1, "cylinder": 2}


def _load() -> None:
    """Compile (or load from the cache) the kernel here, once."""
    global _LOADED
    if _LOADED:
        return
    _kk._types(globals())
    _kk._compile(globals(), _PENDING)
    _LOADED = True


def __getattr__(name: str) -> object:
    if name in _NAMES and not _LOADED:
        _load()
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@_kernel(lambda: _void(_ro(2), _ro(1, _I8), _ro(2), _ro(2), _rw(1)))
def min_distance(points, kind, ref, dims, out):  # pragma: no cover - compiled
    """out[p] = min over obstacles w of the signed distance of points[p] (P, 3) to w's
    true surface: kind[w] 0 sphere (ref centre, dims[w, 0] radius), 1 box (ref centre,
    dims half sizes), 2 cylinder (ref base point, dims[w, 0] radius, dims[w, 1] height)."""
    for p in range(points.shape[0]):
        x, y, z = points[p, 0], points[p, 1], points[p, 2]
        best = math.inf
        for w in range(kind.shape[0]):
            dx, dy, dz = x - ref[w, 0], y - ref[w, 1], z - ref[w, 2]
            k = kind[w]
            if k == 0:
                d = math.sqrt(dx * dx + dy * dy + dz * dz) - dims[w, 0]
            elif k == 1:
                qx = abs(dx) - dims[w, 0]
                qy = abs(dy) - dims[w, 1]
                qz = abs(dz) - dims[w, 2]
                ox, oy, oz = max(qx, 0.0), max(qy, 0.0), max(qz, 0.0)
                d = math.sqrt(ox * ox + oy * oy + oz * oz) + min(max(qx, max(qy, qz)), 0.0)
            else:
                qr = math.hypot(dx, dy) - dims[w, 0]
                qh = max(-dz, dz - dims[w, 1])
                orr, oh = max(qr, 0.0), max(qh, 0.0)
                d = math.sqrt(orr * orr + oh * oh) + min(max(qr, qh), 0.0)
            if d < best:
                best = d
        out[p] = best


def compiled(obstacles: Sequence[Any]) -> bool:
    """Whether every obstacle is static and of a shape the kernel computes."""
    return all(o.shape in SHAPES and not np.any(o.velocity_mps) for o in obstacles)


def static_min_distance_m(obstacles: Sequence[Any], points_m: NDArray[np.float64]
                          ) -> NDArray[np.float64]:
    """min over `obstacles` (static; `compiled(obstacles)`) of the signed true-surface
    distance (m) of points (..., 3); +inf with no obstacle."""
    pts = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 3)
    n = len(obstacles)
    kind = np.empty(n, dtype=np.int64)
    ref = np.empty((n, 3))
    dims = np.zeros((n, 3))
    for w, o in enumerate(obstacles):
        kind[w] = SHAPES[o.shape]
        ref[w] = o.reference_m
        if o.shape == "box":
            dims[w] = o.size_m
        else:
            dims[w, 0] = o.radius_m
            if o.shape == "cylinder":
                dims[w, 1] = o.height_m
    out = np.empty(pts.shape[0])
    _kernel_fn()(pts, kind, ref, dims, out)
    return out.reshape(np.shape(points_m)[:-1])


def _kernel_fn() -> Any:
    _load()
    return globals()["min_distance"]
