"""The planner object: one step of LGVF + phase + cooperation + IIFDS for the whole team.

Owns `TeamSnapshot` (what the planner sees at one instant), `AvoidanceSettings` (the
per-UAV, per-obstacle IIFDS parameters the rolling optimiser tunes), `PlanStep` (one
command per UAV plus why) and `Planner`. The same object runs in the headless simulation
and in a live run.

`desired_velocities` (section 5.1, Fig. 9), UAVs in leader → follower order:
1. phase speeds v_i (eqs. 12–15) from the UAVs' phases about the target;
2. u_b = LGVF (7) at speed v_i, corrected for the target's horizontal velocity (9)/(10);
   a UAV whose v_i is not above the target's speed (no root) is commanded v_max instead,
   and a target faster than v_max is chased along its velocity (docs/planner.md);
   tracking.guidance = "goal" replaces both by the sink fluid of Table 1 at v0;
3. follower i blends in the extra-attraction fluid of the earlier UAVs (21)–(25);
4. IIFDS (16)–(20) over the real obstacles (expanded by λ_d and the buffer) plus the
   earlier UAVs as spheres of radius d_safe moving with their ū_j (section 4.2.1) —
   **[decision]** only those UAV i is closing on ((u_i − ū_j)·(P_i − P_j) < 0) and that
   are nearer than virtual_range_factor · d_safe (default 5): IFDS damps the separating
   relative motion as much as the approaching one and its influence decays only as
   (d_safe/d)^{2/ρ}, which otherwise holds the phase spacing ~10° off 2π/3 and can lock
   a follower just ahead of the leader (docs/planner.md);
5. ‖ū_i‖ ≤ v_max; a non-finite result (never expected) falls back to the unmodulated
   flow and is counted in info["nonfinite"].
UAVs that no earlier UAV can affect (f(d_ij) exactly 0 and every earlier UAV beyond the
virtual range) are planned together in one batched IIFDS call: the same numbers, fewer
calls (on the standoff circle the whole team is one batch).
`step` then bends each ū_i into a flyable command with the eq. (3) filter against the
UAV's current velocity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner.cooperation import cluster_weights, saturate, switch
from companion.planner.iifds import modulation_terms, weights
from companion.planner.lgvf import goal_velocity, lgvf_velocity, moving_target_correction
from companion.planner.limits import limit_velocity
from companion.planner.obstacles import (
    GAMMA_MAX,
    ObstacleField,
    ObstacleState,
    build_field,
    gamma,
    gamma_normal,
    virtual_spheres,
)
from companion.planner.params import PlannerParams
from companion.planner.phase import phase_errors, phase_speeds

FloatArray = NDArray[np.float64]

# Γ given to the obstacles a UAV did not avoid when its weights are reported: their
# weight is then 0 and the others' are unchanged (finite: 2·_ABSENT_GAMMA < 1.8e308).
_ABSENT_GAMMA = 1e300


def _array(value: ArrayLike, shape: tuple[int, ...], what: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}: contains NaN or inf")
    return arr


@dataclass(frozen=True, eq=False)
class TeamSnapshot:
    """The team at time t_s (ENU): positions_m (N, 3), velocities_mps (N, 3) in leader →
    follower order, the target estimate (3,) each, and the obstacles as seen now."""

    t_s: float
    positions_m: FloatArray
    velocities_mps: FloatArray
    target_position_m: FloatArray
    target_velocity_mps: FloatArray
    obstacles: tuple[ObstacleState, ...] = ()

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions_m, dtype=np.float64)
        n = pos.shape[0] if pos.ndim == 2 else -1
        if n < 1:
            raise ValueError(f"TeamSnapshot.positions_m: expected shape (N ≥ 1, 3), "
                             f"got {pos.shape}")
        object.__setattr__(self, "positions_m", _array(pos, (n, 3), "TeamSnapshot.positions_m"))
        object.__setattr__(self, "velocities_mps", _array(
            self.velocities_mps, (n, 3), "TeamSnapshot.velocities_mps"))
        object.__setattr__(self, "target_position_m", _array(
            self.target_position_m, (3,), "TeamSnapshot.target_position_m"))
        object.__setattr__(self, "target_velocity_mps", _array(
            self.target_velocity_mps, (3,), "TeamSnapshot.target_velocity_mps"))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        if not math.isfinite(self.t_s):
            raise ValueError(f"TeamSnapshot.t_s must be finite, got {self.t_s!r}")

    @property
    def n_uavs(self) -> int:
        return int(self.positions_m.shape[0])


@dataclass(frozen=True, eq=False)
class AvoidanceSettings:
    """IIFDS parameters per UAV and per real obstacle: rho, sigma > 0 and theta_rad, each
    (N, W) with W = len(snapshot.obstacles) in the snapshot's order. The virtual spheres
    of the earlier UAVs always use the scenario's rho/sigma/theta."""

    rho: FloatArray
    sigma: FloatArray
    theta_rad: FloatArray

    def __post_init__(self) -> None:
        rho = np.asarray(self.rho, dtype=np.float64)
        if rho.ndim != 2:
            raise ValueError(f"AvoidanceSettings.rho: expected shape (N, W), got {rho.shape}")
        object.__setattr__(self, "rho", _array(rho, rho.shape, "AvoidanceSettings.rho"))
        object.__setattr__(self, "sigma", _array(self.sigma, rho.shape,
                                                 "AvoidanceSettings.sigma"))
        object.__setattr__(self, "theta_rad", _array(self.theta_rad, rho.shape,
                                                     "AvoidanceSettings.theta_rad"))
        if (self.rho <= 0).any() or (self.sigma <= 0).any():
            raise ValueError("AvoidanceSettings: rho and sigma must be > 0")

    @classmethod
    def uniform(cls, n_uavs: int, n_obstacles: int, rho: float, sigma: float,
                theta_rad: float) -> AvoidanceSettings:
        shape = (n_uavs, n_obstacles)
        return cls(np.full(shape, float(rho)), np.full(shape, float(sigma)),
                   np.full(shape, float(theta_rad)))


