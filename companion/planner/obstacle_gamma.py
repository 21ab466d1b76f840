"""Γ of eq. (5) and its gradient and unit normal for an `ObstacleField`: `gamma`,
`gamma_gradient`, `gamma_normal` and `_gamma_normal_at` (the same at other centres, for
the planner's per-step geometry and the rollouts). Log-space powers, each term capped, so
every value is finite; the loops are the compiled `kernels.gamma_normal`. Re-exported by
`companion.planner.obstacles`, which owns the models (docs/iifds.md).
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner import kernels as _k

if TYPE_CHECKING:
    from companion.planner.obstacles import ObstacleField

GAMMA_MAX = _k.GAMMA_MAX
_LOG_TERM_MAX = _k.LOG_TERM_MAX  # each of the 3 terms stays ≤ GAMMA_MAX / 3
_TINY = _k.TINY  # log argument floor: |d/a| = 0 → term exp(2p·log 1e-300) = 0


def _terms(field_: ObstacleField, points_m: ArrayLike, center_m: Any = None):
    p = np.asarray(points_m, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points_m must have shape (..., 3), got {p.shape}")
    d = p[..., None, :] - (field_.center_m if center_m is None else center_m)  # (..., W, 3)
    log_r = np.log(np.maximum(np.abs(d) / field_.axes_m, _TINY))
    # one-sided z term (cone): 0 below the centre
    keep_z = ~(field_.half_space & (d[..., 2] < 0.0)) if field_._any_half_space else None
    return d, log_r, keep_z


def gamma(field_: ObstacleField, points_m: ArrayLike) -> NDArray[np.float64]:
    """Γ of eq. (5) for every point and obstacle: (..., 3) → (..., W), in [0, GAMMA_MAX]."""
    return np.minimum(_gamma_normal_at(field_, field_.center_m, points_m)[0], GAMMA_MAX)


def gamma_gradient(
    field_: ObstacleField, points_m: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(Γ (..., W), ∇Γ (..., W, 3)) at `points_m` (..., 3); both finite, ∇Γ = 0 at the centre.

    ∂Γ/∂x = sign(d)·(2p/a)·|d/a|^{2p−1}, each component capped at ~GAMMA_MAX/3.
    """
    d, log_r, keep_z = _terms(field_, points_m)
    grad = np.exp(np.minimum(field_._grad_log_scale + field_._two_p_minus_1 * log_r,
                             _LOG_TERM_MAX))
    grad *= np.sign(d)
    if keep_z is not None:
        grad[..., 2] *= keep_z
    return gamma(field_, points_m), grad


def gamma_normal(
    field_: ObstacleField, points_m: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(Γ (..., W), n̂ (..., W, 3)): Γ and the unit outward normal ∇Γ/‖∇Γ‖.

    The direction is exact for any magnitude of ∇Γ (normalised in log space, so no
    component saturates); n̂ = 0 where ∇Γ = 0 (the centre).
    """
    return _gamma_normal_at(field_, field_.center_m, points_m)


def _gamma_normal_at(
    field_: ObstacleField, center_m: NDArray[np.float64], points_m: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """`gamma_normal` of field_'s models placed at center_m (..., W, 3) (= field_.moved
    without building a field; for the planner's per-step real + virtual geometry).
    The loops are `kernels.gamma_normal` (each term ≤ GAMMA_MAX/3, so Γ needs no clamp)."""
    p = np.asarray(points_m, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points_m must have shape (..., 3), got {p.shape}")
    c = np.asarray(center_m, dtype=np.float64)
    w = field_.size
    if c.ndim == 2:
        lead = p.shape[:-1]
        cen = c[None]
        pts = p.reshape(-1, 3)
    else:
        lead = p.shape[:-1] if p.shape[:-1] == c.shape[:-2] else np.broadcast_shapes(
            p.shape[:-1], c.shape[:-2])
        pts = (p if p.shape[:-1] == lead else np.broadcast_to(p, lead + (3,))).reshape(-1, 3)
        cen = (c if c.shape[:-2] == lead else np.broadcast_to(c, lead + (w, 3))).reshape(
            -1, w, 3)
    gam = np.empty(lead + (w,))
    n_hat = np.empty(lead + (w, 3))
    if w == 0 or gam.size == 0:
        return gam, n_hat
    _k.gamma_normal(pts, cen, field_.axes_m, field_._two_p, field_._two_p_minus_1,
                    field_._grad_log_scale, field_.half_space, gam.reshape(-1, w),
                    n_hat.reshape(-1, w, 3))
    return gam, n_hat

