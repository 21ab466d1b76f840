"""The obstacle model of eq. (5): shapes → expanded superquadrics, Γ and ∇Γ, vectorised.

Owns `ObstacleState` (what the planner knows about one obstacle at one instant),
`ObstacleField` (W obstacles as eq. (5) parameter arrays), `build_field` (true shape +
buffer → an expanded model that provably CONTAINS the true shape grown by the buffer),
`virtual_spheres` (the cooperation's virtual obstacles) and `ObstacleField.moved` (the same
models at batched positions, for rollouts); re-exports `gamma` / `gamma_gradient` /
`gamma_normal` (evaluated in `companion.planner.obstacle_gamma`).

Eq. (5), in the mission ENU frame (x east, y north, z up, metres):
    Γ = |(x−x0)/a|^{2p} + |(y−y0)/b|^{2q} + |(z−z0)/c|^{2r},  Γ = 1 on the surface.
Powers are evaluated in log space (|d/a|^{2p} = exp(2p·log|d/a|)) and each term is capped,
so Γ stays finite (≤ GAMMA_MAX) for any exponent and any distance, and ∇Γ is finite
(exactly 0 at the centre). For the cone (`half_space`) the z term is one-sided: it is
|z−z0|/c above z0 and 0 below (the model continues straight down under the base).

The expansion rules and their containment proofs are in docs/iifds.md. The models are
memoised on the obstacles' dimensions (`_models`): a moving world keeps its shapes.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner import kernels as _k
from companion.planner.obstacle_gamma import gamma, gamma_gradient, gamma_normal

__all__ = [
    "BOX_EXPONENT",
    "CYLINDER_Z_EXPONENT",
    "GAMMA_MAX",
    "MARGIN_FRACTION",
    "SHAPES",
    "ObstacleField",
    "ObstacleState",
    "build_field",
    "gamma",
    "gamma_gradient",
    "gamma_normal",
    "virtual_spheres",
]

SHAPES = ("sphere", "cylinder", "cone", "box", "superquadric")

#: Γ is clamped to this (finite, far from float overflow even after a few sums).
GAMMA_MAX = _k.GAMMA_MAX

#: z exponent r of a cylinder's model (2r = 8): flat enough top/bottom to fit the
#: cylinder with a modest overshoot, soft enough that the normal turns smoothly over
#: the rim and the repulsion Γ^{-1/ρ} is still felt well outside the surface.
CYLINDER_Z_EXPONENT = 4.0
#: Share η of the "budget" Γ ≤ 1 given to the z term at the rim of a cylinder: the
#: radius grows by 1/√(1−η) (5.4 %), the half-height by η^{-1/(2r)} (33 %).
CYLINDER_RIM_SHARE = 0.1
#: p = q = r of a box's model (2p = 8); the half-sizes grow by 3^{1/(2p)} (14.7 %).
BOX_EXPONENT = 4.0
#: Margin added to the buffer, as a fraction of it: the model contains the true shape
#: grown by buffer_m·(1 + MARGIN_FRACTION).
MARGIN_FRACTION = 0.1


def _vec3(value: ArrayLike, what: str) -> NDArray[np.float64]:
    arr = np.array(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be 3 finite numbers, got {value!r}")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class ObstacleState:
    """One obstacle at one instant, as the planner sees it (ENU, metres, m/s).

    `reference_m` is `center` for sphere/box/superquadric and `base` for cylinder/cone
    (same dims as `ObstacleSpec`): `radius_m`/`height_m` for sphere, cylinder, cone;
    `size_m` (half-sizes a, b, c) for box and superquadric; `exponents` (p, q, r) for a
    superquadric. Arrays are converted to read-only float64 (3,).
    """

    id: str
    shape: str
    reference_m: NDArray[np.float64]
    velocity_mps: NDArray[np.float64]
    radius_m: float | None = None
    height_m: float | None = None
    size_m: tuple[float, float, float] | None = None
    exponents: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        where = f"obstacle {self.id!r}"
        if self.shape not in SHAPES:
            raise ValueError(f"{where}: shape {self.shape!r} is not one of {SHAPES}")
        object.__setattr__(self, "reference_m", _vec3(self.reference_m, f"{where}.reference_m"))
        object.__setattr__(
            self, "velocity_mps", _vec3(self.velocity_mps, f"{where}.velocity_mps")
        )
        need: tuple[str, ...] = {
            "sphere": ("radius_m",),
            "cylinder": ("radius_m", "height_m"),
            "cone": ("radius_m", "height_m"),
            "box": ("size_m",),
            "superquadric": ("size_m", "exponents"),
        }[self.shape]
        for key in need:
            value = getattr(self, key)
            if value is None:
                raise ValueError(f"{where}: a {self.shape} needs {key}")
            n = 3 if key in ("size_m", "exponents") else 1
            try:
                vals = np.atleast_1d(np.asarray(value, dtype=np.float64))
            except (TypeError, ValueError):
                vals = np.full(0, np.nan)
            if vals.shape != (n,) or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
                raise ValueError(f"{where}: {key} must be {n} finite number(s) > 0, got {value!r}")
            plain = tuple(float(x) for x in vals) if n == 3 else float(vals[0])
            object.__setattr__(self, key, plain)
        if self.shape == "superquadric" and min(self.exponents) < 0.5:  # type: ignore[arg-type]
            raise ValueError(
                f"{where}: exponents must be ≥ 0.5 (a convex superquadric), got "
                f"{self.exponents!r}: the buffer-containment rule needs convexity"
            )


@dataclass(frozen=True, eq=False)
class ObstacleField:
    """W obstacles as eq. (5) parameters; every array has W rows (W may be 0).

    center_m (W, 3), axes_m (W, 3) = (a, b, c) > 0, exponents (W, 3) = (p, q, r) > 0,
    velocity_mps (W, 3), half_space (W,) bool: the z term is one-sided (cone); virtual
    (W,) bool (default all False): the obstacle is another UAV's virtual sphere (section
    4.2.1), which `iifds.modulate` applies before the real ones (see there).
    `moved` gives a copy whose centres/velocities are (..., W, 3) (batched rollouts).
    """

    ids: tuple[str, ...]
    center_m: NDArray[np.float64]
    axes_m: NDArray[np.float64]
    exponents: NDArray[np.float64]
    velocity_mps: NDArray[np.float64]
    half_space: NDArray[np.bool_]
    virtual: NDArray[np.bool_] | None = None
    # derived, for the hot path
    _two_p: NDArray[np.float64] = field(init=False, repr=False)
    _grad_log_scale: NDArray[np.float64] = field(init=False, repr=False)
    _two_p_minus_1: NDArray[np.float64] = field(init=False, repr=False)
    _any_half_space: bool = field(init=False, repr=False)

    def __post_init__(self) -> None:
        w = len(self.ids)
        arrays: dict[str, NDArray[Any]] = {}
        for name in ("center_m", "axes_m", "exponents", "velocity_mps"):
            arr = np.array(getattr(self, name), dtype=np.float64).reshape(-1, 3) if w else (
                np.zeros((0, 3))
            )
            if arr.shape != (w, 3) or not np.all(np.isfinite(arr)):
                raise ValueError(f"ObstacleField.{name} must be finite ({w}, 3), got {arr.shape}")
            arrays[name] = arr
        if np.any(arrays["axes_m"] <= 0) or np.any(arrays["exponents"] <= 0):
            raise ValueError("ObstacleField: axes_m and exponents must be > 0")
        hs = np.array(self.half_space, dtype=bool).reshape(-1)
        if hs.shape != (w,):
            raise ValueError(f"ObstacleField.half_space must be ({w},), got {hs.shape}")
        arrays["half_space"] = hs
        virt = np.zeros(w, dtype=bool) if self.virtual is None else np.array(
            self.virtual, dtype=bool).reshape(-1)
        if virt.shape != (w,):
            raise ValueError(f"ObstacleField.virtual must be ({w},), got {virt.shape}")
        arrays["virtual"] = virt
        two_p = 2.0 * arrays["exponents"]
        arrays["_two_p"] = two_p
        arrays["_two_p_minus_1"] = two_p - 1.0
        arrays["_grad_log_scale"] = np.log(two_p / arrays["axes_m"])
        for name, arr in arrays.items():
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "ids", tuple(self.ids))
        object.__setattr__(self, "_any_half_space", bool(hs.any()))

    @classmethod
    def _trusted(cls, ids: tuple[str, ...], center_m: NDArray[np.float64],
                 axes_m: NDArray[np.float64], exponents: NDArray[np.float64],
                 velocity_mps: NDArray[np.float64], half_space: NDArray[np.bool_],
                 derived: tuple[NDArray[np.float64], ...] | None = None,
                 virtual: NDArray[np.bool_] | None = None,
                 any_half_space: bool | None = None) -> ObstacleField:
        """A field from arrays already known to be valid (built here from validated
        states or fields): no checks, no copies. derived = (_two_p, _two_p_minus_1,
        _grad_log_scale) when known; virtual None = none virtual; any_half_space =
        half_space.any() when known."""
        out = object.__new__(cls)
        if derived is None:
            two_p = 2.0 * exponents
            derived = (two_p, two_p - 1.0, np.log(two_p / axes_m))
        # one dict update instead of a frozen __setattr__ per field (the hot path)
        out.__dict__.update(
            ids=ids, center_m=center_m, axes_m=axes_m, exponents=exponents,
            velocity_mps=velocity_mps, half_space=half_space,
            virtual=np.zeros(len(ids), dtype=bool) if virtual is None else virtual,
            _two_p=derived[0], _two_p_minus_1=derived[1], _grad_log_scale=derived[2],
            _any_half_space=bool(half_space.any()) if any_half_space is None
            else any_half_space)
        return out

    @property
    def size(self) -> int:
        """W, the number of obstacles."""
        return len(self.ids)

    @classmethod
    def empty(cls) -> ObstacleField:
        """A field with no obstacles (W = 0)."""
        z = np.zeros((0, 3))
        return cls((), z, z, z, z, np.zeros(0, dtype=bool))

    def moved(self, center_m: ArrayLike, velocity_mps: ArrayLike) -> ObstacleField:
        """The same models at other centres/velocities, optionally batched.

        center_m, velocity_mps: (..., W, 3), e.g. (B, W, 3) for B candidate rollouts, to be
        evaluated with points (B, 3) (`gamma`, `modulate` broadcast `points[..., None, :]`
        against them). Shapes, exponents and half_space are unchanged.
        """
        c = np.asarray(center_m, dtype=np.float64)
        v = np.asarray(velocity_mps, dtype=np.float64)
        w = self.size
        if c.shape[-2:] != (w, 3) or v.shape[-2:] != (w, 3):
            raise ValueError(
                f"ObstacleField.moved: center_m {c.shape} and velocity_mps {v.shape} must "
                f"end in ({w}, 3)"
            )
        out = copy.copy(self)
        object.__setattr__(out, "center_m", c)
        object.__setattr__(out, "velocity_mps", v)
        return out

    def select(self, idx: NDArray[np.intp]) -> ObstacleField:
        """The obstacles at indices idx (in that order), batched centres and velocities
        kept (e.g. the real or the virtual ones of a field)."""
        ids = tuple(self.ids[int(i)] for i in idx)
        return ObstacleField._trusted(
            ids, self.center_m[..., idx, :], self.axes_m[idx], self.exponents[idx],
            self.velocity_mps[..., idx, :], self.half_space[idx],
            (self._two_p[idx], self._two_p_minus_1[idx], self._grad_log_scale[idx]),
            np.asarray(self.virtual, dtype=bool)[idx])

    def concat(self, other: ObstacleField) -> ObstacleField:
        """This field's obstacles followed by `other`'s (e.g. real + virtual).

        Either may be `moved` (batched centres/velocities): the batch shapes broadcast.
        """
        c1, c2 = self.center_m, other.center_m
        v1, v2 = self.velocity_mps, other.velocity_mps
        batched = max(c1.ndim, c2.ndim, v1.ndim, v2.ndim) > 2
        base = ObstacleField._trusted(
            self.ids + other.ids,
            np.concatenate([_first(c1), _first(c2)]),
            np.concatenate([self.axes_m, other.axes_m]),
            np.concatenate([self.exponents, other.exponents]),
            np.concatenate([_first(v1), _first(v2)]),
            np.concatenate([self.half_space, other.half_space]),
            tuple(np.concatenate([a, b]) for a, b in (
                (self._two_p, other._two_p), (self._two_p_minus_1, other._two_p_minus_1),
                (self._grad_log_scale, other._grad_log_scale))),
            np.concatenate([self.virtual, other.virtual]),
        )
        if not batched:
            return base
        lead = np.broadcast_shapes(c1.shape[:-2], c2.shape[:-2], v1.shape[:-2], v2.shape[:-2])

        def cat(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.concatenate([np.broadcast_to(a, lead + a.shape[-2:]),
                                   np.broadcast_to(b, lead + b.shape[-2:])], axis=-2)

        return base.moved(cat(c1, c2), cat(v1, v2))


def _first(arr: NDArray[np.float64]) -> NDArray[np.float64]:
    """The (W, 3) first row of a possibly batched (..., W, 3) array."""
    return arr.reshape((-1,) + arr.shape[-2:])[0] if arr.ndim > 2 else arr


@functools.lru_cache(maxsize=4096)
def _model(shape: str, r: float | None, h: float | None,
           size: tuple[float, float, float] | None, ex: tuple[float, float, float] | None,
           lam: float, grow_m: float
           ) -> tuple[tuple[float, float, float], tuple[float, ...], tuple[float, ...], bool]:
    """(centre offset from the reference point, axes, exponents, half_space) of a model
    containing the true shape ⊕ ball(grow_m); plain floats, memoised on the dimensions
    (an obstacle keeps its dimensions while it moves). Shape "virtual": a sphere of
    radius r that is its own model (no expansion, as `virtual_spheres`)."""
    if shape == "virtual":
        return (0.0, 0.0, 0.0), (r, r, r), (1.0, 1.0, 1.0), False  # type: ignore[return-value]
    if shape == "sphere":
        a = max(lam * r, r + grow_m)  # type: ignore[operator]
        return (0.0, 0.0, 0.0), (a, a, a), (1.0, 1.0, 1.0), False
    if shape == "cylinder":
        rz = CYLINDER_Z_EXPONENT
        eta = CYLINDER_RIM_SHARE
        # bounding cylinder of the grown shape, then fit its rim: (A/a)² + (C/c)^{2r} = 1
        big_a = max(lam * r, r + grow_m)  # type: ignore[operator]
        big_c = max(lam * h / 2.0, h / 2.0 + grow_m)  # type: ignore[operator]
        a = big_a / math.sqrt(1.0 - eta)
        c = big_c * eta ** (-1.0 / (2.0 * rz))
        return (0.0, 0.0, h / 2.0), (a, a, c), (1.0, 1.0, rz), False  # type: ignore[operator]
    if shape == "cone":
        slant = math.hypot(r, h)  # type: ignore[arg-type]
        # the grown cone lies in the cone whose faces are pushed out by grow_m and whose
        # base is lowered by grow_m; the paraboloid ρ²/a² + (z−z0)/c = 1 through that
        # cone's base rim and apex contains it.
        r_base = r + (r / h) * grow_m + grow_m * slant / h  # type: ignore[operator]
        h_cone = h + grow_m + grow_m * slant / r  # type: ignore[operator]
        a = max(lam * r, r_base)  # type: ignore[operator]
        c = max(lam * h, h_cone)  # type: ignore[operator]
        return (0.0, 0.0, -grow_m), (a, a, c), (1.0, 1.0, 0.5), True
    if shape == "box":
        half = np.asarray(size, dtype=np.float64)
        big = np.maximum(lam * half, half + grow_m)
        axes = big * 3.0 ** (1.0 / (2.0 * BOX_EXPONENT))
        return (0.0, 0.0, 0.0), tuple(axes.tolist()), (BOX_EXPONENT,) * 3, False
    # superquadric: uniform scale s = 1 + κ so that a ball of radius grow_m fits in the
    # model with axes κ·a (then convexity gives containment, docs/iifds.md)
    axes0 = np.asarray(size, dtype=np.float64)
    exa = np.asarray(ex, dtype=np.float64)
    kappa = grow_m * float(np.max(3.0 ** (1.0 / (2.0 * exa)) / axes0))
    if np.all(exa >= 1.0):
        kappa = min(kappa, grow_m / float(np.min(axes0)))
    scale = max(lam, 1.0 + kappa)
    return (0.0, 0.0, 0.0), tuple((axes0 * scale).tolist()), tuple(exa.tolist()), False


def build_field(
    states: Sequence[ObstacleState], expansion: float, buffer_m: float
) -> ObstacleField:
    """The expanded eq. (5) models of `states` (the planner's obstacle field).

    Each model contains the true shape grown by buffer_m·(1 + MARGIN_FRACTION) and is at
    least the paper's λ_d-scaled model (`expansion` = λ_d ≥ 1). Velocities are copied.
    """
    return _build_with_spheres(states, expansion, buffer_m, 1.0, ())[0]


def _build_with_spheres(
    states: Sequence[ObstacleState], expansion: float, buffer_m: float,
    sphere_radius_m: float, sphere_ids: tuple[str, ...]
) -> tuple[ObstacleField, ObstacleField]:
    """(build_field(states, expansion, buffer_m), a template of the same models followed
    by len(sphere_ids) spheres of radius sphere_radius_m); the template's centres and
    velocities are zeros, to be given per use (`_gamma_normal_at`, `moved`). One memo
    lookup on the dimensions (the planner's real + virtual obstacles)."""
    if not (math.isfinite(expansion) and expansion >= 1.0):
        raise ValueError(f"build_field: expansion (λ_d) must be ≥ 1, got {expansion!r}")
    if not (math.isfinite(buffer_m) and buffer_m >= 0.0):
        raise ValueError(f"build_field: buffer_m must be ≥ 0, got {buffer_m!r}")
    w = len(states)
    k = w + len(sphere_ids)
    if k == 0:
        return ObstacleField.empty(), ObstacleField.empty()
    grow_m = buffer_m * (1.0 + MARGIN_FRACTION)
    dims = tuple((st.shape, st.radius_m, st.height_m, st.size_m, st.exponents)
                 for st in states) + (("virtual", float(sphere_radius_m), None, None, None),) * (
        k - w)
    offset, axes, exps, half_space, derived, extra = _models(dims, float(expansion), grow_m)
    ids = tuple(st.id for st in states)
    if w == 0:
        real = ObstacleField.empty()
    else:
        center = np.array([st.reference_m for st in states]) + offset[:w]
        velocity = np.array([st.velocity_mps for st in states])
        center.flags.writeable = False
        velocity.flags.writeable = False
        real = ObstacleField._trusted(ids, center, axes[:w], exps[:w], velocity,
                                      half_space[:w], tuple(d[:w] for d in derived), None,
                                      extra[0])
    if k == w:
        return real, real
    zeros, virtual = extra[1], extra[2]
    return real, ObstacleField._trusted(ids + tuple(sphere_ids), zeros, axes, exps, zeros,
                                        half_space, derived, virtual, extra[3])


@functools.lru_cache(maxsize=256)
def _models(dims: tuple[tuple[Any, ...], ...], lam: float, grow_m: float
            ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                       NDArray[np.bool_], tuple[NDArray[np.float64], ...], tuple[Any, ...]]:
    """The read-only model arrays (offset, axes, exponents, half_space, derived, extra) of
    K obstacles with these dimensions, memoised on the dimensions (a moving world
    rebuilds its ObstacleStates every step but keeps their shapes: the same arrays come
    back). extra = (any half_space among the real ones, zeros (K, 3), virtual (K,) mask,
    any half_space) for `_build_with_spheres` (the real ones: those not "virtual")."""
    models = [_model(*d, lam, grow_m) for d in dims]
    table = np.array([m[0] + m[1] + m[2] for m in models])        # (K, 9) in one call
    table.flags.writeable = False                                  # (before the views)
    offset, axes, exps = table[:, 0:3], table[:, 3:6], table[:, 6:9]
    hs = [m[3] for m in models]
    half_space = np.array(hs, dtype=bool)
    two_p = 2.0 * exps
    derived = (two_p, two_p - 1.0, np.log(two_p / axes))
    virtual = np.array([d[0] == "virtual" for d in dims], dtype=bool)
    zeros = np.zeros((len(dims), 3))
    for arr in (half_space, *derived, virtual, zeros):
        arr.flags.writeable = False
    any_real_hs = any(h for h, d in zip(hs, dims, strict=True) if d[0] != "virtual")
    return offset, axes, exps, half_space, derived, (any_real_hs, zeros, virtual, any(hs))


def virtual_spheres(
    centers_m: ArrayLike, velocities_mps: ArrayLike, radius_m: float, ids: Sequence[str]
) -> ObstacleField:
    """K spheres of radius `radius_m` (no expansion: the radius IS the model), e.g. the
    earlier UAVs as threats of radius d_safe moving with their ū (section 4.2.1); marked
    `virtual` (iifds.modulate applies them before the real obstacles).

    centers_m (K, 3), velocities_mps (K, 3), ids K names.
    """
    c = np.asarray(centers_m, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(velocities_mps, dtype=np.float64).reshape(-1, 3)
    k = len(ids)
    if c.shape != (k, 3) or v.shape != (k, 3):
        raise ValueError(
            f"virtual_spheres: centers {c.shape} and velocities {v.shape} must be ({k}, 3)"
        )
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise ValueError(f"virtual_spheres: radius_m must be > 0, got {radius_m!r}")
    return ObstacleField(
        tuple(ids), c, np.full((k, 3), float(radius_m)), np.ones((k, 3)), v,
        np.zeros(k, dtype=bool), np.ones(k, dtype=bool),
    )