@dataclass(frozen=True, eq=False)
class PlanStep:
    """One planner step: velocity_mps (N, 3) flyable (eq. 3-limited) commands,
    desired_mps (N, 3) the guidance field before the filter, info (see Planner.step)."""

    velocity_mps: FloatArray
    desired_mps: FloatArray
    info: dict[str, Any] = field(default_factory=dict)


class Planner:
    """The paper's planner for a team of `params.n_uavs` UAVs.

    Stateless between steps except for memos that depend only on the (frozen) params and
    on the identity of the (frozen) ObstacleStates — the last obstacle field, its
    templates with virtual spheres, the default ρ/σ/θ rows — so one object may serve any
    caller (the simulation, the live runtime, the rolling optimiser).
    """

    def __init__(self, params: PlannerParams) -> None:
        self._params = params
        self._gains = np.asarray(params.phase_gains, dtype=np.float64)
        self._virtual_ids = tuple(f"uav[{j}]" for j in range(params.n_uavs))
        self._rows_cache: dict[int, FloatArray] = {}
        self._virtual_range_m = params.virtual_range_factor * params.d_safe_m
        self._field_cache: tuple[tuple[ObstacleState, ...], ObstacleField] | None = None
        self._tmpl_cache: tuple[ObstacleField, ObstacleField] | None = None
        self._arange = np.arange(params.n_uavs)
        k = params.n_uavs - 1
        self._spheres = virtual_spheres(np.zeros((k, 3)), np.zeros((k, 3)), params.d_safe_m,
                                        self._virtual_ids[:k])
        self._zeros: dict[int, FloatArray] = {}

    @property
    def params(self) -> PlannerParams:
        return self._params

    def desired_velocities(self, snap: TeamSnapshot,
                           settings: AvoidanceSettings | None = None) -> FloatArray:
        """The guidance field ū (N, 3) on this snapshot, NOT yet limited by eq. (3)."""
        return self._plan(snap, settings, want_info=False)[0]

    def step(self, snap: TeamSnapshot, dt_s: float,
             settings: AvoidanceSettings | None = None) -> PlanStep:
        """desired_velocities, then `limit_velocity` against each UAV's velocity now.

        info: "phase_errors_rad" (N−1,), "speeds_mps" (N,) commanded horizontal speeds,
        "alpha" (N,) eq. (10) (1 for a static target, 0 where no root),
        "target_no_root" (N,) bool, "obstacle_ids" (W + N − 1,) the real obstacles' ids
        then "uav[0]" … "uav[N−2]", "avoided" (N, W + N − 1) bool what each UAV avoided,
        "gamma" / "weights" (N, W + N − 1) Γ and ω̃ at each UAV (weight 0 where not
        avoided), "dominant" per UAV the id of the heaviest weight (None if nothing was
        avoided), "virtual_active" (N, N − 1), "batched" (N,) the UAVs no earlier UAV
        could affect (planned in one batch), "nonfinite" count of fallbacks.
        """
        desired, info = self._plan(snap, settings, want_info=True)
        flyable = limit_velocity(snap.velocities_mps, desired, dt_s, self.params.limits,
                                 snap.positions_m[:, 2])
        return PlanStep(flyable, desired, info)

    # -- internals ---------------------------------------------------------------

    def _guidance(self, snap: TeamSnapshot) -> tuple[FloatArray, dict[str, Any]]:
        """u_b of every UAV (N, 3): LGVF at the phase speeds, moving-target corrected."""
        pp = self.params
        rel = snap.positions_m - snap.target_position_m
        n = rel.shape[0]
        if pp.guidance == "goal":
            speeds = np.full(n, pp.v0_mps)
            return goal_velocity(rel, speeds), {
                "phase_errors_rad": np.zeros(max(n - 1, 0)), "speeds_mps": speeds,
                "alpha": np.zeros(n), "target_no_root": np.zeros(n, dtype=bool)}
        phases = np.arctan2(rel[:, 1], rel[:, 0])
        speeds = phase_speeds(phases, self._gains, pp.v0_mps, pp.standoff_radius_m,
                              pp.v_min_mps, pp.v_max_mps)
        vel = snap.velocities_mps
        heading = np.arctan2(vel[:, 1], vel[:, 0])
        ut = snap.target_velocity_mps
        target_speed = math.hypot(ut[0], ut[1])
        no_root = speeds <= target_speed
        if target_speed > 0.0:
            # eq. (10) has no positive root at or below the target's speed: fly v_max
            speeds = np.where(no_root, pp.v_max_mps, speeds)
        u = lgvf_velocity(rel, speeds, pp.standoff_radius_m, pp.height_m, pp.height_gain,
                          heading)
        alpha = np.ones(n)
        if target_speed > 0.0:
            u, alpha, has_root = moving_target_correction(u, ut, speeds)
            no_root = ~has_root
        return u, {"phase_errors_rad": phase_errors(phases), "speeds_mps": speeds,
                   "alpha": alpha, "target_no_root": no_root}

    def _settings_rows(self, settings: AvoidanceSettings | None, n: int, w: int
                       ) -> FloatArray:
        """(ρ, σ, θ) as one (3, N, W + N − 1) array: the settings for the W real
        obstacles, then the scenario's values for the virtual spheres."""
        pp = self.params
        cols = w + max(n - 1, 0)
        default = np.array([pp.rho, pp.sigma, pp.theta_rad])[:, None, None]
        if settings is None:
            cached = self._rows_cache.get(w)
            if cached is None:
                cached = np.broadcast_to(default, (3, n, cols)).copy()
                cached.flags.writeable = False
                self._rows_cache[w] = cached
            return cached
        if settings.rho.shape != (n, w):
            raise ValueError(f"AvoidanceSettings: expected shape (N, W) = ({n}, {w}) for "
                             f"{n} UAVs and {w} obstacles, got {settings.rho.shape}")
        rows = np.broadcast_to(default, (3, n, cols)).copy()
        rows[0, :, :w] = settings.rho
        rows[1, :, :w] = settings.sigma
        rows[2, :, :w] = settings.theta_rad
        return rows

    def _plan(self, snap: TeamSnapshot, settings: AvoidanceSettings | None,
              want_info: bool) -> tuple[FloatArray, dict[str, Any]]:
        pp = self.params
        n = snap.n_uavs
        if n != pp.n_uavs:
            raise ValueError(f"TeamSnapshot has {n} UAVs, the planner was built for "
                             f"{pp.n_uavs}")
        p = snap.positions_m
        v_max = pp.v_max_mps
        u_b, info = self._guidance(snap)
        real = self._real_field(snap.obstacles)
        w = real.size
        k = w + n - 1                                    # real + virtual spheres
        rst = self._settings_rows(settings, n, w)        # (3, N, K)
        ubar = np.empty((n, 3))
        active = np.zeros((n, n - 1), dtype=bool)
        nonfinite = 0
        # UAVs that no earlier UAV can affect — f(d_ij) is exactly 0 (u_i = u_b,i to the
        # bit) and every earlier UAV is beyond the virtual range — are planned together
        # in one batch; the others in order, on the ū_j planned before them.
        if n > 1:
            diff = p[:, None, :] - p[None, :, :]                       # (N, N, 3) P_i − P_j
            dist2 = (diff * diff).sum(axis=-1)
            dist = np.sqrt(dist2)                                      # (N, N)
            f_sw = switch(dist, pp.d_inf_m, pp.delta_d_m)
            far = (f_sw == 0.0) & (dist >= self._virtual_range_m)
            alone = np.tril(far, -1).sum(axis=1) == self._arange
        else:
            dist = np.zeros((1, 1))
            alone = np.ones(1, dtype=bool)
        u0 = saturate(u_b, v_max)        # u of the batched UAVs (and t̂1's fallback)
        if k:
            # one geometry for every UAV: Γ, n̂ of the real obstacles and of spheres of
            # radius d_safe at P_0 … P_{N−2} (used only where active, j < i)
            cen = np.empty((k, 3))
            cen[:w] = real.center_m
            cen[w:] = p[:n - 1]
            gam, n_hat = gamma_normal(self._full_template(real).moved(
                cen, self._zero_vel(k)), p)                            # (N, K), (N, K, 3)
            cap, m = modulation_terms(gam, n_hat, u0, rst[0], rst[1], rst[2], pp.method)
            decay = np.exp((1.0 - np.maximum(gam, 1.0)) / pp.moving_decay)
        if w:
            om_real = weights(gam[:, :w])
            od_real = om_real * decay[:, :w]
        all_alone = bool(alone.all())
        rows = slice(None) if all_alone else np.flatnonzero(alone)
        u = u0[rows]
        if w:
            v = od_real[rows] @ real.velocity_mps                      # (B, 3)
            rel = u - v
            n_rel = np.minimum((n_hat[rows, :w] @ rel[:, :, None])[..., 0], cap[rows, :w])
            out = rel - ((om_real[rows] * n_rel)[:, None, :] @ m[rows, :w])[:, 0] + v
            out = saturate(out, v_max)
            bad = ~np.isfinite(out).all(axis=-1)
            if bad.any():
                nonfinite += int(bad.sum())
                out = np.where(bad[..., None], u, out)
            ubar[rows] = out
        else:
            ubar[rows] = u
        if not all_alone:
            near = dist2 < self._virtual_range_m ** 2
            u_ij = diff * (-pp.v0_mps / np.maximum(dist, 1e-9))[..., None]   # eq. (23)
            deg_any = k and bool(self._degenerate(n_hat).any())
            for i in np.flatnonzero(~alone).tolist():
                u_i = self._cluster(i, f_sw[i, :i], u_ij[i, :i], ubar[:i], u_b[i])
                act = (((u_i - ubar[:i]) * diff[i, :i]).sum(axis=-1) < 0.0) & near[i, :i]
                active[i, :i] = act
                if not k:
                    ubar[i] = u_i
                    continue
                if act.any():
                    keep = np.zeros(k, dtype=bool)
                    keep[:w] = True
                    keep[w:w + i] = act
                    om = np.where(keep, weights(np.where(keep, gam[i], _ABSENT_GAMMA)), 0.0)
                    od = om * decay[i]
                    v = od[:w] @ real.velocity_mps + od[w:w + i] @ ubar[:i]
                    g_i, n_i, cap_i, m_i = gam[i], n_hat[i], cap[i], m[i]
                else:  # no sphere active: the real obstacles alone
                    if not w:
                        ubar[i] = u_i
                        continue
                    om = om_real[i]
                    v = od_real[i] @ real.velocity_mps
                    g_i, n_i, cap_i, m_i = gam[i, :w], n_hat[i, :w], cap[i, :w], m[i, :w]
                if deg_any and self._degenerate(n_i).any():   # t̂1 from this UAV's u_i
                    cols = slice(None) if act.any() else slice(0, w)
                    cap_i, m_i = modulation_terms(g_i, n_i, u_i, rst[0, i, cols],
                                                  rst[1, i, cols], rst[2, i, cols],
                                                  pp.method)
                rel = u_i - v
                out_i = rel - (om * np.minimum(n_i @ rel, cap_i)) @ m_i + v
                out_i = saturate(out_i, v_max)
                if not np.isfinite(out_i).all():
                    nonfinite += 1
                    out_i = u_i
                ubar[i] = out_i
        if want_info:
            info["nonfinite"] = nonfinite
            info["batched"] = alone
            self._obstacle_info(info, real, p, dist, active,
                                gam[:, :w] if w else None)
        return ubar, info

    @staticmethod
    def _degenerate(n_hat: FloatArray) -> NDArray[np.bool_]:
        """Where t̂1 is taken from the flow (vertical normal, iifds._horizontal_unit)."""
        return n_hat[..., 0] * n_hat[..., 0] + n_hat[..., 1] * n_hat[..., 1] < 1e-200

    def _cluster(self, i: int, f: FloatArray, u_ij: FloatArray, ubar: FloatArray,
                 u_b: FloatArray) -> FloatArray:
        """cooperation.cluster_velocity for UAV i ≥ 1 on the precomputed f(d_ij) (i,)
        and u_ij (i, 3) of eq. (23): eq. (25), saturated to v_max."""
        pp = self.params
        wf = cluster_weights(f) * f
        rest = 1.0 - min(max(float(wf.sum()), 0.0), 1.0)
        return saturate(wf @ (u_ij + ubar) + rest * u_b, pp.v_max_mps)

    def _zero_vel(self, k: int) -> FloatArray:
        z = self._zeros.get(k)
        if z is None:
            z = np.zeros((k, 3))
            z.flags.writeable = False
            self._zeros[k] = z
        return z

    def _real_field(self, obstacles: tuple[ObstacleState, ...]) -> ObstacleField:
        """build_field, memoised on the identity of the obstacle states (a static world
        hands the same states every step)."""
        cached = self._field_cache
        if cached is not None and len(cached[0]) == len(obstacles) and all(
                a is b for a, b in zip(cached[0], obstacles, strict=True)):
            return cached[1]
        pp = self.params
        fld = build_field(obstacles, pp.expansion, pp.buffer_m)
        self._field_cache = (obstacles, fld)
        return fld

    def _full_template(self, real: ObstacleField) -> ObstacleField:
        """real + N − 1 virtual spheres of radius d_safe (shapes; moved per use), built
        once per real field."""
        cached = self._tmpl_cache
        if cached is not None and cached[0] is real:
            return cached[1]
        full = real.concat(self._spheres)
        self._tmpl_cache = (real, full)
        return full

    def _obstacle_info(self, info: dict[str, Any], real: ObstacleField, p: FloatArray,
                       dist: FloatArray, active: NDArray[np.bool_],
                       gam_real: FloatArray | None = None) -> None:
        """Γ (N, W + N − 1) of every obstacle at every UAV (real, then the spheres of
        radius d_safe around UAVs 0 … N−2 at their true positions, Γ = (d/d_safe)²),
        `avoided` (what UAV i's IIFDS used: the real obstacles and its active virtual
        spheres) and the normalised weights ω̃ over the avoided ones (0 elsewhere)."""
        n, w = p.shape[0], real.size
        ids = real.ids + self._virtual_ids[:n - 1]
        g = np.empty((n, w + n - 1))
        if w:
            g[:, :w] = gamma(real, p) if gam_real is None else np.minimum(gam_real, GAMMA_MAX)
        g[:, w:] = (dist[:, :n - 1] / self.params.d_safe_m) ** 2
        keep = np.concatenate([np.ones((n, w), dtype=bool), active], axis=1)
        om = np.zeros_like(g)
        if g.shape[1]:
            om = np.where(keep, weights(np.where(keep, g, _ABSENT_GAMMA)), 0.0)
        top = np.argmax(om, axis=1) if g.shape[1] else np.zeros(n, dtype=int)
        info["obstacle_ids"] = ids
        info["avoided"] = keep
        info["gamma"] = g
        info["weights"] = om
        info["dominant"] = [ids[int(top[i])] if keep[i].any() else None for i in range(n)]
        info["virtual_active"] = active
