"""Eq. (3) of the paper: the flyability limits, as a safety filter and as a sample check.

Owns `FlightLimits` (the limits in SI units), `limit_velocity` (the pure filter between
the guidance field and the vehicle: it bends a desired ENU velocity into one that a
vehicle flying `v_prev` can fly over the next `dt_s`) and `check_sample` (the eq. (3)
violations of a sampled trajectory). Metrics, tests and the filter share these
definitions:

- heading ψ = atan2(v_y, v_x); |wrap(ψ_{k+1} − ψ_k)| ≤ ω_max · ΔT;
- flight-path angle γ = atan2(v_z, ‖v_xy‖) (on samples: atan2(Δz, ‖Δxy‖)) in
  [γ_min, γ_max];
- horizontal speed ‖v_xy‖ in [v_min, v_max] (the paper's bounds are on v = V cos γ); the
  filter flies a turn the rate limit cuts short slower (`limit_velocity`);
- altitude z in [h_min, h_max]: no commanded v_z that leaves the band within dt_s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner import kernels as _k
from companion.planner import kernels_team as _kt

FloatArray = NDArray[np.float64]

# Below this horizontal speed (m/s) a velocity has no meaningful heading.
_HEADING_EPS_MPS = _k.HEADING_EPS_MPS


@dataclass(frozen=True)
class FlightLimits:
    """Eq. (3) limits in SI units (angles in radians)."""

    v_min_mps: float = 30.0
    v_max_mps: float = 70.0
    omega_max_rad_s: float = math.radians(30.0)
    gamma_min_rad: float = math.radians(-30.0)
    gamma_max_rad: float = math.radians(30.0)
    h_min_m: float = 200.0
    h_max_m: float = 3000.0

    def __post_init__(self) -> None:
        if not 0 <= self.v_min_mps <= self.v_max_mps:
            raise ValueError(f"FlightLimits: need 0 ≤ v_min_mps ≤ v_max_mps, got "
                             f"{self.v_min_mps}, {self.v_max_mps}")
        if not self.omega_max_rad_s > 0:
            raise ValueError(f"FlightLimits.omega_max_rad_s must be > 0, got "
                             f"{self.omega_max_rad_s}")
        if not -math.pi / 2 < self.gamma_min_rad <= 0 <= self.gamma_max_rad < math.pi / 2:
            raise ValueError(f"FlightLimits: need −π/2 < gamma_min_rad ≤ 0 ≤ gamma_max_rad "
                             f"< π/2, got {self.gamma_min_rad}, {self.gamma_max_rad}")
        if not self.h_min_m < self.h_max_m:
            raise ValueError(f"FlightLimits: need h_min_m < h_max_m, got "
                             f"{self.h_min_m}, {self.h_max_m}")

    @classmethod
    def from_scenario_limits(cls, lim: Any) -> FlightLimits:
        """From a scenario `Limits` (degrees, as in the TOML file)."""
        return cls(v_min_mps=float(lim.v_min_mps), v_max_mps=float(lim.v_max_mps),
                   omega_max_rad_s=math.radians(lim.omega_max_dps),
                   gamma_min_rad=math.radians(lim.gamma_min_deg),
                   gamma_max_rad=math.radians(lim.gamma_max_deg),
                   h_min_m=float(lim.h_min_m), h_max_m=float(lim.h_max_m))


def wrap_angle(angle_rad: ArrayLike) -> FloatArray:
    """Wrap to [−π, π)."""
    return np.mod(np.asarray(angle_rad, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi


def limit_velocity(v_prev_mps: ArrayLike, v_des_mps: ArrayLike, dt_s: float,
                   limits: FlightLimits, z_m: ArrayLike) -> FloatArray:
    """The eq. (3) safety filter: the flyable velocity nearest in spirit to `v_des_mps`.

    v_prev_mps, v_des_mps: (..., 3) ENU velocities (now / wanted); z_m: (...) altitude
    now; dt_s > 0 the time until the next command. Returns (..., 3), always finite, with
    |wrap(ψ_out − ψ_prev)| ≤ ω_max·dt_s (no constraint when v_prev has no horizontal
    speed), ‖v_xy‖ in [v_min, v_max], γ in [γ_min, γ_max], and z + v_z·dt_s inside
    [h_min, h_max] whenever z is (when z is outside the band, v_z heads back at the
    steepest γ allowed).

    Order: heading first (turn toward ψ_des by at most ω_max·dt; a 180° reversal turns
    clockwise, the sign of wrap(π) = −π), then horizontal speed, then v_z.
    **[decision]** The horizontal speed is ‖v_des,xy‖ cos(ψ_des − ψ_out) clipped to
    [v_min, v_max]: the desired velocity projected on the heading that can be reached, so
    a turn within the rate limit keeps its speed and one cut short is flown slower (a
    reversal at v_min: the least distance flown the wrong way; docs/planner.md, "Turns at
    the rate limit"). A desired
    vector with no horizontal part keeps the previous heading; a non-finite desired
    vector holds v_prev (then filtered); a non-finite v_prev counts as zero.
    """
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f"limit_velocity: dt_s must be a finite number > 0, got {dt_s!r}")
    v_prev = np.asarray(v_prev_mps, dtype=np.float64)
    v_des = np.asarray(v_des_mps, dtype=np.float64)
    z = np.asarray(z_m, dtype=np.float64)
    if v_prev.shape[-1:] != (3,) or v_des.shape[-1:] != (3,):
        raise ValueError(f"limit_velocity: velocities must have shape (..., 3), got "
                         f"{v_prev.shape} and {v_des.shape}")
    v_prev = np.where(np.isfinite(v_prev).all(axis=-1, keepdims=True), v_prev, 0.0)
    v_des = np.where(np.isfinite(v_des).all(axis=-1, keepdims=True), v_des, v_prev)
    z = np.where(np.isfinite(z), z, 0.5 * (limits.h_min_m + limits.h_max_m))
    return _limit_finite(v_prev, v_des, dt_s, limits, z)


def _limit_finite(v_prev: FloatArray, v_des: FloatArray, dt_s: float, limits: FlightLimits,
                  z: FloatArray) -> FloatArray:
    """`limit_velocity` for inputs known to be finite arrays (the planner's: validated
    snapshot, finite guidance field) and dt_s > 0. The loop is `kernels_team.limit`:

    heading turned toward ψ_des by ≤ ω_max·dt (wrap(Δψ) = mod(Δψ + π, 2π) − π), then the
    nearest flyable speed on the reachable heading, ‖ū_xy‖ cos(what is left of the turn),
    so a turn the rate limit cuts short is flown slower (tighter, less distance the wrong
    way), a reversal at v_min (docs/planner.md, "Turns at the rate limit"); then the
    altitude band (h − z)/dt, then γ (which wins when z is already outside the band)."""
    if v_prev.shape == v_des.shape and v_prev.ndim == 2 and np.shape(z) == v_prev.shape[:1]:
        out = np.empty(v_prev.shape)          # the planner's (N, 3): no broadcasting
        _kt.limit(v_prev, v_des, z, float(dt_s), limits.v_min_mps, limits.v_max_mps,
                 limits.omega_max_rad_s, math.tan(limits.gamma_min_rad),
                 math.tan(limits.gamma_max_rad), limits.h_min_m, limits.h_max_m, out)
        return out
    lead = np.broadcast_shapes(v_prev.shape[:-1], v_des.shape[:-1], np.shape(z))
    out = np.empty(lead + (3,))
    if out.size == 0:
        return out
    vp = v_prev if v_prev.shape[:-1] == lead else np.broadcast_to(v_prev, lead + (3,))
    vd = v_des if v_des.shape[:-1] == lead else np.broadcast_to(v_des, lead + (3,))
    zz = np.asarray(z, dtype=np.float64)
    zz = zz if zz.shape == lead else np.broadcast_to(zz, lead)
    _kt.limit(vp.reshape(-1, 3), vd.reshape(-1, 3), zz.reshape(-1), float(dt_s),
             limits.v_min_mps, limits.v_max_mps, limits.omega_max_rad_s,
             math.tan(limits.gamma_min_rad), math.tan(limits.gamma_max_rad),
             limits.h_min_m, limits.h_max_m, out.reshape(-1, 3))
    return out


@dataclass(frozen=True)
class SampleCheck:
    """Eq. (3) on a sampled path of K positions (arrays over the leading axes (...)).

    Values: turn_rad (..., K−2) wrapped heading change between consecutive segments;
    gamma_rad (..., K−1) = atan2(Δz, ‖Δxy‖); speed_mps (..., K−1) = ‖Δxy‖ / dt;
    z_m (..., K). Each *_excess is how far the limit is exceeded (0 when within).
    """

    turn_rad: FloatArray
    gamma_rad: FloatArray
    speed_mps: FloatArray
    z_m: FloatArray
    turn_excess_rad: FloatArray
    gamma_excess_rad: FloatArray
    speed_excess_mps: FloatArray
    altitude_excess_m: FloatArray

    def violations(self, tol: float = 1e-6) -> dict[str, int]:
        """Number of samples beyond each limit by more than `tol` (in that limit's unit)."""
        return {"turn": int(np.count_nonzero(self.turn_excess_rad > tol)),
                "gamma": int(np.count_nonzero(self.gamma_excess_rad > tol)),
                "speed": int(np.count_nonzero(self.speed_excess_mps > tol)),
                "altitude": int(np.count_nonzero(self.altitude_excess_m > tol))}

    def feasible(self, tol: float = 1e-6) -> bool:
        return not any(self.violations(tol).values())


def check_sample(positions_m: ArrayLike, dt_s: float, limits: FlightLimits) -> SampleCheck:
    """Eq. (3) violations of a path sampled every dt_s: positions_m (..., K, 3), K ≥ 1."""
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f"check_sample: dt_s must be a finite number > 0, got {dt_s!r}")
    p = np.asarray(positions_m, dtype=np.float64)
    if p.ndim < 2 or p.shape[-1] != 3 or p.shape[-2] < 1:
        raise ValueError(f"check_sample: positions_m must have shape (..., K ≥ 1, 3), "
                         f"got {p.shape}")
    d = np.diff(p, axis=-2)
    dxy = np.hypot(d[..., 0], d[..., 1])
    psi = np.arctan2(d[..., 1], d[..., 0])
    turn = wrap_angle(np.diff(psi, axis=-1))
    gamma = np.arctan2(d[..., 2], dxy)
    speed = dxy / dt_s
    z = p[..., 2]
    zero = 0.0
    return SampleCheck(
        turn_rad=turn, gamma_rad=gamma, speed_mps=speed, z_m=z,
        turn_excess_rad=np.maximum(np.abs(turn) - limits.omega_max_rad_s * dt_s, zero),
        gamma_excess_rad=np.maximum.reduce([gamma - limits.gamma_max_rad,
                                            limits.gamma_min_rad - gamma,
                                            np.zeros_like(gamma)]),
        speed_excess_mps=np.maximum.reduce([speed - limits.v_max_mps,
                                            limits.v_min_mps - speed,
                                            np.zeros_like(speed)]),
        altitude_excess_m=np.maximum.reduce([z - limits.h_max_m, limits.h_min_m - z,
                                             np.zeros_like(z)]),
    )
