"""The escape guard: a command is sent only if the UAV can still get away after it.

Owns `guard_commands` (the option `PlannerParams.escape_guard`, scenario key
`avoidance.escape_guard`; docs/iifds.md, "Overlapping models", the escape guard). It
acts after the eq. (3) filter, on what `Planner.step` is about to send, and sees the
obstacles' *true* shapes (companion.geometry, the shapes runs are judged on), not the
IIFDS models. The rolling optimiser's rollout does not model it. The candidate commands
and the order they are tried in: `companion.planner.escape_candidates`.

Why: eq. (20) keeps the flow out of each model, but a blend of per-obstacle modulations
is not impenetrable where two models overlap (the concave crease of docs/iifds.md,
"Overlapping models"), and a fixed wing held at v ≥ v_min and ω ≤ ω_max has to turn away
before it gets there. The rule, per UAV and step (dt), with thr = buffer_m + MARGIN_M:

- an *escape* after a command c (flown for dt) is j straight chords of v_min·dt (in the
  horizontal) at c's heading and flight-path angle, the height held at the altitude
  band's edge once it gets there (j = 0 … STRAIGHT_M / (v_min·dt)), then a level turn at
  v_min and ω_max, left or right, for ever — the chords the eq. (3) filter would let it
  fly, whose vertices all lie on one circle; each circle is checked at N_CIRCLE fixed
  angles about its centre, less the most a point between two samples can lie nearer
  (lip). (Level straights, the first version, refused a UAV climbing over a sphere
  every step: the level line ran into the cap it was climbing over.)
  Where no straight escape of a command is clear and every near obstacle is static,
  its *bent* escapes are tried too: the chords turn frac·ω_max·dt further each
  (frac in `escape_paths.BENDS`, ±1/4 and ±1/2: wide level turns at v_min), then the
  full turn (the analytic escapes; the lagged ones of live runs have them too,
  escape_lagged_bent.py, but off: `LIVE_BENDS`), so
  the guard no longer refuses a curved passage the flow can fly (the straights of a
  UAV in a gap between cylinders all met a wall; generated world 164 was held circling
  in front of one for 100 s). Each bend is a candidate heading at v_min, level, so the
  invariance below holds for them too; near a moving threat they are not used (bent
  round its snapshot, an escape let the threat close in; docs/iifds.md).
- c is *viable* when one escape keeps every sample at least thr from every near static
  obstacle's true surface and, with frozen_movers (`avoidance.guard_movers`, on by
  default), from every moving threat *where it is now* (its motion is left to the IIFDS
  flow: guarding its future positions too, on its current velocity over the escape's
  time, `moving=True`, lost 28 of 36 runs of 6.3 to its threat; the snapshot, re-judged
  every step, keeps a threat from pressing a UAV deep into its buffer; docs/iifds.md,
  "The guard and moving threats"); and, with frozen_movers (`FLEE`), where a threat
  moving on its velocity can reach the UAV's flees, when c also leaves a *flee*
  (escape_flee.py: the turn at v_min, then straight at v_max, clear of the threat as it
  moves and of the near static obstacles over a lap, by thr + v_max × the step
  (`FLEE_STEPS`: judged a step later, over a horizon a step longer, it is still one;
  docs/iifds.md, "A flee kept a step ahead"); live, flown with the vehicle's
  lags, `lagged_flee_scores`): a v_min circle is swallowed by a
  threat that moves, so the snapshot alone let threats sweep over UAVs circling in
  front of them (docs/iifds.md, "Fleeing a threat"); the candidates then include the
  headings at v_max, only those that leave a flee are tried, and if none of them keeps
  an escape the one with the best flee is sent;
- a viable c is sent unchanged (the usual case: nothing near, or room to get away);
- otherwise the viable candidate nearest to c (‖·‖ of the difference) among the headings
  ψ_prev + δ, |δ| ≤ ω_max·dt (N_HEADINGS of them), at c's horizontal speed or at v_min
  with c's flight-path angle, and at v_min level; c's own heading at v_min with c's
  angle; and ψ_prev at v_min with the UAV's angle now (level if that leaves the band);
- if none is, the candidate whose best escape comes least near (largest worst margin).
- with the team's spacing (spacing_m = d_safe, `avoidance.guard_spacing`): among the
  viable candidates those that keep d_safe from every team-mate over ΔT plus a quarter
  lap (`spacing_scores`, closest approach flying straight) come first, and a UAV left
  alone gives way to the UAVs before it and to guarded ones (docs/iifds.md, "The guard
  and the team's spacing"), but not with a command that lets a moving threat nearer
  than thr over a lap (`mover_margins`) unless c does too, and then no nearer than c;
  then a UAV left alone still breaking the spacing gives way in turn to every
  team-mate, a leader to a follower that could not (`GIVE_WAY_BACK`);
  with far_m = d_inf as well, a candidate that leaves a team-mate farther than d_inf at
  the horizon's end counts as breaking the spacing too (`team_scores`);
  viability is never traded for spacing.

For static obstacles alone this is invariant: a command was only sent if one of its escapes
was clear, and flying on along that escape (one straight chord fewer: ψ_prev at v_min
with the UAV's angle; or the extreme heading at v_min, level, on the circle, whose
samples do not move; or, bent, the heading one bend further at v_min, level) is a
candidate and stays viable, so a UAV that
starts viable never goes below the buffer of a static obstacle whatever the guidance
asks. A threat can still push a UAV where no escape is left (then the least-bad
candidate is sent), and a vehicle that does not fly what it was sent breaks it. The
candidates obey eq. (3) relative to the UAV's velocity as the filter does (turn ≤
ω_max·dt, speed in [v_min, c's], γ kept, so the altitude band too).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planner import escape_paths, guard_team, kernels_distance
from companion.planner.escape_candidates import (
    BLOCK,
    N_HEADINGS,
    candidate_order,
    candidates,
    lagged_pick,
    mover_margins,
)
from companion.planner.escape_flee import flee_candidates, flee_scores, lagged_flee_scores
from companion.planner.escape_lagged import (
    MAX_TURN_STARTS,
    SHALLOW_STARTS,
    VehicleResponse,
    escape_duration_s,
    escape_reach_m,
    lagged_scores,
    latency_state,
)
from companion.planner.escape_lagged_bent import bent_candidates
from companion.planner.escape_paths import (
    _HEADING_EPS_MPS,
    N_CIRCLE,
    STRAIGHT_M,
    _distances,
    _min_distances,
    _scores,
)
from companion.planner.guard_team import spacing_horizon_s, team_scores

FloatArray = NDArray[np.float64]

#: the escape keeps this much more than the buffer (m)
MARGIN_M = 1.0
#: a team-mate a give-way could not keep clear gives way in turn (tests, benchmarks)
GIVE_WAY_BACK = True
#: the live (lagged) guard's bent escapes (escape_lagged_bent.py): off, measured worse
#: at the demo's 10× (docs/iifds.md, "Bent escapes live"; tests, benchmarks)
LIVE_BENDS = False
#: the lagged deep pass over the candidates tries every DEEP_STRIDE-th later turn start
#: (c itself is tried on all of them; a sent escape's continuation may then be missed by
#: one tick, so that pass is approximate)
DEEP_STRIDE = 4
#: the guard keeps a flee from each moving threat that can reach the UAV
#: (escape_flee.py; with frozen_movers)
FLEE = True
#: a flee keeps the buffer + MARGIN_M + FLEE_STEPS × v_max × the guard's step (tests)
FLEE_STEPS = 1.0


def guard_commands(p_m: FloatArray, v_prev_mps: FloatArray, cmd_mps: FloatArray, dt_s: float,
                   obstacles: Sequence[Any], limits: Any, buffer_m: float,
                   moving: bool = False, response: VehicleResponse | None = None,
                   in_flight: Sequence[FloatArray | None] | None = None,
                   spacing_m: float | None = None, far_m: float | None = None,
                   frozen_movers: bool = False
                   ) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The commands to send (N, 3) and which of them the guard changed because the
    obstacles left c no escape (N,); a command changed to give way to a team-mate
    (spacing_m, below) is not flagged.

    p_m, v_prev_mps: the UAVs' positions and velocities now (N, 3) ENU; cmd_mps (N, 3)
    the eq. (3)-filtered commands; obstacles: `ObstacleState`s (true shapes, velocity);
    limits: `FlightLimits`. moving False (the planner's): obstacles with a velocity are
    left to the IIFDS flow (but see frozen_movers); True: they are guarded too, at
    constant velocity (measured worse, docs/iifds.md). response None (the headless
    simulation's): the vehicle flies each command at once for dt_s, and the escapes
    are the analytic ones above; a `VehicleResponse` (live runs): a command is flown
    for one tick with the vehicle's lags and the escapes slow down and turn as that
    vehicle would (escape_lagged.py).
    in_flight (with a response): per UAV, None or the commands sent to it within the
    latency, (K, 4) rows [age_s, vx, vy, vz] newest last (`escape_lagged.fly_tick`):
    the vehicle flies those before the new command takes effect; without them it is
    modelled flying on as it is. spacing_m (the team's d_safe, judged
    `guard_team.NEAR_MARGIN_M` long; None: team-mates ignored): among the viable
    candidates of a guarded UAV, those that keep spacing_m from every team-mate over
    `spacing_horizon_s` (`spacing_scores`; the UAVs before it at the commands decided
    for them, the later ones at theirs) are preferred, then the
    one that keeps the most; the obstacles' viability is never traded for spacing. Then
    a UAV left alone whose command would come within spacing_m over that horizon of a
    UAV before it or of a guarded one (at their decided commands) gives way: the viable
    candidate that keeps the spacing, nearest c (else the one that keeps the most, if
    more than c). Then (`GIVE_WAY_BACK`) every UAV left alone whose command still breaks
    the spacing to a team-mate (most often a later one that could not give way to it:
    held between an obstacle and it, or too slow) gives way in turn, by the same rule,
    to every team-mate. A give-way candidate also leaves a flee from each threat in
    reach, as c does. far_m (the team's d_inf; None: not
    judged): the spacing of both rules
    is `team_scores`, so a candidate that leaves a team-mate beyond far_m at the
    horizon's end breaks it as one within spacing_m does. frozen_movers (with moving
    False): the moving obstacles count for viability too, at their place now (velocity
    taken as zero).
    Pure: no state is kept between calls.
    """
    out = np.array(cmd_mps, dtype=np.float64, copy=True)
    changed = np.zeros(out.shape[0], dtype=bool)
    if spacing_m is not None:   # judged long: the look-ahead flies straight, the flow curves
        spacing_m = spacing_m + guard_team.NEAR_MARGIN_M
    movers = [o for o in obstacles if np.any(o.velocity_mps)]
    if not moving:
        obstacles = [o for o in obstacles if not np.any(o.velocity_mps)]
        if frozen_movers:       # the threats where they are now (their motion: the flow's)
            obstacles += [dataclasses.replace(o, velocity_mps=np.zeros(3)) for o in movers]
    mover_ids = {o.id for o in movers}
    if not obstacles:
        return out, changed
    v_min, omega = limits.v_min_mps, limits.omega_max_rad_s
    band = (limits.h_min_m, limits.h_max_m)
    r = v_min / omega
    thr = buffer_m + MARGIN_M
    lap_s = dt_s + 2.0 * math.pi / omega
    now = _distances(obstacles, p_m, np.zeros(p_m.shape[0]))          # (W, N)
    speeds = np.array([float(np.linalg.norm(o.velocity_mps)) for o in obstacles])
    # every sample of the turn-at-once escape lies within ‖c‖·dt + 2 r_p of p (and a
    # moving obstacle comes at most speed × lap nearer): true distances are 1-Lipschitz,
    # so an obstacle farther than thr + lip plus that leaves c viable as `_scores` judges
    r_p = v_min * dt_s / (2.0 * math.sin(0.5 * omega * dt_s))
    quick_m = 2.0 * r_p + r_p * math.sin(math.pi / N_CIRCLE)
    omega_live = omega
    if response is not None:
        omega_live = response.turn_rate_rad_s(omega, dt_s)     # refuses a ΔT it cannot use
    horizon_s = spacing_horizon_s(dt_s, omega)

    def near_of(i: int, c: FloatArray, s_c: float, s_prev: float) -> list | None:
        """The obstacles that can matter to UAV i after c (None: none can)."""
        if response is None:
            if np.all(now[:, i] - speeds * lap_s
                      >= thr + float(np.linalg.norm(c)) * dt_s + quick_m):
                return None
            # the straights climb or sink at c's γ or the UAV's: 3-D length ≤ STRAIGHT_M·sec
            sec = math.sqrt(1.0 + (c[2] / s_c) ** 2 + (v_prev_mps[i, 2] / s_prev) ** 2)
            reach = (float(np.linalg.norm(c)) * dt_s + STRAIGHT_M * sec + 2.1 * r
                     + speeds * (lap_s + STRAIGHT_M / v_min) + MARGIN_M)
        else:                   # the tick at ≤ v_max, then the lagged escapes' extent
            reach = (limits.v_max_mps * (response.latency_s + response.tick_s)
                     / math.cos(limits.gamma_max_rad)
                     + escape_reach_m(max(s_prev, s_c), dt_s, limits, response) + MARGIN_M
                     + speeds * escape_duration_s(limits.v_max_mps, dt_s, limits, response))
        sel = np.flatnonzero(now[:, i] < thr + reach)
        return [obstacles[k] for k in sel] if sel.size else None

    flee_on = FLEE and frozen_movers and not moving and bool(movers)
    mover_now = _distances(movers, p_m, np.zeros(p_m.shape[0])) if flee_on else None
    mover_speeds = np.array([float(np.linalg.norm(o.velocity_mps)) for o in movers])
    flee_s = dt_s + lap_s
    # a flee kept now is judged again a step later over a horizon a step longer: its
    # run at v_max goes up to v_max·step further, nearer a static obstacle by as much
    # (true distances are 1-Lipschitz); kept by that much more, it is still one then
    flee_extra = FLEE_STEPS * limits.v_max_mps * (dt_s if response is None
                                                   else response.tick_s)

    def threats_of(i: int, c: FloatArray) -> list:
        """The moving threats that can come within thr of a flee of UAV i after c over
        its horizon (flees turn within 2r of the UAV, r at v_min headless and at up to
        v_max live, then draw away), with `FLEE`."""
        if mover_now is None:
            return []
        if response is None:
            reach = thr + float(np.linalg.norm(c)) * dt_s + 2.0 * r + MARGIN_M
            span = flee_s
        else:                   # the latency and a tick at ≤ v_max, the turn slowing from it
            reach = (thr + limits.v_max_mps * (response.latency_s + response.tick_s)
                     + 2.0 * limits.v_max_mps / omega_live + MARGIN_M)
            span = response.latency_s + response.tick_s + lap_s
        return [o for k, o in enumerate(movers)
                if mover_now[k, i] - mover_speeds[k] * span < reach]

    def flee_of(i: int, cand: FloatArray, obs: list, lag: tuple[Any, Any]) -> FloatArray:
        """The flee scores of UAV i's candidates (escape_flee.py): analytic headless,
        with the vehicle's lags live."""
        if response is None:
            return flee_scores(p_m[i], cand, dt_s, limits, obs, thr + flee_extra, lap_s)
        return lagged_flee_scores(p_m[i], v_prev_mps[i], cand, dt_s, limits, response, obs,
                                  thr + flee_extra, lap_s, start=lag[1])

    def bent_ok(near: list) -> bool:
        """The bent escapes only where every near obstacle is static: bent round a
        threat's snapshot, an escape lets the threat close in (measured, docs/iifds.md)."""
        return not any(o.id in mover_ids for o in near)

    def lagged_bends(near: list) -> tuple[float, ...]:
        """The lagged escapes' bends (escape_lagged_bent.py), with `LIVE_BENDS`, where
        `bent_ok`."""
        return tuple(escape_paths.BENDS) if LIVE_BENDS and bent_ok(near) else ()

    def lag_of(i: int, near: list) -> tuple[Any, Any]:
        """The packed field and the state after the latency (lagged guard), else None."""
        if response is None:
            return None, None
        return kernels_distance.pack(near) if near else None, latency_state(
            p_m[i], v_prev_mps[i], limits, response,
            None if in_flight is None else in_flight[i])

    def candidates_of(i: int, c: FloatArray) -> tuple[FloatArray, NDArray[np.int64]]:
        """`_candidates`, and live with `LIVE_BENDS` the commands that continue a bent
        run from the last command sent (escape_lagged_bent.bent_candidates); and the
        rows of those."""
        cand = candidates(p_m[i], v_prev_mps[i], c, dt_s, limits, response is not None)
        sent = None if in_flight is None else in_flight[i]
        if response is None or not LIVE_BENDS or sent is None or len(sent) == 0:
            return cand, np.zeros(0, dtype=np.int64)
        more = bent_candidates(np.asarray(sent)[-1, 1:], tuple(escape_paths.BENDS), limits,
                               response)
        return (np.concatenate([cand, more]),
                np.arange(cand.shape[0], cand.shape[0] + more.shape[0]))

    def choose(i: int, cand: FloatArray, order: NDArray[np.int64], n_ok: int,
               near: list, lag: tuple[Any, Any], cont: NDArray[np.int64]
               ) -> tuple[int, FloatArray]:
        """The first viable candidate of `order` (a spacing-keeping one, of the first
        n_ok, if any is viable; else the first viable), -1 if none; and the scores.
        Live, the bent escapes are scored only for the BLOCK candidates first in
        `order` and the continuations of a bent run (cont): that bounds their cost
        where nothing is viable, and a sent bent escape's continuation is always
        among them."""
        score = np.full(cand.shape[0], -np.inf)
        if not near:                            # only a threat's flees to keep (FLEE)
            score[order] = 0.0
            return (int(order[0]) if order.size else -1), score
        if response is None:
            reserve = -1
            for rank, k in enumerate(order):
                score[k] = _scores(p_m[i], cand[k][None], dt_s, v_min, omega, near, thr,
                                   band, bent_ok(near))[0]
                if score[k] >= 0.0:
                    if rank < n_ok or n_ok == 0:
                        return int(k), score
                    if reserve < 0:
                        reserve = int(k)
            return reserve, score
        field, start = lag
        bendable = np.concatenate([order[:BLOCK], cont])
        return lagged_pick(score, order, n_ok, lambda block, deep: lagged_scores(
            p_m[i], v_prev_mps[i], cand[block], dt_s, limits, near, thr, _min_distances,
            response, MAX_TURN_STARTS + 1 if deep else SHALLOW_STARTS,
            DEEP_STRIDE if deep else 1, field,
            shallow_best=score[block] if deep else None, start=start,
            bends=lagged_bends(near), bent_rows=np.isin(block, bendable))), score

    for i in range(out.shape[0]):
        c = out[i]
        s_c = math.hypot(c[0], c[1])
        s_prev = math.hypot(v_prev_mps[i, 0], v_prev_mps[i, 1])
        if s_c < _HEADING_EPS_MPS or s_prev < _HEADING_EPS_MPS:
            continue
        near = near_of(i, c, s_c, s_prev)
        threats = threats_of(i, c)
        if near is None and not threats:
            continue
        near = near or []
        lag = lag_of(i, near)
        # a moving threat that can reach the UAV's flees: c must leave one
        # (escape_flee.py), clear of it moving and of the static obstacles near
        fleeing = bool(threats)
        flee_obs = [o for o in near if o.id not in mover_ids] + threats if fleeing else []
        if not near:                            # a threat near its flees alone
            viable = True
        elif response is None:                  # c, on every turn start (chunked)
            viable = _scores(p_m[i], c[None], dt_s, v_min, omega, near, thr, band,
                             bent_ok(near))[0] >= 0
        else:
            viable = lagged_scores(p_m[i], v_prev_mps[i], c[None], dt_s, limits, near, thr,
                                   _min_distances, response, field=lag[0],
                                   start=lag[1], bends=lagged_bends(near))[0] >= 0
        if viable and fleeing:
            viable = flee_of(i, c[None], flee_obs, lag)[0] >= 0
        if viable:
            continue
        cand, cont = candidates_of(i, c)
        if fleeing:
            cand = np.concatenate([cand, flee_candidates(v_prev_mps[i], dt_s, omega,
                                                         limits.v_max_mps, N_HEADINGS)])
        sp = None if spacing_m is None else team_scores(
            i, cand, p_m, np.concatenate([out[:i], cmd_mps[i:]]), spacing_m, far_m,
            horizon_s, limits.v_max_mps)
        order, n_ok = candidate_order(cand, c, sp)
        if fleeing:                             # only candidates that can still flee
            flees = flee_of(i, cand, flee_obs, lag)
            keep = flees[order] >= 0
            n_ok = int(keep[:n_ok].sum())
            order = order[keep]
        pick, score = choose(i, cand, order, n_ok, near, lag, cont)
        if pick < 0 and fleeing:
            out[i] = cand[int(np.argmax(flees))]   # a threat left no escape: the best flee
        else:
            out[i] = cand[pick if pick >= 0 else int(np.argmax(score))]
        changed[i] = True
    if spacing_m is None or out.shape[0] < 2:
        return out, changed
    # a UAV the guard left alone gives way, over the horizon, to the UAVs before it (its
    # IIFDS leaders: their virtual spheres are soft beside a real obstacle) and to every
    # guarded one (a UAV held to its escape cannot give way itself; the leaders' IIFDS
    # does not see their followers), at the commands decided for them
    # the pairs no command can bring within spacing_m (nor, with far_m, past far_m) over
    # the horizon: `team_scores` would return None for them (the same bounds, once)
    reach = 2.0 * limits.v_max_mps * horizon_s
    d_now = np.linalg.norm(p_m[:, None] - p_m[None], axis=2)
    idle = d_now >= spacing_m + reach
    if far_m is not None:
        idle &= d_now + reach < far_m - guard_team.FAR_MARGIN_M

    def give_way(i: int, rows: NDArray[np.int64]) -> None:
        """UAV i (rows[0]) takes the viable candidate that keeps the spacing to rows[1:]
        at their decided commands, nearest c, else the one that keeps the most, if more
        than c; c is left when it keeps the spacing already or nothing keeps more."""
        c = out[i]
        s_c = math.hypot(c[0], c[1])
        s_prev = math.hypot(v_prev_mps[i, 0], v_prev_mps[i, 1])
        if s_c < _HEADING_EPS_MPS or s_prev < _HEADING_EPS_MPS:
            return
        if rows.size < 2 or idle[i, rows[1:]].all():
            return
        sp_c = team_scores(0, c[None], p_m[rows], out[rows], spacing_m, far_m, horizon_s,
                           limits.v_max_mps)
        if sp_c is None or sp_c[0] >= 0.0:
            return
        cand, cont = candidates_of(i, c)
        sp = team_scores(0, cand, p_m[rows], out[rows], spacing_m, far_m, horizon_s,
                         limits.v_max_mps)
        better = sp > sp_c[0]                   # only what keeps more than c does
        if movers:              # and no nearer a moving threat than thr, or than c goes
            mv = mover_margins(p_m[i], np.concatenate([c[None], cand]), movers,
                               lap_s, thr, limits.v_max_mps)
            if mv is not None:
                better &= mv[1:] >= min(thr, mv[0])
        if not better.any():
            return
        near = near_of(i, c, s_c, s_prev)
        threats = threats_of(i, c)
        lag = lag_of(i, near or []) if near or (threats and response is not None) else None
        if threats:             # and a flee left, as c leaves one (it was not refused)
            flee_obs = [o for o in near or [] if o.id not in mover_ids] + threats
            better[better] = flee_of(i, cand[better], flee_obs, lag) >= 0.0
            if not better.any():
                return
        order, n_ok = candidate_order(cand[better], c, sp[better])
        order = np.flatnonzero(better)[order]
        pick = (int(order[0]) if near is None
                else choose(i, cand, order, n_ok, near, lag, cont)[0])
        if pick < 0:                            # c: viable, the nearest to itself
            return
        out[i] = cand[pick]                     # (not `changed`: no obstacle refused c)

    idx = np.arange(out.shape[0])
    for i in np.flatnonzero(~changed):
        yields = np.flatnonzero(changed | (idx < i))
        give_way(i, np.concatenate([[i], yields[yields != i]]))
    if GIVE_WAY_BACK:
        # a UAV that could not give way (held between an obstacle and a mate, or too
        # slow): the unguarded team-mates still breaking the spacing to it (its leaders)
        # give way in turn, to every mate; a pair clear after the first pass is left
        for i in np.flatnonzero(~changed):
            give_way(i, np.concatenate([[i], idx[idx != i]]))
    return out, changed
