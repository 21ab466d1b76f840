"""True obstacle shapes: signed Euclidean distance to the surface (negative inside).

Owns the clearance that runs are judged by (spec/scenario.md, "Obstacles"): the
distance from a point to the true shape of an obstacle, before any IIFDS expansion.

- sphere, box (half sizes), vertical finite cylinder (standing on its base point, flat
  top) and cone (base disc of radius R at the base point, apex `height_m` above): exact.
  The cylinder and cone are solids of revolution, so the distance is the 2-D distance
  in the meridian half-plane (r = horizontal distance from the axis, z above the base)
  to the rectangle / triangle boundary that is a surface in 3-D (not the axis).
- superquadric Γ = Σ |(x_i − c_i)/a_i|^{2 p_i} = 1 (eq. 5): numeric. The distance is the
  length to the nearest of a dense set of surface points (a 16×16 grid on each face of
  the bounding box, projected radially onto Γ = 1), refined by `_REFINE_STEPS` rounds of
  a Newton step on the closest-point (Lagrange) conditions with F = log Γ, projected
  radially back onto Γ = 1 and kept only when it is shorter. Every candidate is a
  surface point, so |d| is never under-estimated; against a multi-start Nelder–Mead
  reference the error was < 1e-4 m for exponents 0.7–5 on a 1000×500×800 m shape.
  The sign is exact (Γ < 1 inside, computed in log space).
"""

from __future__ import annotations

import functools

import numpy as np

from companion.scenario.model import ObstacleSpec

_GRID = 16
_REFINE_STEPS = 8


