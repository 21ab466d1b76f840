"""Inner guidance laws of the emulated autopilot: ENU velocity commands, pure functions.

Hold a point (multirotor), loiter a circle (fixed-wing; the LGVF field of eq. (7) with
h term replaced by an altitude P-loop, so |u_xy| = v and the circle is flown
counter-clockwise), go to a point, climb/descend to an altitude. All in the mission ENU
frame, metres and m/s.
"""

from __future__ import annotations

import math


def altitude_rate(z_m: float, z_target_m: float, vz_max_mps: float, gain: float = 0.5) -> float:
    """Vertical speed (up) that brings z to z_target, saturated at vz_max."""
    vz = gain * (z_target_m - z_m)
    return max(-vz_max_mps, min(vz_max_mps, vz))


def goto_velocity(x_m: float, y_m: float, tx_m: float, ty_m: float, speed_mps: float,
                  gain: float = 0.5) -> tuple[float, float]:
    """Horizontal velocity toward (tx, ty), slowing near it (multirotor position hold)."""
    dx, dy = tx_m - x_m, ty_m - y_m
    d = math.hypot(dx, dy)
    if d < 1e-6:
        return (0.0, 0.0)
    v = min(speed_mps, gain * d)
    return (v * dx / d, v * dy / d)


def loiter_velocity(x_m: float, y_m: float, cx_m: float, cy_m: float, radius_m: float,
                    speed_mps: float, psi_rad: float) -> tuple[float, float]:
    """LGVF circle field (eq. (7)): converges onto the circle, counter-clockwise, |u| = v."""
    xr, yr = x_m - cx_m, y_m - cy_m
    r = math.hypot(xr, yr)
    if r < 1e-3:
        return (speed_mps * math.cos(psi_rad), speed_mps * math.sin(psi_rad))
    rr, r2 = radius_m * radius_m, r * r
    k = speed_mps / (r * (r2 + rr))
    return (k * (-xr * (r2 - rr) - 2.0 * r * radius_m * yr),
            k * (-yr * (r2 - rr) + 2.0 * r * radius_m * xr))


def loiter_radius_m(param_radius_m: float, speed_mps: float, omega_max_rad_s: float) -> float:
    """A loiter radius the airframe can fly: at least 1.2 v / omega_max."""
    return max(param_radius_m, 1.2 * speed_mps / omega_max_rad_s)
