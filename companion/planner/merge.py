"""Overlapping static cylinders as one model: the option `avoidance.merge_overlaps`.

Where two obstacles' planner models (buffer and λ_d included) overlap, Table 1's blend
of their two eq. (20) modulations is not impenetrable in the concave crease between
them, and fixed wings have flown into it (docs/iifds.md, "Overlapping models"). With the
option on, each cluster of static vertical cylinders whose models overlap (pairwise,
transitively) is replaced — in what the planner sees, not in what the clearance is judged
on — by one cylinder enclosing the cluster's true discs (built up pairwise from the
largest: exact for a pair, not minimal for three or more), from the lowest base to the
highest top. The union's crease is then inside one convex model. Other shapes and moving
obstacles are left as they are. Off by default: the model is conservative (it closes
gaps narrower than the buffer) and it removes the concave trap the paper builds on
purpose in 6.2.

`models_overlap` is also the pre-run check's test (`scenario.checks.overlapping_models`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from companion.planner.obstacles import ObstacleState, build_field, gamma_normal

#: cylinders' signature → (ids merged, the merged models): static, the same every step
_CACHE: dict[tuple, tuple[frozenset[str], tuple[ObstacleState, ...]]] = {}
_CACHE_MAX = 64


def models_overlap(a: ObstacleState, b: ObstacleState, expansion: float, buffer_m: float,
                   top_m: float = 3000.0) -> bool:
    """Whether some point of the vertical strip over the segment between a's and b's
    reference points (heights 0 … 1.2 top_m) is inside both planner models."""
    reach = sum(max(s.radius_m or 0.0, max(s.size_m or (0.0,)), s.height_m or 0.0)
                for s in (a, b))
    if float(np.linalg.norm(a.reference_m - b.reference_m)) > 2.0 * (reach + 2.0 * buffer_m):
        return False                                   # generous: cannot touch
    field = build_field([a, b], expansion, buffer_m)
    s = np.linspace(0.0, 1.0, 201)[:, None]
    line = a.reference_m[None] * (1.0 - s) + b.reference_m[None] * s
    heights = np.linspace(0.0, 1.2 * top_m, 31)
    pts = (line[None] + heights[:, None, None] * np.array([0.0, 0.0, 1.0])).reshape(-1, 3)
    gam = gamma_normal(field, pts)[0]
    return bool(((gam[:, 0] < 1.0) & (gam[:, 1] < 1.0)).any())


def _enclose(c1: np.ndarray, r1: float, c2: np.ndarray, r2: float) -> tuple[np.ndarray, float]:
    """The smallest disc containing discs (c1, r1) and (c2, r2)."""
    d = float(np.hypot(*(c2 - c1)))
    if d + r2 <= r1:
        return c1, r1
    if d + r1 <= r2:
        return c2, r2
    r = 0.5 * (d + r1 + r2)
    return c1 + (c2 - c1) * ((r - r1) / d), r


def _clusters(cyl: list[ObstacleState], expansion: float, buffer_m: float
              ) -> tuple[tuple[str, ...], ...]:
    parent = list(range(len(cyl)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    top = max([float(c.reference_m[2]) + float(c.height_m or 0.0) for c in cyl] + [0.0])
    for i, a in enumerate(cyl):
        for j in range(i + 1, len(cyl)):
            if find(i) != find(j) and models_overlap(a, cyl[j], expansion, buffer_m, top):
                parent[find(i)] = find(j)
    groups: dict[int, list[str]] = {}
    for i, c in enumerate(cyl):
        groups.setdefault(find(i), []).append(c.id)
    return tuple(tuple(g) for g in groups.values() if len(g) > 1)


def merged_cylinder(members: Sequence[ObstacleState]) -> ObstacleState:
    """One static cylinder enclosing the true shapes of `members` (cylinders)."""
    ordered = sorted(members, key=lambda s: (-float(s.radius_m or 0.0), s.id))
    c, r = ordered[0].reference_m[:2].copy(), float(ordered[0].radius_m or 0.0)
    for s in ordered[1:]:
        c, r = _enclose(c, r, s.reference_m[:2], float(s.radius_m or 0.0))
    z0 = min(float(s.reference_m[2]) for s in members)
    z1 = max(float(s.reference_m[2]) + float(s.height_m or 0.0) for s in members)
    return ObstacleState(id="+".join(s.id for s in members), shape="cylinder",
                         reference_m=np.array([c[0], c[1], z0]), velocity_mps=np.zeros(3),
                         radius_m=r * (1.0 + 1e-9), height_m=max(z1 - z0, 1e-6))


def merge_overlapping(states: Sequence[ObstacleState], expansion: float, buffer_m: float
                      ) -> tuple[ObstacleState, ...]:
    """`states` with every cluster of static cylinders whose models overlap replaced by
    `merged_cylinder` of the cluster (appended after the others, in cluster order); the
    input tuple's states when nothing merges. Clusters and their merged models are cached
    on the cylinders' ids, positions and sizes (built once, not every sub-step)."""
    cyl = [s for s in states if s.shape == "cylinder" and not s.velocity_mps.any()]
    if len(cyl) < 2:
        return tuple(states)
    key = (expansion, buffer_m) + tuple(
        (s.id, *map(float, s.reference_m), float(s.radius_m or 0.0), float(s.height_m or 0.0))
        for s in cyl)
    hit = _CACHE.get(key)
    if hit is None:
        groups = _fixpoint(cyl, expansion, buffer_m)
        by_id = {s.id: s for s in cyl}
        hit = (frozenset(i for g in groups for i in g),
               tuple(merged_cylinder([by_id[i] for i in g]) for g in groups))
        if len(_CACHE) >= _CACHE_MAX:
            _CACHE.clear()
        _CACHE[key] = hit
    merged, models = hit
    if not models:
        return tuple(states)
    return tuple(s for s in states if s.id not in merged) + models


def _fixpoint(cyl: list[ObstacleState], expansion: float, buffer_m: float
              ) -> tuple[tuple[str, ...], ...]:
    """Clusters until no two models overlap: an enclosing cylinder is larger than its
    members and can reach a cylinder none of them overlapped, so merge again (at most
    len(cyl) rounds; each round that merges removes a model)."""
    by_id = {s.id: s for s in cyl}
    groups: list[tuple[str, ...]] = [(s.id,) for s in cyl]
    for _ in range(len(cyl)):
        models = [by_id[g[0]] if len(g) == 1 else merged_cylinder([by_id[i] for i in g])
                  for g in groups]
        found = _clusters(models, expansion, buffer_m)
        if not found:
            break
        index = {m.id: g for m, g in zip(models, groups, strict=True)}
        joined = {mid for f in found for mid in f}
        groups = ([g for m, g in zip(models, groups, strict=True) if m.id not in joined]
                  + [tuple(i for mid in f for i in index[mid]) for f in found])
    return tuple(g for g in groups if len(g) > 1)


__all__ = ["merge_overlapping", "merged_cylinder", "models_overlap"]