def signed_distance_m(spec: ObstacleSpec, reference_m: np.ndarray,
                      points_m: np.ndarray) -> np.ndarray:
    """Signed distance (m) from points (..., 3) to `spec`'s true surface.

    `reference_m` (3,) is the obstacle's reference point at the time of interest (its
    center, or its base for cylinder/cone), e.g. `spec.motion.position_m(t)`.
    """
    ref = np.asarray(reference_m, dtype=np.float64).reshape(3)
    p = np.asarray(points_m, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points_m must have shape (..., 3), got {p.shape}")
    d = p - ref
    if spec.shape == "sphere":
        return np.linalg.norm(d, axis=-1) - _req(spec.radius_m, spec)
    if spec.shape == "box":
        return _box(d, np.asarray(_req(spec.size_m, spec), dtype=np.float64))
    if spec.shape == "cylinder":
        return _cylinder(d, _req(spec.radius_m, spec), _req(spec.height_m, spec))
    if spec.shape == "cone":
        return _cone(d, _req(spec.radius_m, spec), _req(spec.height_m, spec))
    if spec.shape == "superquadric":
        return superquadric_distance_m(d, np.asarray(_req(spec.size_m, spec), float),
                                       np.asarray(_req(spec.exponents, spec), float))
    raise ValueError(f"obstacle {spec.id!r}: unknown shape {spec.shape!r}")


def _req(value, spec: ObstacleSpec):
    if value is None:
        raise ValueError(f"obstacle {spec.id!r} ({spec.shape}) lacks a dimension")
    return value


def _box(d: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs(d) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(np.max(q, axis=-1), 0.0)
    return outside + inside


def _cylinder(d: np.ndarray, radius: float, height: float) -> np.ndarray:
    r = np.hypot(d[..., 0], d[..., 1])
    q = np.stack([r - radius, np.maximum(-d[..., 2], d[..., 2] - height)], axis=-1)
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(np.max(q, axis=-1), 0.0)


def _segment_distance(px: np.ndarray, pz: np.ndarray, a: tuple[float, float],
                      b: tuple[float, float]) -> np.ndarray:
    ax, az = a
    ex, ez = b[0] - ax, b[1] - az
    s = np.clip(((px - ax) * ex + (pz - az) * ez) / (ex * ex + ez * ez), 0.0, 1.0)
    return np.hypot(px - ax - s * ex, pz - az - s * ez)


def _cone(d: np.ndarray, radius: float, height: float) -> np.ndarray:
    r = np.hypot(d[..., 0], d[..., 1])
    z = d[..., 2]
    base = _segment_distance(r, z, (0.0, 0.0), (radius, 0.0))
    slant = _segment_distance(r, z, (radius, 0.0), (0.0, height))
    dist = np.minimum(base, slant)
    inside = (z > 0) & (z < height) & (r < radius * (1.0 - z / height))
    return np.where(inside, -dist, dist)


def _log_gamma_along(logu: np.ndarray, two_p: np.ndarray, log_s: np.ndarray) -> np.ndarray:
    """log Γ(c + s·d) given log|d_i/a_i| (..., 3): logsumexp of 2p_i (log s + log u_i)."""
    e = two_p * (log_s[..., None] + logu)
    m = np.max(e, axis=-1)
    m = np.where(np.isfinite(m), m, 0.0)  # the center itself: every log u_i = −inf
    with np.errstate(divide="ignore"):
        return m + np.log(np.sum(np.exp(e - m[..., None]), axis=-1))


def _radial_project(d: np.ndarray, half: np.ndarray, two_p: np.ndarray) -> np.ndarray:
    """Points on Γ = 1 along the rays from the center through d (..., 3), d ≠ 0."""
    with np.errstate(divide="ignore"):
        logu = np.log(np.abs(d) / half)
    lo = np.full(d.shape[:-1], -40.0)
    hi = np.full(d.shape[:-1], 40.0)
    for _ in range(48):  # bisection on log s: log Γ is increasing in log s
        mid = 0.5 * (lo + hi)
        above = _log_gamma_along(logu, two_p, mid) > 0.0
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    return d * np.exp(0.5 * (lo + hi))[..., None]


@functools.lru_cache(maxsize=64)
def _surface_samples_cached(half: tuple[float, ...], two_p: tuple[float, ...]) -> np.ndarray:
    out = _surface_samples(np.array(half), np.array(two_p))
    out.flags.writeable = False
    return out


def _surface_samples(half: np.ndarray, two_p: np.ndarray) -> np.ndarray:
    g = (np.arange(_GRID) + 0.5) / _GRID * 2.0 - 1.0
    uu, vv = np.meshgrid(g, g, indexing="ij")
    u, v = uu.ravel(), vv.ravel()
    one = np.ones_like(u)
    faces = []
    for axis in range(3):
        for sgn in (-1.0, 1.0):
            cols = [u, v]
            cols.insert(axis, sgn * one)
            faces.append(np.stack(cols, axis=-1))
    cube = np.concatenate(faces) * half
    return _radial_project(cube, half, two_p)


def _log_gamma_derivatives(x: np.ndarray, half: np.ndarray,
                           two_p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradient (n, 3) and Hessian (n, 3, 3) of F = log Γ at points x near Γ = 1."""
    u = np.maximum(np.abs(x) / half, 1e-12)
    g_terms = u ** two_p                                   # |u_i|^{2p_i}, ≤ ~1 here
    gamma = np.sum(g_terms, axis=-1, keepdims=True)
    d_gamma = two_p * np.sign(x) * u ** (two_p - 1.0) / half
    dd_gamma = two_p * (two_p - 1.0) * u ** (two_p - 2.0) / half**2
    grad = d_gamma / gamma
    hess = (np.eye(3) * (dd_gamma / gamma)[..., None]
            - grad[..., :, None] * grad[..., None, :])
    return grad, hess


def superquadric_distance_m(d: np.ndarray, half: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """Signed distance from offsets d (..., 3) (point − center) to Γ = 1 (see module doc)."""
    two_p = 2.0 * exponents
    shape = d.shape[:-1]
    flat = d.reshape(-1, 3)
    with np.errstate(divide="ignore"):
        logu = np.log(np.abs(flat) / half)
    log_gamma = _log_gamma_along(logu, two_p, np.zeros(len(flat)))
    samples = _surface_samples_cached(tuple(half.tolist()), tuple(two_p.tolist()))
    best = np.full(len(flat), np.inf)
    foot = np.zeros_like(flat)
    for start in range(0, len(flat), 2048):  # bound the (n, samples) matrix
        chunk = flat[start:start + 2048]
        d2 = np.sum((chunk[:, None, :] - samples[None, :, :]) ** 2, axis=-1)
        k = np.argmin(d2, axis=1)
        best[start:start + 2048] = np.sqrt(d2[np.arange(len(chunk)), k])
        foot[start:start + 2048] = samples[k]
    for _ in range(_REFINE_STEPS):
        # One Newton step on the Lagrange conditions x − p + μ∇F = 0, F(x) = 0 with
        # F = log Γ, from the current foot point; the result is projected radially back
        # onto Γ = 1 and kept only if it is closer.
        grad, hess = _log_gamma_derivatives(foot, half, two_p)
        g2 = np.maximum(np.sum(grad * grad, axis=-1), 1e-300)
        mu = -np.sum((foot - flat) * grad, axis=-1) / g2
        jac = np.zeros((len(flat), 4, 4))
        jac[:, :3, :3] = np.eye(3) + mu[:, None, None] * hess
        jac[:, :3, 3] = grad
        jac[:, 3, :3] = grad
        res = np.concatenate([foot - flat + mu[:, None] * grad, np.zeros((len(flat), 1))],
                             axis=-1)
        with np.errstate(all="ignore"):
            det_ok = np.abs(np.linalg.det(jac)) > 1e-300
            jac[~det_ok] = np.eye(4)
            delta = np.linalg.solve(jac, -res[..., None])[..., 0]
        aim = foot + delta[:, :3]
        ok = det_ok & np.isfinite(aim).all(axis=-1) & (np.linalg.norm(aim / half, axis=-1) > 1e-9)
        cand = _radial_project(np.where(ok[:, None], aim, foot), half, two_p)
        dist = np.linalg.norm(flat - cand, axis=-1)
        better = dist < best
        best = np.where(better, dist, best)
        foot = np.where(better[:, None], cand, foot)
    sign = np.where(log_gamma < 0.0, -1.0, 1.0)
    return (sign * best).reshape(shape)
