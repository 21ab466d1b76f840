"""Target (and threat) state filter of section 2.3: filterpy Kalman filters over ENU.

Owns `EkfParams` (the configuration: model, process noise, observation noise and the
initial uncertainty) and `TargetEKF`, a filter over X = [x, y, z, ẋ, ẏ, ż] (ENU, metres
and m/s) fed by position observations Z = [x, y, z] with isotropic Gaussian noise.

Models (the paper gives neither f nor Q nor R: NOTES.md "Target prediction"):
- ``"cv"`` constant velocity, linear: filterpy's `KalmanFilter` with the
  white-noise-acceleration process noise of `Q_discrete_white_noise` (variance
  ``process_noise_mps2²`` per axis).
- ``"ct"`` constant (coordinated) turn, nonlinear: filterpy's `ExtendedKalmanFilter`
  over a 7-state vector [x, y, z, ẋ, ẏ, ż, ω] — **[decision]** the turn rate ω (rad/s,
  counter-clockwise about +z) is estimated as a 7th state rather than fixed, because the
  targets of section 6 turn at rates nobody tells the team. Horizontal motion turns at
  ω, vertical motion is constant velocity. The Jacobian is analytic, with a Taylor
  series for |ω·dt| small. ω is a random walk of spectral density
  ``turn_noise_rps2²`` (default ``process_noise_mps2 / 1000 m/s``, chosen on the 6.4
  circle target: ω is nearly constant for the targets of section 6). `state`,
  `covariance` and `predict_path` expose only the six-state part; `turn_rate_rps`
  gives ω.

R = noise_m² I₃ with a floor of (1 mm)² so that a noise-free sensor keeps S invertible.
The filter is initialised from the first observation: position = z with
``init_pos_std_m``, velocity = 0 (or a given prior) with ``init_vel_std_mps``.
Non-finite input is refused with an `EstimationError` (what, where, why).
Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import ExtendedKalmanFilter, KalmanFilter

from companion.errors import CompanionError

MODELS = ("cv", "ct")
_H = np.hstack([np.eye(3), np.zeros((3, 3))])
_R_FLOOR_M2 = 1e-6
_SMALL_TURN = 1e-3  # |ω dt| below this uses the Taylor series of sin(ωT)/ω etc.


class EstimationError(CompanionError, ValueError):
    """Bad input to a filter or the sensing model (the message says what and why)."""


def _finite_vector(value: Any, size: int, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise EstimationError(f"{what}: expected shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise EstimationError(f"{what}: non-finite value {arr.tolist()} refused")
    return arr


def _finite_positive(value: float, what: str, allow_zero: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (v == 0.0 and not allow_zero):
        bound = "≥ 0" if allow_zero else "> 0"
        raise EstimationError(f"{what}: must be finite and {bound}, got {value!r}")
    return v


@dataclass(frozen=True)
class EkfParams:
    """Filter configuration (plain floats).

    model: "cv" | "ct"; process_noise_mps2: std of the white-noise acceleration;
    noise_m: std of each position observation axis; init_pos_std_m / init_vel_std_mps:
    the initial uncertainty; turn_noise_rps2 (ct only, None → process_noise_mps2/1000);
    init_turn_std_rps (ct only): initial std of ω (ω starts at 0).
    """

    model: str = "cv"
    process_noise_mps2: float = 1.0
    noise_m: float = 0.0
    init_pos_std_m: float = 50.0
    init_vel_std_mps: float = 20.0
    turn_noise_rps2: float | None = None
    init_turn_std_rps: float = 0.05

    def __post_init__(self) -> None:
        if self.model not in MODELS:
            raise EstimationError(f"estimation.model: {self.model!r} is not one of {MODELS}")
        _finite_positive(self.process_noise_mps2, "estimation.process_noise_mps2", True)
        _finite_positive(self.noise_m, "sensing.noise_m", True)
        _finite_positive(self.init_pos_std_m, "estimation.init_pos_std_m")
        _finite_positive(self.init_vel_std_mps, "estimation.init_vel_std_mps")
        _finite_positive(self.init_turn_std_rps, "init_turn_std_rps")
        if self.turn_noise_rps2 is not None:
            _finite_positive(self.turn_noise_rps2, "turn_noise_rps2", True)

    @classmethod
    def from_scenario(cls, sc: Any) -> EkfParams:
        """From a Scenario's `estimation` and `sensing` sections."""
        est, sens = sc.estimation, sc.sensing
        return cls(
            model=str(est.model),
            process_noise_mps2=float(est.process_noise_mps2),
            noise_m=float(sens.noise_m),
            init_pos_std_m=float(est.init_pos_std_m),
            init_vel_std_mps=float(est.init_vel_std_mps),
        )

    @property
    def turn_noise(self) -> float:
        if self.turn_noise_rps2 is not None:
            return float(self.turn_noise_rps2)
        return self.process_noise_mps2 / 1000.0


