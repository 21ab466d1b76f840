"""Compiled least true-surface distance over static obstacles (numba; see `kernels`).

Owns `min_distance` (the kernel) and `static_min_distance_m`, the escape guard's
distance from many sample points to the nearest of its near static obstacles, with
`escape_best` (the lagged escapes' turns scored), `lagged_law` (the lagged vehicle
model's Euler steps, escape_lagged.py), `bent_heads` (its bent runs' headings,
escape_lagged_bent.py) and `flee_steps` (the live flees', escape_flee.py): the same exact
formulas as companion.geometry for spheres, boxes and vertical cylinders (tested
against it), fused into one loop over points × obstacles with no temporaries. The lagged
escapes of escape_lagged.py sample tens of thousands of points per guarded UAV and step;
in numpy (`geometry.signed_distance_m` per obstacle) that took 150 ms for a 5-UAV team
beside world 59's field, more than a live tick. Other shapes (cone, superquadric) are
left to geometry (the caller falls back); a moving obstacle is computed here only by a
caller that shifts the points by its motion (`pack(..., frozen=True)`: the live guard's
flees). Same rules as `kernels`: explicit any-layout signatures, no fastmath, pure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planner.kernel_build import lazy, registrar

_PENDING: list = []
_NAMES: set[str] = set()
_LOADED = False
_kernel = registrar(_PENDING, _NAMES)
_F8: Any = None
_B1: Any = None
_I8: Any = None
_ro: Any = None
_rw: Any = None
_void: Any = None

#: a point is skipped only when its Lipschitz bound beats the running minimum by this (m):
#: rounding cannot make a skip change the result
_SKIP_EPS_M = 1e-6
#: the shapes the kernel computes, by code
SHAPES = {"sphere": 0, "box": 1, "cylinder": 2}


_load, __getattr__ = lazy(globals(), _PENDING, _NAMES)


@_kernel(lambda: _F8(_F8, _F8, _F8, _ro(1, _I8), _ro(2), _ro(2)))
def point_distance(x, y, z, kind, ref, dims):  # pragma: no cover - compiled
    """The least signed distance of the point (x, y, z) to the true surfaces of the
    obstacles kind[w] 0 sphere (ref centre, dims[w, 0] radius), 1 box (ref centre, dims
    half sizes), 2 cylinder (ref base point, dims[w, 0] radius, dims[w, 1] height)."""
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
    return best


@_kernel(lambda: _void(_ro(2), _ro(1, _I8), _ro(2), _ro(2), _rw(1)))
def min_distance(points, kind, ref, dims, out):  # pragma: no cover - compiled
    """out[p] = `point_distance` of points[p] (P, 3)."""
    for p in range(points.shape[0]):
        out[p] = point_distance(points[p, 0], points[p, 1], points[p, 2], kind, ref, dims)


@_kernel(lambda: _void(_ro(1, _I8), _ro(1, _I8), _ro(3), _ro(2), _ro(3), _ro(3), _ro(2),
                       _ro(1), _ro(2), _ro(1), _ro(1), _ro(1), _ro(2), _ro(2), _ro(2), _F8,
                       _F8, _F8, _B1, _ro(1), _ro(1), _ro(1, _I8), _ro(2), _ro(2), _rw(1)))
def escape_best(cs, m, line, ds, cos_hd, sin_hd, tan_turn, psi1, spd, lo_z, hi_z, lip,
                prefix, turned, z_scale, omega, hs, thr, skip_short, circ_cos, circ_sin,
                kind, ref, dims, best):  # pragma: no cover - compiled
    """best[c] = max(best[c], the lagged escapes' scores) for the candidates cs and the
    turn starts at straight samples m (escape_lagged._turn_scores, the same samples in
    the same order): per escape (c, j, side), min(prefix[c, m_j], the least distance less
    lip[c] over the turn's L spiral samples and the circle after them) − thr. The turn
    from sample m_j starts turned[c, m_j] (rad) off psi1[c] (its spiral's headings
    cos_hd, sin_hd rotated by it) with its climb scaled by z_scale[c, m_j]: 0 and 1 on a
    straight, the heading and the levelling reached on a bent escape
    (escape_lagged_bent.py). An escape is left as soon as its running minimum is no
    more than best[c] (it cannot raise the maximum: the result is the same as scoring
    it in full), so one whose straight already came nearer than best[c] + thr is not
    scored at all; with skip_short, neither is one (j > 0) whose straight came nearer
    than thr (a candidate with no viable escape is then scored on turning at once
    alone). Points that cannot
    lower an escape's minimum (by the Lipschitz bound from the last point computed) are
    not computed."""
    n_turn = tan_turn.shape[1]
    n_circ = circ_cos.shape[0]
    for ci in range(cs.shape[0]):
        c = cs[ci]
        for jj in range(m.shape[0]):
            jm = m[jj]
            pm = prefix[c, jm]
            if skip_short and jm > 0 and not pm >= thr:
                continue
            co, so, zk = math.cos(turned[c, jm]), math.sin(turned[c, jm]), z_scale[c, jm]
            for s in range(2):
                sign = 1.0 - 2.0 * s
                run = pm - thr
                if run <= best[c]:
                    continue
                bx, by, bz = line[c, jm, 0], line[c, jm, 1], line[c, jm, 2]
                ax, ay, az = 0.0, 0.0, 0.0
                x, y, z = bx, by, bz
                # the last point whose distance was computed, and that distance: true
                # distances are 1-Lipschitz, so a point q' with D − |q' − q| − lip − thr
                # > run cannot lower run and is not computed (the same minimum)
                ex, ey, ez, de = x, y, z, -math.inf
                for q in range(n_turn):
                    seg = ds[c, jm + q]
                    ax += seg * (cos_hd[s, c, q] * co - sin_hd[s, c, q] * so)
                    ay += seg * (sin_hd[s, c, q] * co + cos_hd[s, c, q] * so)
                    az += seg * tan_turn[c, q] * zk
                    x, y = bx + ax, by + ay
                    z = min(max(bz + az, lo_z[c]), hi_z[c])
                    gap = math.sqrt((x - ex) ** 2 + (y - ey) ** 2 + (z - ez) ** 2)
                    if de - gap - lip[c] - thr > run + _SKIP_EPS_M:
                        continue
                    de = point_distance(x, y, z, kind, ref, dims)
                    ex, ey, ez = x, y, z
                    d = de - lip[c] - thr
                    if d < run:
                        run = d
                        if run <= best[c]:
                            break
                if run <= best[c]:
                    continue
                r = spd[c, jm + n_turn - 1] / omega
                psi_end = psi1[c] + turned[c, jm] + sign * omega * n_turn * hs
                cx = x - sign * r * math.sin(psi_end)
                cy = y + sign * r * math.cos(psi_end)
                for q in range(n_circ):
                    px, py = cx + r * circ_cos[q], cy + r * circ_sin[q]
                    gap = math.sqrt((px - ex) ** 2 + (py - ey) ** 2 + (z - ez) ** 2)
                    if de - gap - lip[c] - thr > run + _SKIP_EPS_M:
                        continue
                    de = point_distance(px, py, z, kind, ref, dims)
                    ex, ey, ez = px, py, z
                    d = de - lip[c] - thr
                    if d < run:
                        run = d
                        if run <= best[c]:
                            break
                if run > best[c]:
                    best[c] = run


@_kernel(lambda: _void(_rw(2), _rw(1), _rw(1), _rw(1), _ro(2), _F8, _I8, _F8, _F8, _F8, _F8,
                       _F8, _F8, _F8, _F8, _F8))
def lagged_law(pos, spd, psi, gam, cmd, h, steps, v_min, v_max, accel, omega, g_lo, g_hi,
               tau_v, tau_psi, k_gam):  # pragma: no cover - compiled
    """`escape_lagged._law_numpy` (the emulator's law: speed, heading and flight-path
    angle lags with their limits, Euler steps of h) for each state c of pos (C, 3), spd,
    psi, gam (C,) under cmd[c] (C, 3), `steps` steps, in place; k_gam = min(1, h / τ_γ)."""
    two_pi = 2.0 * math.pi
    for c in range(cmd.shape[0]):
        cx, cy, cz = cmd[c, 0], cmd[c, 1], cmd[c, 2]
        ch = math.hypot(cx, cy)
        v_cmd = min(max(ch, v_min), v_max)
        psi_cmd = math.atan2(cy, cx) if ch > 1e-6 else psi[c]
        s, p, g = spd[c], psi[c], gam[c]
        x, y, z = pos[c, 0], pos[c, 1], pos[c, 2]
        for _ in range(steps):
            s = min(max(s + min(max((v_cmd - s) / tau_v, -accel), accel) * h, v_min), v_max)
            e = (psi_cmd - p + math.pi) % two_pi - math.pi
            p = (p + min(max(e / tau_psi, -omega), omega) * h + math.pi) % two_pi - math.pi
            gc = min(max(math.atan2(cz, max(s, 1e-6)), g_lo), g_hi)
            g = min(max(g + (gc - g) * k_gam, g_lo), g_hi)
            x += s * math.cos(p) * h
            y += s * math.sin(p) * h
            z += s * math.tan(g) * h
        spd[c], psi[c], gam[c] = s, p, g
        pos[c, 0], pos[c, 1], pos[c, 2] = x, y, z


@_kernel(lambda: _void(_rw(4), _ro(2), _ro(2), _ro(2), _ro(2), _F8, _F8, _F8, _F8, _F8,
                       _F8))
def flee_steps(pts, head, v, sign, left, w_h, h, v_min, v_max, accel,
               tau):  # pragma: no cover - compiled
    """The live flees' Euler steps (escape_flee._flee_steps_numpy, per flee): from
    pts[c, j, 0] at heading head[c, j] and speed v[c, j], turn by sign[c, j] at w_h per
    step until left[c, j] is turned, slowing towards v_min meanwhile, then straight on
    towards v_max (speed lag tau, |dv/dt| ≤ accel); pts[c, j, k, :2] for k ≥ 1, in
    place (midpoint speed and heading per step)."""
    for c in range(pts.shape[0]):
        for j in range(pts.shape[1]):
            hd, sp, lf, sg = head[c, j], v[c, j], left[c, j], sign[c, j]
            x, y = pts[c, j, 0, 0], pts[c, j, 0, 1]
            for k in range(1, pts.shape[2]):
                turn = min(lf, w_h)
                goal = v_min if lf > 0.0 else v_max
                v_new = min(max(sp + min(max((goal - sp) / tau, -accel), accel) * h, v_min),
                            v_max)
                mid_v, mid_head = 0.5 * (sp + v_new), hd + 0.5 * sg * turn
                x += mid_v * math.cos(mid_head) * h
                y += mid_v * math.sin(mid_head) * h
                hd += sg * turn
                lf -= turn
                sp = v_new
                pts[c, j, k, 0] = x
                pts[c, j, k, 1] = y


@_kernel(lambda: _void(_F8, _ro(1), _ro(1), _I8, _I8, _F8, _F8, _F8, _rw(3)))
def bent_heads(psi0, cmd, step_rad, steps, n_ticks, h, tau_psi, omega,
               heads):  # pragma: no cover - compiled
    """The heading of a bent run at each Euler step (escape_lagged_bent.py), per
    candidate c and bend b, in place in heads (C, B, (n_ticks + 1) · steps + 1): from
    psi0 (the heading when the candidate takes effect), the candidate's tick under the
    absolute heading command cmd[c], then n_ticks ticks, the k-th commanded cmd[c] +
    k · step_rad[b] (a heading ramp). The heading law of `lagged_law` (rate
    (ψ_cmd − ψ)/τ_ψ within ±ω_max)."""
    two_pi = 2.0 * math.pi
    for c in range(heads.shape[0]):
        for b in range(heads.shape[1]):
            p = psi0
            heads[c, b, 0] = p
            for k in range(n_ticks + 1):
                target = cmd[c] + k * step_rad[b]
                for q in range(k * steps, (k + 1) * steps):
                    e = (target - p + math.pi) % two_pi - math.pi
                    p = p + min(max(e / tau_psi, -omega), omega) * h
                    heads[c, b, q + 1] = p


@dataclass(frozen=True, slots=True)
class StaticField:
    """Static obstacles packed for the kernels (`pack`): shape codes, reference points,
    dimensions."""

    kind: NDArray[np.int64]
    ref: NDArray[np.float64]
    dims: NDArray[np.float64]


def pack(obstacles: Sequence[Any], frozen: bool = False) -> StaticField | None:
    """The obstacles as a `StaticField`, or None unless `compiled(obstacles)` (frozen:
    where they are now, their velocity ignored: the caller shifts the points)."""
    if not (compiled(obstacles) or frozen and all(o.shape in SHAPES for o in obstacles)):
        return None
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
    return StaticField(kind, ref, dims)


def compiled(obstacles: Sequence[Any]) -> bool:
    """Whether every obstacle is static and of a shape the kernel computes."""
    return all(o.shape in SHAPES and not np.any(o.velocity_mps) for o in obstacles)


def static_min_distance_m(obstacles: Sequence[Any] | StaticField,
                          points_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """min over `obstacles` (static; `compiled(obstacles)`, or packed) of the signed
    true-surface distance (m) of points (..., 3); +inf with no obstacle."""
    field = obstacles if isinstance(obstacles, StaticField) else pack(obstacles)
    if field is None:
        raise ValueError("static_min_distance_m: only static spheres, boxes and cylinders")
    pts = np.ascontiguousarray(points_m, dtype=np.float64).reshape(-1, 3)
    out = np.empty(pts.shape[0])
    kernel("min_distance")(pts, field.kind, field.ref, field.dims, out)
    return out.reshape(np.shape(points_m)[:-1])


def kernel(name: str) -> Any:
    """The compiled kernel `name` (compiled or loaded from the cache on first use)."""
    _load()
    return globals()[name]
