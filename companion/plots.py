"""The run's figures (spec/run-output.md), drawn with matplotlib's Agg backend.

Owns RUN/plots/*.png: paths_3d (paths with obstacles), top_view, height, distance
(horizontal distance to the target), phase (phase separations), clearance (to each
obstacle, buffer drawn) and spacing (per pair, d_safe and d_inf drawn). Takes a
`companion.metrics.RunData`, so a simulation and a read-back run folder draw the same.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion import metrics as M  # noqa: E402

PLOT_NAMES = ("paths_3d", "top_view", "height", "distance", "phase", "clearance", "spacing")


def _legend(ax, **kw) -> None:
    """A legend only when something is labelled (a one-UAV run has no pairs)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _obstacle_mesh(spec, ref_m: np.ndarray, n: int = 24):
    """(X, Y, Z) surface grid of an obstacle's true shape at reference ref_m."""
    u = np.linspace(0, 2 * np.pi, n)
    if spec.shape == "sphere":
        v = np.linspace(0, np.pi, n // 2)
        r = spec.radius_m
        return (ref_m[0] + r * np.outer(np.cos(u), np.sin(v)),
                ref_m[1] + r * np.outer(np.sin(u), np.sin(v)),
                ref_m[2] + r * np.outer(np.ones_like(u), np.cos(v)))
    if spec.shape in ("cylinder", "cone"):
        h = np.linspace(0, spec.height_m, 6)
        rr = spec.radius_m * (np.ones_like(h) if spec.shape == "cylinder"
                              else 1 - h / spec.height_m)
        return (ref_m[0] + np.outer(np.cos(u), rr), ref_m[1] + np.outer(np.sin(u), rr),
                ref_m[2] + np.outer(np.ones_like(u), h))
    v = np.linspace(0, np.pi, n // 2)
    d = np.stack([np.outer(np.cos(u), np.sin(v)), np.outer(np.sin(u), np.sin(v)),
                  np.outer(np.ones_like(u), np.cos(v))], axis=-1)   # unit directions
    half = np.asarray(spec.size_m, dtype=float)
    two_p = (np.full(3, 40.0) if spec.shape == "box"                # a box ≈ Γ with p = 20
             else 2.0 * np.asarray(spec.exponents, dtype=float))
    # radial projection onto Γ = Σ |s d_i / a_i|^{2 p_i} = 1 by bisection on s
    lo, hi = np.zeros(d.shape[:2]), np.full(d.shape[:2], float(np.linalg.norm(half)) * 2)
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        g = np.sum(np.abs(mid[..., None] * d / half) ** two_p, axis=-1)
        inside = g < 1.0
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    pts = ref_m + lo[..., None] * d
    return pts[..., 0], pts[..., 1], pts[..., 2]


def _footprint(spec):
    """Horizontal half-extents (a, b) of an obstacle, for the top view."""
    if spec.shape in ("sphere", "cylinder", "cone"):
        return spec.radius_m, spec.radius_m
    return spec.size_m[0], spec.size_m[1]


def _obstacle_ref(run: M.RunData, spec, t_s: np.ndarray) -> np.ndarray:
    return M.obstacle_reference_m(spec, t_s, run.obstacles.get(spec.id))


def _times(run: M.RunData) -> np.ndarray:
    return np.asarray(next(iter(run.uavs.values())).t_s, dtype=float)


def _active(spec, t_s: np.ndarray) -> np.ndarray:
    return np.array([bool(spec.active(float(t))) for t in t_s], dtype=bool)


def plot_paths_3d(run: M.RunData, ax) -> None:
    t = _times(run)
    for uid, tr in run.uavs.items():
        p = tr.position_m
        ax.plot(p[:, 0], p[:, 1], p[:, 2], label=uid)
        ax.scatter(*p[0], marker="o", s=12)
    tgt = M.target_reference_m(run.target, t)
    ok = np.all(np.isfinite(tgt), axis=1)
    ax.plot(tgt[ok, 0], tgt[ok, 1], tgt[ok, 2], "k--", marker="x", markevery=[0],
            label="target (x: start)")
    for spec in run.scenario.obstacles:
        act = _active(spec, t)
        if not act.any():
            continue
        ref = _obstacle_ref(run, spec, t)
        k = np.flatnonzero(act)[-1]
        X, Y, Z = _obstacle_mesh(spec, ref[k])
        ax.plot_wireframe(X, Y, Z, color="grey", alpha=0.35, linewidth=0.5)
        if not spec.is_static:
            ax.plot(ref[act, 0], ref[act, 1], ref[act, 2], ":", color="grey")
    ax.set_aspect("equal")  # true proportions: a sphere looks round
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(f"{run.scenario.name}: paths (obstacles at their last active time)")
    _legend(ax, loc="upper left", fontsize=8)


def plot_top_view(run: M.RunData, ax) -> None:
    t = _times(run)
    for uid, tr in run.uavs.items():
        ax.plot(tr.position_m[:, 0], tr.position_m[:, 1], label=uid)
    tgt = M.target_reference_m(run.target, t)
    ok = np.all(np.isfinite(tgt), axis=1)
    ax.plot(tgt[ok, 0], tgt[ok, 1], "k--", marker="x", markevery=[0],
            label="target (x: start)")
    for spec in run.scenario.obstacles:
        act = _active(spec, t)
        if not act.any():
            continue
        ref = _obstacle_ref(run, spec, t)
        a, b = _footprint(spec)
        idx = np.flatnonzero(act)
        shown = [idx[0], idx[-1]] if not spec.is_static else [idx[0]]
        for k in shown:
            u = np.linspace(0, 2 * np.pi, 60)
            ax.plot(ref[k, 0] + a * np.cos(u), ref[k, 1] + b * np.sin(u), color="grey",
                    alpha=0.8 if k == idx[-1] else 0.4, linewidth=0.8)
        if not spec.is_static:
            ax.plot(ref[act, 0], ref[act, 1], ":", color="grey")
        ax.annotate(spec.id, ref[idx[-1], :2], fontsize=7, color="grey")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title("top view (moving obstacles at first and last active time)")
    _legend(ax, fontsize=8)


def plot_height(run: M.RunData, ax) -> None:
    for uid, tr in run.uavs.items():
        ax.plot(tr.t_s, tr.position_m[:, 2], label=uid)
    tgt = M.target_reference_m(run.target, _times(run))
    ax.plot(_times(run), tgt[:, 2] + run.scenario.tracking.height_m, "k--",
            label="target z + H")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("z (m)")
    ax.set_title("height")
    _legend(ax, fontsize=8)


def plot_distance(run: M.RunData, ax) -> None:
    s = M.tracking_series(run.scenario, run.uavs, run.target)
    for i, uid in enumerate(s["ids"]):
        ax.plot(s["t_s"], s["radius_m"][:, i], label=uid)
    ax.axhline(run.scenario.tracking.standoff_radius_m, color="k", linestyle="--", label="R")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("horizontal distance to target (m)")
    ax.set_title("standoff distance")
    _legend(ax, fontsize=8)


def plot_phase(run: M.RunData, ax) -> None:
    s = M.tracking_series(run.scenario, run.uavs, run.target)
    n = len(s["ids"])
    for i in range(n - 1):
        # 2π/N + the wrapped error, unwrapped in time: continuous, centred on 2π/N
        sep = 2 * np.pi / n + np.unwrap(s["phase_error_rad"][:, i])
        ax.plot(s["t_s"], np.degrees(sep), label=f"φ({s['ids'][i + 1]}) − φ({s['ids'][i]})")
    if n > 1:
        ax.axhline(360.0 / n, color="k", linestyle="--", label="2π/N")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("phase separation (deg)")
    ax.set_title("phase separations")
    _legend(ax, fontsize=8)


def plot_clearance(run: M.RunData, ax) -> None:
    drawn = False
    lowest = 0.0
    for uid, tr in run.uavs.items():
        for spec in run.scenario.obstacles:
            c = M.clearance_m(spec, tr, run.obstacles.get(spec.id))
            if np.isfinite(c).any():
                ax.plot(tr.t_s, c, label=f"{uid} – {spec.id}", linewidth=0.9)
                drawn = True
                lowest = min(lowest, float(np.nanmin(c)))
    ax.axhline(run.scenario.avoidance.buffer_m, color="r", linestyle="--", label="buffer_m")
    ax.set_yscale("symlog", linthresh=max(run.scenario.avoidance.buffer_m, 1.0))
    if drawn:
        ax.set_ylim(bottom=1.1 * lowest)  # 0 unless some UAV went inside
    ax.set_xlabel("t (s)")
    ax.set_ylabel("clearance to true surface (m)")
    ax.set_title("clearance per obstacle" + ("" if drawn else " (no obstacles)"))
    _legend(ax, fontsize=6, ncol=2)


def plot_spacing(run: M.RunData, ax) -> None:
    for pair, d in M.spacing(run.uavs).items():  # on the first UAV of the pair's samples
        ax.plot(run.uavs[pair.split("-")[0]].t_s, d, label=pair)
    c = run.scenario.cooperation
    ax.axhline(c.d_safe_m, color="r", linestyle="--", label="d_safe")
    ax.axhline(c.d_inf_m, color="m", linestyle="--", label="d_inf")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("distance (m)")
    ax.set_title("UAV spacing")
    _legend(ax, fontsize=8)


_DRAW = {
    "top_view": plot_top_view, "height": plot_height, "distance": plot_distance,
    "phase": plot_phase, "clearance": plot_clearance, "spacing": plot_spacing,
}


def write_plots(run: M.RunData, run_dir: str | Path) -> list[Path]:
    """Draw every figure into RUN/plots/NAME.png and return the paths written."""
    out = Path(run_dir) / "plots"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    fig = plt.figure(figsize=(9, 7))
    try:
        plot_paths_3d(run, fig.add_subplot(projection="3d"))
        fig.tight_layout()
        fig.savefig(out / "paths_3d.png", dpi=110)
        written.append(out / "paths_3d.png")
    finally:
        plt.close(fig)
    for name, draw in _DRAW.items():
        fig, ax = plt.subplots(figsize=(9, 5.5))
        try:
            draw(run, ax)
            ax.grid(True, alpha=0.3)
            fig.tight_layout()
            fig.savefig(out / f"{name}.png", dpi=110)
            written.append(out / f"{name}.png")
        finally:
            plt.close(fig)
    return written