def cv_transition(dt_s: float) -> np.ndarray:
    """F of the constant-velocity model over [x, y, z, ẋ, ẏ, ż] for a step dt_s."""
    f = np.eye(6)
    f[0:3, 3:6] = dt_s * np.eye(3)
    return f


def white_noise_q(dt_s: float, accel_std_mps2: float) -> np.ndarray:
    """Q (6×6) of the discrete white-noise-acceleration model, [x y z ẋ ẏ ż] ordering."""
    return Q_discrete_white_noise(
        dim=2, dt=dt_s, var=accel_std_mps2**2, block_size=3, order_by_dim=False
    )


def _turn_terms(w: float, dt: float) -> tuple[float, float, float, float]:
    """s = sin(wT)/w, c = (1 − cos wT)/w and their derivatives in w (series near 0)."""
    wt = w * dt
    if abs(wt) < _SMALL_TURN:
        # series to (ωT)^4: truncation below 1e-15 relative at the threshold, where the
        # closed forms would lose digits to cancellation
        w2 = w * w
        s = dt * (1.0 - w2 * dt**2 / 6.0 + w2 * w2 * dt**4 / 120.0)
        c = w * dt * dt * (0.5 - w2 * dt**2 / 24.0)
        ds = -w * dt**3 / 3.0 + w2 * w * dt**5 / 30.0
        dc = dt * dt / 2.0 - w2 * dt**4 / 8.0 + w2 * w2 * dt**6 / 144.0
        return s, c, ds, dc
    sn, cs = math.sin(wt), math.cos(wt)
    s = sn / w
    c = (1.0 - cs) / w
    ds = (dt * cs * w - sn) / (w * w)
    dc = (dt * sn * w - (1.0 - cs)) / (w * w)
    return s, c, ds, dc


def ct_transition(x7: np.ndarray, dt_s: float) -> np.ndarray:
    """f(X) of the constant-turn model over [x, y, z, ẋ, ẏ, ż, ω]; X (7,) → (7,)."""
    px, py, pz, vx, vy, vz, w = (float(v) for v in x7)
    s, c, _, _ = _turn_terms(w, dt_s)
    cw, sw = math.cos(w * dt_s), math.sin(w * dt_s)
    return np.array([
        px + s * vx - c * vy,
        py + c * vx + s * vy,
        pz + dt_s * vz,
        cw * vx - sw * vy,
        sw * vx + cw * vy,
        vz,
        w,
    ])


def ct_jacobian(x7: np.ndarray, dt_s: float) -> np.ndarray:
    """∂f/∂X (7×7) of `ct_transition` at X."""
    _, _, _, vx, vy, _, w = (float(v) for v in x7)
    s, c, ds, dc = _turn_terms(w, dt_s)
    cw, sw = math.cos(w * dt_s), math.sin(w * dt_s)
    j = np.eye(7)
    j[0, 3], j[0, 4], j[0, 6] = s, -c, ds * vx - dc * vy
    j[1, 3], j[1, 4], j[1, 6] = c, s, dc * vx + ds * vy
    j[2, 5] = dt_s
    j[3, 3], j[3, 4], j[3, 6] = cw, -sw, -dt_s * (sw * vx + cw * vy)
    j[4, 3], j[4, 4], j[4, 6] = sw, cw, dt_s * (cw * vx - sw * vy)
    return j


def _h_jacobian(x: np.ndarray) -> np.ndarray:
    h = np.zeros((3, x.shape[0]))
    h[:, 0:3] = np.eye(3)
    return h


def _hx(x: np.ndarray) -> np.ndarray:
    return x[0:3]


