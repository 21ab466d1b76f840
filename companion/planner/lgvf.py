"""Lyapunov guidance vector field (section 3.1): standoff tracking of a target.

Owns eqs. (6)–(11): the Lyapunov distance V_d (6), the guidance field u (7) with its
height term, the closed-form V̇_d (8), the moving-target correction α of eqs. (9)/(10),
and the sink fluid of Table 1 (`goal_velocity`, used when tracking.guidance = "goal").

All functions take relative positions rel_m = P − P_t with a leading batch axis
(..., 3), ENU metres, and return ENU velocities in m/s. Nothing here returns NaN:

- r → 0 (directly above the target): eq. (7) written with unit vectors is
  u_xy = v0 [−ê_r (r² − R²) + ê_t 2 r R] / (r² + R²) and u_z = −v0 λ (h² − H²)/(r² + R²);
  at r = 0 the field points radially outward at v0 in an undefined direction. Below
  r < ε we take ê_r along the current heading (`heading_rad`, default +x east) —
  "keep the heading" (NOTES).
- eq. (10) without a positive root (target horizontally at least as fast as the
  commanded speed): **[decision]** fly the target's horizontal velocity direction at
  the commanded speed, α undefined (reported as 0). The planner raises the commanded
  speed to v_max for such a UAV first, so this case only remains for a target faster
  than v_max, which the paper excludes (section 2.3).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner import kernels as _k

FloatArray = NDArray[np.float64]

# Horizontal distance (m) below which the radial direction is taken from the heading.
R_EPS_M = _k.R_EPS_M


def lyapunov_distance(rel_m: ArrayLike, radius_m: float, height_m: float) -> FloatArray:
    """Eq. (6): V_d = ½(r² − R²)² + ½(h² − H²)², shape (...) in m⁴."""
    rel = np.asarray(rel_m, dtype=np.float64)
    r2 = rel[..., 0] ** 2 + rel[..., 1] ** 2
    h2 = rel[..., 2] ** 2
    return 0.5 * (r2 - radius_m**2) ** 2 + 0.5 * (h2 - height_m**2) ** 2


def lyapunov_gradient(rel_m: ArrayLike, radius_m: float, height_m: float) -> FloatArray:
    """∇V_d with respect to the UAV position, (..., 3) in m³."""
    rel = np.asarray(rel_m, dtype=np.float64)
    r2 = rel[..., 0] ** 2 + rel[..., 1] ** 2
    h = rel[..., 2]
    a = 2.0 * (r2 - radius_m**2)
    return np.stack([a * rel[..., 0], a * rel[..., 1], 2.0 * (h * h - height_m**2) * h],
                    axis=-1)


def lyapunov_rate(rel_m: ArrayLike, v0_mps: ArrayLike, radius_m: float, height_m: float,
                  height_gain: float) -> FloatArray:
    """Eq. (8) in closed form (with the factor h the text drops), (...) in m⁴/s.

    dV_d/dt = [−2 r v0 (r² − R²)² − 2 λ v0 h (h² − H²)²] / (r² + R²); ≤ 0 for h ≥ 0.
    """
    rel = np.asarray(rel_m, dtype=np.float64)
    v0 = np.asarray(v0_mps, dtype=np.float64)
    r2 = rel[..., 0] ** 2 + rel[..., 1] ** 2
    r = np.sqrt(r2)
    h = rel[..., 2]
    num = -2.0 * r * v0 * (r2 - radius_m**2) ** 2 \
        - 2.0 * height_gain * v0 * h * (h * h - height_m**2) ** 2
    return num / (r2 + radius_m**2)


def lgvf_velocity(rel_m: ArrayLike, v0_mps: ArrayLike, radius_m: float, height_m: float,
                  height_gain: float, heading_rad: ArrayLike | None = None) -> FloatArray:
    """Eq. (7): the guidance velocity (..., 3) toward the counter-clockwise limit cycle.

    rel_m (..., 3) = P − P_t; v0_mps scalar or (...) (the phase speeds of eq. 15);
    radius_m = R, height_m = H, height_gain = λ. ‖u_xy‖ = v0 everywhere.
    heading_rad (...) is only used directly above the target (r < R_EPS_M).
    """
    rel = np.asarray(rel_m, dtype=np.float64)
    v0 = np.asarray(v0_mps, dtype=np.float64)
    if radius_m <= 0:
        raise ValueError(f"lgvf_velocity: radius_m must be > 0, got {radius_m!r}")
    x, y, h = rel[..., 0], rel[..., 1], rel[..., 2]
    r = np.hypot(x, y)
    near = r < R_EPS_M
    r_safe = np.maximum(r, R_EPS_M)
    ex, ey = x / r_safe, y / r_safe
    if np.any(near):
        psi = np.zeros_like(r) if heading_rad is None else np.broadcast_to(
            np.asarray(heading_rad, dtype=np.float64), r.shape)
        ex = np.where(near, np.cos(psi), ex)
        ey = np.where(near, np.sin(psi), ey)
    big_r2 = radius_m * radius_m
    r2 = r * r
    scale = v0 / (r2 + big_r2)
    radial = -(r2 - big_r2)
    tangential = 2.0 * r * radius_m
    out = np.empty(np.broadcast_shapes(r.shape, scale.shape) + (3,))
    out[..., 0] = scale * (radial * ex - tangential * ey)
    out[..., 1] = scale * (radial * ey + tangential * ex)
    out[..., 2] = -scale * height_gain * (h * h - height_m * height_m)
    return out


def moving_target_velocity(u_mps: ArrayLike, target_vel_mps: ArrayLike,
                           speed_mps: ArrayLike) -> FloatArray:
    """Eqs. (9)/(10): [α u_x, α u_y, u_z] + [u_tx, u_ty, 0] with horizontal speed v_i.

    u_mps (..., 3) the static-target field (7); target_vel_mps (3,) or (..., 3) (only
    its horizontal part is used: the paper's target moves in the horizontal plane);
    speed_mps scalar or (...) the commanded horizontal speed v_i. α is the positive
    root of (u_x² + u_y²) α² + 2 (u_x u_tx + u_y u_ty) α + (u_tx² + u_ty² − v_i²) = 0,
    which is unique when ‖u_t‖ < v_i. Otherwise see the module docstring.
    """
    return moving_target_correction(u_mps, target_vel_mps, speed_mps)[0]


def moving_target_correction(u_mps: ArrayLike, target_vel_mps: ArrayLike,
                             speed_mps: ArrayLike) -> tuple[FloatArray, FloatArray, NDArray]:
    """As `moving_target_velocity`, also returning α (...) and has_root (...) bool."""
    u = np.asarray(u_mps, dtype=np.float64)
    ut = np.asarray(target_vel_mps, dtype=np.float64)
    v = np.asarray(speed_mps, dtype=np.float64)
    ux, uy = u[..., 0], u[..., 1]
    utx, uty = ut[..., 0], ut[..., 1]
    a = ux * ux + uy * uy
    b = ux * utx + uy * uty                      # half of the linear coefficient
    vt2 = utx * utx + uty * uty
    c = vt2 - v * v
    has_root = (c < 0) & (a > 0)
    # c < 0 ⇒ b² − a c > b² ≥ 0 and the '+' root is the unique positive one
    alpha = np.where(has_root, (np.sqrt(np.maximum(b * b - a * c, 0.0)) - b)
                     / np.where(has_root, a, 1.0), 0.0)
    # no root: the target's horizontal direction at the commanded speed
    k = np.where(has_root, 1.0, v / np.sqrt(np.where(vt2 > 0, vt2, np.inf)))
    shape = np.broadcast_shapes(ux.shape, utx.shape, v.shape)
    out = np.empty(shape + (3,))
    out[..., 0] = alpha * ux + k * utx
    out[..., 1] = alpha * uy + k * uty
    out[..., 2] = u[..., 2]
    return out, alpha, has_root


def goal_velocity(rel_m: ArrayLike, v0_mps: ArrayLike) -> FloatArray:
    """Table 1's sink fluid: −v0 (P − P_t)/‖P − P_t‖, (..., 3); zero at the goal."""
    rel = np.asarray(rel_m, dtype=np.float64)
    d = np.linalg.norm(rel, axis=-1, keepdims=True)
    v0 = np.asarray(v0_mps, dtype=np.float64)[..., None]
    return np.where(d > 0, -v0 * rel / np.where(d > 0, d, 1.0), 0.0)
