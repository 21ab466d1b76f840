"""Whole generated worlds (tests/worlds.py: other team sizes, starts, target motions,
random fields and threats, none of them a paper scenario): the rule itself, and whether
every run keeps every constraint. The worlds known to fail are strict xfails with what
fails, so a fix shows up as XPASS (docs/iifds.md, "Overlapping models")."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from companion import metrics as M
from companion.scenario.checks import check_scenario
from companion.sim import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))   # --import-mode=importlib
from worlds import generated_world, overlapping_models  # noqa: E402

WORLDS = range(12)
#: the planners judged: the scenario's defaults (the escape guard and its crease closing
#: on) and the paper's planner alone (both off)
PLANNERS = {"defaults": {},
            "paper": {"avoidance.escape_guard": False}}
#: (world, rolling) → what breaks with the paper's planner, measured on this code
#: (scripts/sweep_worlds.py --set avoidance.escape_guard=false)
FAILING: dict[tuple[int, bool], str] = {
    (2, True): "uav1 77 m inside the buffer of random2 (random2/random8 models overlap)",
    (2, False): "uav1 48 m inside random8 (the crease between overlapping random2/random8)",
    (7, False): "uav1 31 m inside the buffer of random2 (random2/random7 overlap)",
    (8, True): "uav2 11 m inside the buffer of random4 (random4/random7 models overlap)",
    (8, False): "uav2 15 m inside random4 (random4/random7 models overlap)",
    (10, False): "uav2 18 m inside the buffer of random7",
    (11, True): "uav1 inside the buffer of random4 (10 overlapping pairs)",
    (11, False): "uav1 inside the buffer of random2 (10 overlapping pairs)",
}
#: the same with the defaults: none of worlds 0-11 (the guard keeps every static buffer
#: and, with the creases closed, every run keeps every constraint; docs/iifds.md)
FAILING_DEFAULTS: dict[tuple[int, bool], str] = {}


def _cases():
    for planner in PLANNERS:
        failing = FAILING if planner == "paper" else FAILING_DEFAULTS
        for w in WORLDS:
            for rolling in (False, True):
                why = failing.get((w, rolling))
                marks = [pytest.mark.xfail(strict=True, reason=why)] if why else []
                yield pytest.param(w, rolling, planner, marks=marks,
                                   id=f"world{w}-{'rolling' if rolling else 'off'}-{planner}")


def test_the_rule_draws_valid_varied_worlds_reproducibly() -> None:
    seen_sizes, seen_kinds, draws = set(), set(), []
    for w in range(30):
        sc, n_draws, data = generated_world(w)
        again = generated_world(w)[2]
        assert data == again                                    # the seed is the world
        assert not [f for f in check_scenario(sc) if f.level == "error"]
        starts = np.array([u.start_m for u in sc.uavs])
        d = np.linalg.norm(starts[:, None] - starts[None], axis=-1)[np.triu_indices(len(starts), 1)]
        assert d.min() >= sc.cooperation.d_safe_m and d.max() <= sc.cooperation.d_inf_m
        seen_sizes.add(len(sc.uavs))
        pos = data["target"]["position"][0]
        seen_kinds.add("circle" if "cos" in str(pos) else "line" if "*t" in str(pos)
                       else "static")
        draws.append(n_draws)
    assert seen_sizes == {2, 3, 4, 5} and seen_kinds == {"static", "line", "circle"}
    assert np.mean(draws) < 1.5, draws                          # the rule rejected little


def test_most_worlds_hold_overlapping_obstacle_models() -> None:
    """What the overlap warning finds in the generated fields (the failures' cause)."""
    counts = [len(overlapping_models(generated_world(w)[0])) for w in WORLDS]
    assert sum(c > 0 for c in counts) >= len(counts) // 2, counts


@pytest.mark.slow
@pytest.mark.parametrize("world, rolling, planner", list(_cases()))
def test_generated_world_keeps_every_constraint(world: int, rolling: bool,
                                                planner: str) -> None:
    sc = generated_world(world, rolling=rolling, overrides=PLANNERS[planner])[0]
    assert sc.avoidance.escape_guard == (planner == "defaults")
    assert sc.avoidance.close_creases == (planner == "defaults")
    m = M.run_metrics(simulate(sc))
    for uid, u in m["uav"].items():
        assert u["min_clearance_m"] >= sc.avoidance.buffer_m, (uid, u["violations"][:3])
        assert u["feasible"], (uid, u["violations"][:3])
    assert not m["spacing_violations"], m["spacing_violations"][:3]
    assert m["feasible"]


@pytest.mark.slow
def test_merging_overlaps_keeps_world_2_clear() -> None:
    """World 2, rolling off: uav1 slides along random2 into random8 (their models
    overlap) and ends 48 m inside random8 with the paper's planner (the strict xfail
    above); with `avoidance.merge_overlaps` instead of the guard the pair is one convex
    model and every constraint holds."""
    sc = generated_world(2, rolling=False, overrides={"avoidance.merge_overlaps": True,
                                                      "avoidance.escape_guard": False})[0]
    m = M.run_metrics(simulate(sc))
    assert m["feasible"], {u: x["violations"][:2] for u, x in m["uav"].items()}
    assert min(u["min_clearance_m"] for u in m["uav"].values()) >= sc.avoidance.buffer_m


#: the escape guard without its crease closing
GUARD_ALONE = {"avoidance.escape_guard": True, "avoidance.close_creases": False}
#: failing runs of the paper's planner the guard alone fixes outright
#: (scripts/sweep_worlds.py --set avoidance.close_creases=false; the rest fail on spacing
#: or a moving threat; (2, True) splits past d_inf unless the guard's spacing judges
#: d_inf too, (2, False) by 1.9 m unless it judges d_inf 10 m short); with the creases
#: closed as well (the defaults) all of them keep every constraint
#: (test_generated_world_keeps_every_constraint)
GUARD_FIXES = {(2, False), (2, True), (7, False), (8, False), (8, True), (10, False),
               (11, True)}


def _static_buffers_kept_and_feasible_iff(world: int, rolling: bool, overrides: dict,
                                          fixes: set[tuple[int, bool]]) -> None:
    """World `world` with `overrides`: every UAV keeps every static obstacle's buffer, and
    the run keeps every constraint exactly when (world, rolling) is in `fixes`."""
    sc = generated_world(world, rolling=rolling, overrides=overrides)[0]
    m = M.run_metrics(simulate(sc))
    static = [o.id for o in sc.obstacles if o.is_static]
    for uid, u in m["uav"].items():
        worst = min(u["min_clearance_by_obstacle_m"][oid] for oid in static)
        assert worst >= sc.avoidance.buffer_m, (uid, u["violations"][:3])
    assert m["feasible"] == ((world, rolling) in fixes), (
        [u["violations"][:2] for u in m["uav"].values()], m["spacing_violations"][:2])


@pytest.mark.slow
@pytest.mark.parametrize("world, rolling", sorted(FAILING),
                         ids=[f"world{w}-{'rolling' if r else 'off'}" for w, r in sorted(FAILING)])
def test_the_escape_guard_keeps_every_failing_world_off_the_static_obstacles(
        world: int, rolling: bool) -> None:
    """Every run above that enters a static obstacle's buffer keeps it with
    `avoidance.escape_guard` (the static invariance of companion/planner/escape_guard.py),
    and the runs in GUARD_FIXES keep every constraint."""
    _static_buffers_kept_and_feasible_iff(world, rolling, GUARD_ALONE, GUARD_FIXES)


@pytest.mark.slow
def test_closing_the_crease_ends_the_team_splitting_stall_of_world_59() -> None:
    """World 59, rolling off: with the guard alone uav3 is turned away from the seam
    between random5 and random6 (127 m apart, models overlapping) and comes back to it
    until the end, beyond d_inf from uav1 (by 1.7 km before the give-way back; 143 m
    since, the team turning back for it); with the crease closed it goes round with the
    team and every constraint holds."""
    alone = M.run_metrics(simulate(generated_world(59, rolling=False,
                                                   overrides=GUARD_ALONE)[0]))
    assert [v["what"] for v in alone["spacing_violations"]][:1] == ["spacing(uav1-uav3) > d_inf"]
    assert alone["spacing_violations"][0]["by"] > 100.0
    sc = generated_world(59, rolling=False)[0]                  # the defaults
    m = M.run_metrics(simulate(sc))
    assert m["feasible"], (m["spacing_violations"][:2],
                           [u["violations"][:2] for u in m["uav"].values()])


def _worst_threat_intrusion_m(sc, run) -> float:
    """How far (m) the team got inside the buffer of any moving threat (0: never)."""
    m = M.run_metrics(run)
    movers = [o.id for o in sc.obstacles if not o.is_static]
    least = min(u["min_clearance_by_obstacle_m"][oid] for u in m["uav"].values()
                for oid in movers)
    return max(0.0, sc.avoidance.buffer_m - least)


@pytest.mark.parametrize("world", [38, 111])
def test_moving_threats_no_longer_press_uavs_deep_into_their_buffers(world: int) -> None:
    """Worlds 38 and 111 (rolling off): a moving threat closes on UAVs flying past static
    obstacles. With moving threats left to the IIFDS flow (`avoidance.guard_movers =
    false`) the team goes 300-340 m inside a threat's buffer; with the default, where the
    escape guard keeps an escape from each threat as it stands now and a flee from it as
    it moves, not at all (the snapshot alone left 10-34 m; docs/iifds.md, "The guard and
    moving threats", "Fleeing a threat")."""
    runs = {}
    for on in (True, False):
        sc = generated_world(world, rolling=False,
                             overrides={"avoidance.guard_movers": on})[0]
        runs[on] = _worst_threat_intrusion_m(sc, simulate(sc))
    assert runs[False] > 250.0, runs
    assert runs[True] == 0.0, runs


def _with_and_without(sc, monkeypatch, module, name: str, value) -> tuple[dict, dict]:
    """The metrics of sc with the defaults, asserted feasible, and of the same run with
    module.name set to value (a rule switched off)."""
    m = M.run_metrics(simulate(sc))
    assert m["feasible"], ([u["violations"][:2] for u in m["uav"].values()],
                           m["spacing_violations"][:2])
    monkeypatch.setattr(module, name, value)
    return m, M.run_metrics(simulate(sc))


def test_a_gap_the_straight_escapes_refuse_is_flown_on_a_bent_one(monkeypatch) -> None:
    """World 164 (held out from the worlds the guard was designed on), rolling off: uav1
    meets a gap between random1 and random2 that the flow crosses 83 m from the nearer
    (the paper's planner alone). With the straight escapes only, every escape of the
    flow's command met a wall, the guard turned uav1 away and it circled at v_min in
    front of the gap for 100 s, until threat1 swept it 195 m into its buffer (now it
    flees threat1 at the last moment, escape_flee.py, 1.5 m outside the buffer); with
    the bent escapes (escape_paths.BENDS) it goes through, threat1 never comes within
    200 m and the run keeps every constraint (docs/iifds.md, "Bent escapes"). Measured
    with d_safe judged exactly, as it was then: judged 5 m long (guard_team.NEAR_MARGIN_M,
    the default since) the straight-only run passes threat1 162 m off."""
    import companion.planner.escape_paths as eg
    from companion.planner import guard_team

    monkeypatch.setattr(guard_team, "NEAR_MARGIN_M", 0.0)
    m, straight = _with_and_without(generated_world(164, rolling=False)[0], monkeypatch,
                                    eg, "BENDS", ())
    assert m["uav"]["uav1"]["min_clearance_by_obstacle_m"]["threat1"] > 200.0
    assert straight["uav"]["uav1"]["min_clearance_by_obstacle_m"]["threat1"] < 100.0


def test_a_threat_that_sweeps_over_a_circling_uav_is_fled(monkeypatch) -> None:
    """World 186 (held out), rolling off: the flow takes uav1 at 64 m/s towards threat2, a
    439 m cylinder coming at 12 m/s. With the threat judged only as it stands, the guard
    turned uav1 away at v_min on escapes that circle for ever, and threat2 swept over it,
    107 m into its buffer; with the flees (escape_flee.py: the turn, then v_max away,
    the threat moving) the flow's command is refused while a flee is left, and the run
    keeps every constraint (docs/iifds.md, "Fleeing a threat")."""
    from companion.planner import escape_guard

    _, snapshot = _with_and_without(generated_world(186, rolling=False)[0], monkeypatch,
                                    escape_guard, "FLEE", False)
    assert snapshot["uav"]["uav1"]["min_clearance_by_obstacle_m"]["threat2"] < -40.0


def test_a_leader_gives_way_to_a_follower_held_at_an_obstacle(monkeypatch) -> None:
    """World 80, rolling on: uav3 circles at v_min 60–90 m off random2 while uav1, its
    leader, comes at it at 70 m/s; uav3's give-way keeps nothing (a turn away is into
    random2) and uav1, before it in the team, never gave way to it: 19 m inside d_safe
    (4.9 m since d_safe is judged 5 m long, guard_team.NEAR_MARGIN_M). With the give-way
    back (escape_guard.GIVE_WAY_BACK) uav1 gives way to it and the run keeps every
    constraint (docs/iifds.md, "The give-way back")."""
    from companion.planner import escape_guard

    _, one_way = _with_and_without(generated_world(80, rolling=True)[0], monkeypatch,
                                   escape_guard, "GIVE_WAY_BACK", False)
    assert [v["what"] for v in one_way["spacing_violations"]][:1] == [
        "spacing(uav1-uav3) < d_safe"]
    assert one_way["spacing_violations"][0]["by"] > 1.0


def test_d_inf_is_judged_short_of_itself(monkeypatch) -> None:
    """World 192 (held out), rolling on: uav4 skims random5 at v_min while uav1 flies on
    round the target at 65 m/s. The guard's 4 s straight-line look-ahead sees the split
    only at 1860 m, and a give-way that just keeps d_inf on that model flew it 3.7 m past
    d_inf. Judged FAR_MARGIN_M = 10 m short (guard_team.py), the run keeps every
    constraint (docs/iifds.md, "d_inf judged short"). Measured with the flees kept by the
    buffer + 1 m, as they were then: kept a step ahead (escape_guard.FLEE_STEPS, the
    default since), uav4 is held 10 m farther from threat1 later on, between random6 and
    random8, and uav2–uav4 go 3.0 m past d_inf at t = 73 s (docs/iifds.md, "A flee kept a
    step ahead")."""
    from companion.planner import escape_guard, guard_team

    monkeypatch.setattr(escape_guard, "FLEE_STEPS", 0.0)
    _, exact = _with_and_without(generated_world(192, rolling=True)[0], monkeypatch,
                                 guard_team, "FAR_MARGIN_M", 0.0)
    assert [v["what"] for v in exact["spacing_violations"]][:1] == [
        "spacing(uav1-uav4) > d_inf"]


def test_d_safe_is_judged_long_of_itself(monkeypatch) -> None:
    """World 156 (held out), rolling on: the guard's straight-line look-ahead judged
    d_safe exactly, and a give-way that kept d_safe on that model let uav3 and uav5 come
    0.3 m inside it at t = 67 s as their paths curved. Judged NEAR_MARGIN_M = 5 m long
    (guard_team.py), the run keeps every constraint (docs/iifds.md, "d_safe judged
    long")."""
    from companion.planner import guard_team

    _, exact = _with_and_without(generated_world(156, rolling=True)[0], monkeypatch,
                                 guard_team, "NEAR_MARGIN_M", 0.0)
    assert [v["what"] for v in exact["spacing_violations"]][:1] == [
        "spacing(uav3-uav5) < d_safe"]


def test_a_flee_is_kept_a_step_ahead(monkeypatch) -> None:
    """World 146, rolling off: the flow takes uav5 at 70 m/s at threat2, a cylinder coming
    at 12.8 m/s, and the guard lets it on while the command leaves a flee. Kept by the
    buffer + 1 m alone, the flee a command left was not there a step later: judged over
    a horizon one step longer, its run at v_max ended nearer random10, and no candidate
    kept one (0.65 m → −2.2 m); uav5 went 2.5 m into threat2's buffer. Kept by
    v_max × the step more (escape_guard.FLEE_STEPS), the run keeps every constraint
    (docs/iifds.md, "A flee kept a step ahead")."""
    from companion.planner import escape_guard

    _, edge = _with_and_without(generated_world(146, rolling=False)[0], monkeypatch,
                                escape_guard, "FLEE_STEPS", 0.0)
    assert edge["uav"]["uav5"]["min_clearance_by_obstacle_m"]["threat2"] < 60.0 - 1.0