class TargetEKF:
    """Kalman filter of one moving object's ENU position and velocity.

    Uninitialised until `initialize` or the first `update`; `predict` before then is a
    no-op (there is nothing to propagate). `state` is [x, y, z, ẋ, ẏ, ż] (6,),
    `covariance` its 6×6 covariance.
    """

    def __init__(self, params: EkfParams) -> None:
        self.params = params
        self._dim = 6 if params.model == "cv" else 7
        if params.model == "cv":
            self._kf: Any = KalmanFilter(dim_x=6, dim_z=3)
            self._kf.H = _H.copy()
        else:
            self._kf = ExtendedKalmanFilter(dim_x=7, dim_z=3)
        self._kf.R = np.eye(3) * max(params.noise_m**2, _R_FLOOR_M2)
        self._initialized = False

    # -- life cycle -------------------------------------------------------------
    @property
    def initialized(self) -> bool:
        return self._initialized

    def initialize(self, z_enu_m: Any, velocity_mps: Any | None = None) -> None:
        """Start the filter at position z (3,) and velocity (3,) (default 0)."""
        z = _finite_vector(z_enu_m, 3, "TargetEKF.initialize position")
        v = (np.zeros(3) if velocity_mps is None
             else _finite_vector(velocity_mps, 3, "TargetEKF.initialize velocity"))
        p = self.params
        x = np.zeros(self._dim)
        x[0:3], x[3:6] = z, v
        var = [p.init_pos_std_m**2] * 3 + [p.init_vel_std_mps**2] * 3
        if self._dim == 7:
            var.append(p.init_turn_std_rps**2)
        self._kf.x = x.reshape(-1, 1)
        self._kf.P = np.diag(var)
        self._initialized = True

    def _require(self, what: str) -> None:
        if not self._initialized:
            raise EstimationError(f"TargetEKF.{what}: the filter has no observation yet")

    # -- filter steps -------------------------------------------------------------
    def _q(self, dt_s: float) -> np.ndarray:
        q6 = white_noise_q(dt_s, self.params.process_noise_mps2)
        if self._dim == 6:
            return q6
        q = np.zeros((7, 7))
        q[:6, :6] = q6
        q[6, 6] = self.params.turn_noise**2 * dt_s
        return q

    def predict(self, dt_s: float) -> None:
        """Propagate the state and covariance by dt_s ≥ 0 seconds."""
        dt = _finite_positive(dt_s, "TargetEKF.predict dt_s", allow_zero=True)
        if not self._initialized or dt == 0.0:
            return
        kf = self._kf
        if self._dim == 6:
            kf.predict(F=cv_transition(dt), Q=self._q(dt))
        else:
            x = kf.x.ravel()
            kf.F = ct_jacobian(x, dt)
            kf.Q = self._q(dt)
            kf.x = ct_transition(x, dt).reshape(-1, 1)
            kf.P = kf.F @ kf.P @ kf.F.T + kf.Q
            kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()

    def update(self, z_enu_m: Any) -> None:
        """Fuse one position observation z (3,) ENU metres (initialises if needed)."""
        z = _finite_vector(z_enu_m, 3, "TargetEKF.update observation")
        if not self._initialized:
            self.initialize(z)
            return
        if self._dim == 6:
            self._kf.update(z.reshape(3, 1))
        else:
            self._kf.update(z.reshape(3, 1), _h_jacobian, _hx)
        if not np.all(np.isfinite(self._kf.x)) or not np.all(np.isfinite(self._kf.P)):
            raise EstimationError(f"TargetEKF.update: filter diverged on observation {z}")

    # -- read-out -----------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """[x, y, z, ẋ, ẏ, ż] (6,) ENU metres and m/s (a copy)."""
        self._require("state")
        return self._kf.x.ravel()[:6].copy()

    @property
    def covariance(self) -> np.ndarray:
        """6×6 covariance of `state` (a copy)."""
        self._require("covariance")
        return np.array(self._kf.P[:6, :6], dtype=np.float64)

    @property
    def turn_rate_rps(self) -> float:
        """Estimated turn rate ω (rad/s, CCW about +z); 0 for the CV model."""
        self._require("turn_rate_rps")
        return float(self._kf.x[6, 0]) if self._dim == 7 else 0.0

    def predict_path(self, steps: int, dt_s: float) -> np.ndarray:
        """States at t + dt_s, …, t + steps·dt_s (steps, 6) by the mean model.

        Does not touch the filter. steps = 0 gives an empty (0, 6) array.
        """
        self._require("predict_path")
        n = int(steps)
        if n < 0 or n != steps:
            raise EstimationError(f"TargetEKF.predict_path: steps must be an int ≥ 0, got {steps}")
        dt = _finite_positive(dt_s, "TargetEKF.predict_path dt_s")
        x = self._kf.x.ravel().copy()
        out = np.empty((n, 6))
        if self._dim == 6:
            k = np.arange(1, n + 1, dtype=np.float64)[:, None] * dt
            out[:, 0:3] = x[0:3] + k * x[3:6]
            out[:, 3:6] = x[3:6]
            return out
        for i in range(n):
            x = ct_transition(x, dt)
            out[i] = x[:6]
        return out
