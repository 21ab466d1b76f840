"""Pre-run feasibility checks of a loaded scenario: `check_scenario(sc) -> [Finding]`.

The loader already refuses what is malformed; these are the paper's feasibility
conditions and the physical sanity of a valid file. An "error" means the run cannot do
what the paper's method promises (the CLI refuses to start); a "warning" means it can
run but a limit will be hit or a guarantee does not hold.

- a UAV starting inside an obstacle's true shape at t = 0 (error) or within buffer_m
  (warning);
- the target's horizontal speed above v_max (error: eq. (10) has no root) or above
  v_min (warning: the phase control cannot slow the UAV to v_min below it);
- section 3: R ≥ v0/ω_max (error); 0 < λ ≤ min{−tan γ_min R²/(h_max² − H²),
  −tan γ_max R²/(h_min² − H²)} (warning: a λ above it may demand a flight-path angle
  beyond the limits while converging; the limiter then clips γ);
- H outside the band [h_min − z_t, h_max − z_t] the altitude limits leave above the
  target (error); a start altitude outside [h_min, h_max] (warning);
- UAVs starting closer than d_safe to each other (warning);
- a moving obstacle not slower than v0 (warning: section 4.1 assumes threats slower
  than the UAV);
- two static obstacles whose planner models (buffer and λ_d included) overlap while both
  are present (warning: in the crease between them Table 1's blend of the two IIFDS
  modulations is not impenetrable; docs/iifds.md, "Overlapping models").
With `guidance = "goal"` the target is a destination: the LGVF conditions do not apply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.geometry import signed_distance_m
from companion.scenario.model import Scenario

LGVF_NO_ROOT = "the LGVF of eq. (10) has no root when the target is faster than the UAV"


@dataclass(frozen=True)
class Finding:
    level: str      # "error" | "warning"
    path: str       # dotted key path, e.g. "uav[0].start"
    message: str


def lambda_bound(sc: Scenario, h_lo_m: float, h_hi_m: float) -> float:
    """The section 3 upper bound on the height gain λ, for relative heights
    h ∈ [h_lo_m, h_hi_m] above the target (inf when a term does not bound λ)."""
    lim, tr = sc.limits, sc.tracking
    r2, h2 = tr.standoff_radius_m ** 2, tr.height_m ** 2
    terms = []
    for tan_g, h in ((-math.tan(math.radians(lim.gamma_min_deg)), h_hi_m),
                     (-math.tan(math.radians(lim.gamma_max_deg)), h_lo_m)):
        denom = h * h - h2
        terms.append(tan_g * r2 / denom if denom != 0 else math.inf)
    return min(t if t > 0 else math.inf for t in terms)


def _times(sc: Scenario) -> np.ndarray:
    n = int(min(100_000, 4 * sc.duration_s / sc.dt_s + 1))
    return np.linspace(0.0, sc.duration_s, max(n, 2))


def check_scenario(sc: Scenario) -> list[Finding]:
    """Every finding, errors and warnings, in file order."""
    out: list[Finding] = []
    lim, tr, av = sc.limits, sc.tracking, sc.avoidance
    starts = np.array([u.start_m for u in sc.uavs])

    for i, u in enumerate(sc.uavs):
        for ob in sc.obstacles:
            if not ob.active(0.0):
                continue
            d = float(signed_distance_m(ob, ob.motion.position_m(0.0), starts[i]))
            if d < 0:
                out.append(Finding("error", f"uav[{i}].start",
                                   f"{u.id} starts inside obstacle {ob.id!r} "
                                   f"({-d:.1f} m deep) at t = 0"))
            elif d < av.buffer_m:
                out.append(Finding("warning", f"uav[{i}].start",
                                   f"{u.id} starts {d:.1f} m from obstacle {ob.id!r}, "
                                   f"inside buffer_m = {av.buffer_m:g}"))
        z = u.start_m[2]
        if not lim.h_min_m <= z <= lim.h_max_m:
            out.append(Finding("warning", f"uav[{i}].start",
                               f"{u.id} starts at altitude {z:g} m, outside "
                               f"[h_min, h_max] = [{lim.h_min_m:g}, {lim.h_max_m:g}]"))
        for j in range(i):
            d_ij = float(np.linalg.norm(starts[i] - starts[j]))
            if d_ij < sc.cooperation.d_safe_m:
                out.append(Finding("warning", f"uav[{i}].start",
                                   f"{u.id} starts {d_ij:.1f} m from {sc.uavs[j].id}, "
                                   f"closer than d_safe = {sc.cooperation.d_safe_m:g}"))

    t = _times(sc)
    for n, ob in enumerate(sc.obstacles):
        if ob.is_static:
            continue
        v_o = ob.motion.velocity_mps(t)
        s_o = np.where([ob.active(float(tk)) for tk in t], np.linalg.norm(v_o, axis=-1), 0.0)
        k = int(np.argmax(s_o))
        if s_o[k] >= lim.v0_mps:
            out.append(Finding("warning", f"obstacle[{n}]",
                               f"obstacle {ob.id!r} moves at {s_o[k]:.1f} m/s at t = {t[k]:g} s, "
                               f"not slower than v0 = {lim.v0_mps:g}: section 4.1 "
                               "assumes threats slower than the UAV"))
    out += _overlap_checks(sc, t)
    if sc.avoidance.close_creases and not sc.avoidance.escape_guard:
        out.append(Finding("warning", "avoidance.close_creases",
                           "does nothing without avoidance.escape_guard = true (the creases "
                           "closed are the ones the escape guard refused)"))
    v_t = sc.target.motion.velocity_mps(t)
    speed = np.hypot(v_t[:, 0], v_t[:, 1])
    k = int(np.argmax(speed))
    if tr.guidance == "lgvf":
        if speed[k] > lim.v_max_mps:
            out.append(Finding("error", "target",
                               f"target horizontal speed reaches {speed[k]:.1f} m/s at "
                               f"t = {t[k]:g} s, above v_max = {lim.v_max_mps:g}: "
                               + LGVF_NO_ROOT))
        elif speed[k] > lim.v_min_mps:
            out.append(Finding("warning", "target",
                               f"target horizontal speed reaches {speed[k]:.1f} m/s at "
                               f"t = {t[k]:g} s, above v_min = {lim.v_min_mps:g}: a UAV "
                               "cannot slow to v_min for phase keeping"))
        out += _lgvf_checks(sc, t)
    return out


def _lgvf_checks(sc: Scenario, t: np.ndarray) -> list[Finding]:
    out: list[Finding] = []
    lim, tr = sc.limits, sc.tracking
    r_min = lim.v0_mps / math.radians(lim.omega_max_dps)
    if tr.standoff_radius_m < r_min:
        out.append(Finding("error", "tracking.standoff_radius_m",
                           f"section 3 feasibility: R ≥ v0/ω_max = {r_min:.1f} m, "
                           f"got R = {tr.standoff_radius_m:g} m"))
    z_t = sc.target.motion.position_m(t)[:, 2]
    h_lo, h_hi = lim.h_min_m - float(z_t.min()), lim.h_max_m - float(z_t.max())
    if not h_lo < tr.height_m < h_hi:
        out.append(Finding("error", "tracking.height_m",
                           f"H = {tr.height_m:g} m above the target is outside the band "
                           f"({h_lo:g}, {h_hi:g}) m that h_min/h_max leave over the "
                           "target's altitude range"))
        return out
    bound = lambda_bound(sc, h_lo, h_hi)
    if tr.height_gain > bound:
        out.append(Finding("warning", "tracking.height_gain",
                           f"section 3 feasibility: 0 < λ ≤ min{{−tan γ_min R²/(h_max² − H²), "
                           f"−tan γ_max R²/(h_min² − H²)}} = {bound:.4g}, got "
                           f"λ = {tr.height_gain:g}: converging in height may need a "
                           "flight-path angle beyond γ limits (the limiter clips it)"))
    return out


def overlapping_models(sc: Scenario, t: np.ndarray | None = None) -> list[tuple[str, str]]:
    """Pairs (ids) of static obstacles present at a common time of `t` (default: the
    run's check times) whose planner models — `build_field` with the scenario's λ_d and
    buffer — intersect (`planner.merge.models_overlap`: some point of the vertical strip
    over the segment between their reference points is inside both)."""
    from companion.planner.merge import models_overlap
    from companion.planner.obstacles import ObstacleState

    t = _times(sc) if t is None else t
    static = [ob for ob in sc.obstacles if ob.is_static]
    present = [np.array([ob.active(float(tk)) for tk in t]) for ob in static]
    states = [ObstacleState(id=ob.id, shape=ob.shape,
                            reference_m=np.asarray(ob.motion.position_m(0.0), dtype=float),
                            velocity_mps=np.zeros(3), radius_m=ob.radius_m,
                            height_m=ob.height_m, size_m=ob.size_m, exponents=ob.exponents)
              for ob in static]
    top = max([float(s.reference_m[2]) + (s.height_m or s.radius_m or max(s.size_m or (0,)))
               for s in states] + [sc.limits.h_max_m])
    return [(a.id, states[j].id) for i, a in enumerate(states)
            for j in range(i + 1, len(states))
            if (present[i] & present[j]).any()
            and models_overlap(a, states[j], sc.avoidance.expansion, sc.avoidance.buffer_m, top)]


def _overlap_checks(sc: Scenario, t: np.ndarray) -> list[Finding]:
    return [Finding("warning", "obstacles",
                    f"obstacles {a!r} and {b!r}: their planner models (buffer_m = "
                    f"{sc.avoidance.buffer_m:g}, λ_d = {sc.avoidance.expansion:g}) overlap; "
                    "in the crease between them the IIFDS blend of the two is not "
                    "impenetrable and a UAV may pass inside either"
                    + ("; the escape guard keeps the UAVs out of the static buffers"
                       if sc.avoidance.escape_guard else
                       "; avoidance.escape_guard = true would keep them out")
                    + " (docs/iifds.md, 'Overlapping models')")
            for a, b in overlapping_models(sc, t)]
