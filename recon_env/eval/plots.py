"""Figures of one closed-loop episode (the paper's Figs. 2-6 plus two error plots).

Every ``fig_*`` function takes a :class:`~recon_env.eval.rollout.Rollout` and returns a
:class:`matplotlib.figure.Figure` built without pyplot, so no global backend or figure state
is touched (the figures are garbage-collected like any object). :func:`save_all` writes them
all as PNGs. matplotlib is imported lazily, inside the functions, so importing
``recon_env.eval.plots`` is cheap. Every figure copes with M = 0 UAVs and with very short episodes
(empty panels, no exception).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from recon_env.eval import metrics
from recon_env.eval.rollout import Rollout

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

DPI = 120
UGV_CMAP = "tab10"
# UAV colours kept apart from the first UGV colours of tab10 (blue .. pink).
UAV_COLORS = ("darkviolet", "darkgoldenrod", "teal", "black", "olivedrab", "navy", "crimson")


# ---------------------------------------------------------------------------------- helpers
def _figure(nrows: int = 1, ncols: int = 1, *, figsize=(7.0, 6.0), sharex: bool = False):
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=DPI, layout="constrained")
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False)
    return fig, axes


def _title(rollout: Rollout, text: str) -> str:
    cfg = rollout.config
    return (
        f"{text}\nN = {cfg.n_ugv} UGVs, M = {cfg.n_uav} UAVs, K = {rollout.steps} steps, "
        f"T = {cfg.T:g} s, seed {rollout.seed}"
    )


def _ugv_color(i: int):
    from matplotlib import colormaps

    return colormaps[UGV_CMAP](i % 10)


def _uav_color(m: int) -> str:
    return UAV_COLORS[m % len(UAV_COLORS)]


def _no_data(ax: Axes, text: str) -> None:
    ax.text(
        0.5,
        0.5,
        text,
        transform=ax.transAxes,
        ha="center",
        va="center",
        color="0.3",
        bbox={"facecolor": "white", "edgecolor": "0.7"},
        zorder=10,
    )


def _steps_axis(ax: Axes, rollout: Rollout) -> None:
    ax.set_xlabel(f"step k (T = {rollout.config.T:g} s)")
    ax.set_xlim(0, max(rollout.steps, 1))
    ax.grid(True, alpha=0.3)


def _arrow_length(points: np.ndarray) -> float:
    """A UAV heading arrow length [m] proportional to the size of the scene."""
    if points.size == 0:
        return 0.3
    extent = float(np.ptp(points, axis=0).max())
    return max(0.06 * extent, 0.05)


def _draw_configuration(ax: Axes, rollout: Rollout, k: int, uav_k: int) -> None:
    """UGVs (numbered dots with graph links) at state k, UAVs (numbered arrows) at state uav_k."""
    ugv = rollout.ugv_pos[k]
    uav = rollout.uav_pos[uav_k]
    heading = rollout.uav_heading[uav_k]
    n, m_count = ugv.shape[0], uav.shape[0]

    ii, jj = np.nonzero(np.triu(rollout.adjacency, 1))
    for n_link, (i, j) in enumerate(zip(ii, jj, strict=True)):
        ax.plot(
            [ugv[i, 0], ugv[j, 0]],
            [ugv[i, 1], ugv[j, 1]],
            color="0.6",
            lw=0.8,
            zorder=1,
            label="UGV link" if n_link == 0 else None,
        )
    for i in range(n):
        ax.plot(*ugv[i], "o", color=_ugv_color(i), ms=9, mec="k", mew=0.6, zorder=3)
        ax.annotate(
            str(i + 1),
            ugv[i],
            xytext=(6, 6),
            textcoords="offset points",
            fontsize=9,
            fontweight="bold",
            zorder=4,
        )
    if n:
        ax.plot([], [], "o", color="0.5", mec="k", ms=8, label="UGV")

    length = _arrow_length(np.concatenate([ugv, uav]))
    for m in range(m_count):
        dx, dy = length * np.cos(heading[m]), length * np.sin(heading[m])
        ax.annotate(
            "",
            xy=(uav[m, 0] + dx, uav[m, 1] + dy),
            xytext=(uav[m, 0], uav[m, 1]),
            arrowprops={"arrowstyle": "-|>", "color": _uav_color(m), "lw": 1.8},
            zorder=5,
        )
        ax.plot(*uav[m], "^", color=_uav_color(m), ms=5, zorder=5)
        ax.annotate(  # number placed behind the UAV, opposite to its heading arrow
            str(m + 1),
            uav[m],
            xytext=(-11 * np.cos(heading[m]), -11 * np.sin(heading[m])),
            ha="center",
            va="center",
            textcoords="offset points",
            fontsize=9,
            color=_uav_color(m),
            fontweight="bold",
            zorder=6,
        )
    if m_count:
        ax.plot([], [], "^", color="0.3", ms=6, label="UAV (arrow: heading)")


def _finish_map(ax: Axes) -> None:
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)


# ---------------------------------------------------------------------------------- figures
def fig_initial(rollout: Rollout) -> Figure:
    """Fig. 2: initial configuration (UGVs numbered 1..N with links, UAV headings 1..M)."""
    fig, axes = _figure()
    ax = axes[0, 0]
    _draw_configuration(ax, rollout, 0, 0)
    _finish_map(ax)
    ax.set_title(_title(rollout, "Initial configuration (k = 0)"), fontsize=10)
    return fig


def fig_trajectories(rollout: Rollout) -> Figure:
    """Fig. 3: UGV paths (solid) and UAV paths (dotted); red x where avoidance is active."""
    fig, axes = _figure(figsize=(8.5, 6.5))
    ax = axes[0, 0]
    ugv, uav = rollout.ugv_pos, rollout.uav_pos
    for i in range(ugv.shape[1]):
        c = _ugv_color(i)
        ax.plot(ugv[:, i, 0], ugv[:, i, 1], "-", color=c, lw=1.4, label=f"UGV {i + 1}")
        ax.plot(*ugv[0, i], "o", color=c, ms=5, mfc="white")
        ax.plot(*ugv[-1, i], "o", color=c, ms=6)
    for m in range(uav.shape[1]):
        c = _uav_color(m)
        ax.plot(uav[:, m, 0], uav[:, m, 1], ":", color=c, lw=0.9, label=f"UAV {m + 1}")
        ax.plot(*uav[0, m], "^", color=c, ms=6, mfc="white")
    avoid = uav[:-1][rollout.uav_avoiding]  # (n_samples, 2): p_m(k) where A_m(k) is non-empty
    if avoid.size:
        ax.plot(
            avoid[:, 0],
            avoid[:, 1],
            "x",
            color="red",
            ms=5,
            mew=1.2,
            zorder=6,
            label=f"avoidance active ({avoid.shape[0]} samples)",
        )
    ax.plot([], [], "o", color="0.4", mfc="white", ms=5, label="start (UAV: triangle)")
    ax.plot([], [], "o", color="0.4", ms=6, label="UGV end")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
    ax.set_title(_title(rollout, "Trajectories (UAV paths dotted)"), fontsize=10)
    return fig


def fig_final(rollout: Rollout) -> Figure:
    """Fig. 4: final configuration, each UAV's desired orbit about its centroid estimate."""
    fig, axes = _figure()
    ax = axes[0, 0]
    k = rollout.steps
    _draw_configuration(ax, rollout, k, k)
    true_c = rollout.ugv_pos[k].mean(axis=0)
    if rollout.steps > 0:
        # c_hat is recorded for k = 0..K-1; its last value is the centre the UAVs steered to.
        est = rollout.uav_centroid_est[-1]  # (M, 2)
        theta = np.linspace(0.0, 2.0 * np.pi, 361)
        for m, radius in enumerate(rollout.config.d):
            ax.plot(
                est[m, 0] + radius * np.cos(theta),
                est[m, 1] + radius * np.sin(theta),
                "--",
                color=_uav_color(m),
                lw=1.0,
                label=f"orbit UAV {m + 1}: d = {radius:.4g} m",
            )
        if est.shape[0]:
            ax.plot(*est[0], "P", color="tab:blue", ms=9, mec="k", label="UAV centroid estimate")
    ax.plot(*true_c, "*", color="gold", ms=15, mec="k", zorder=7, label="true UGV centroid")
    _finish_map(ax)
    ax.set_title(_title(rollout, f"Final configuration (k = {k})"), fontsize=10)
    return fig


def fig_velocities(rollout: Rollout) -> Figure:
    """Fig. 5: x and y components of every UGV velocity vs step (two stacked panels)."""
    fig, axes = _figure(2, 1, figsize=(8.0, 6.5), sharex=True)
    vel = rollout.ugv_vel
    steps = np.arange(vel.shape[0])
    conv = metrics.convergence_step(metrics.velocity_spread(vel))
    for row, comp in enumerate("xy"):
        ax = axes[row, 0]
        for i in range(vel.shape[1]):
            ax.plot(steps, vel[:, i, row], color=_ugv_color(i), lw=1.0, label=f"UGV {i + 1}")
        if conv > 0:
            ax.axvline(conv, color="k", ls=":", lw=1.0, label=f"spread < 3 % of peak: k = {conv}")
        ax.set_ylabel(f"u_{comp} [m/s]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="center left", bbox_to_anchor=(1.01, 0.0), fontsize=8)
    _steps_axis(axes[1, 0], rollout)
    axes[0, 0].set_title(_title(rollout, "UGV velocities"), fontsize=10)
    return fig


def fig_distances(rollout: Rollout) -> Figure:
    """Fig. 6: every inter-UGV distance vs step; the desired distance r_d dashed."""
    fig, axes = _figure(figsize=(8.0, 5.0))
    ax = axes[0, 0]
    dist = metrics.pair_distances(rollout.ugv_pos)  # (K+1, P)
    steps = np.arange(dist.shape[0])
    n = rollout.ugv_pos.shape[1]
    ii, jj = np.triu_indices(n, 1)
    linked = rollout.adjacency[ii, jj]
    if np.any(linked):
        ax.plot(steps, dist[:, linked], color="tab:blue", lw=0.8, alpha=0.8)
        ax.plot([], [], color="tab:blue", lw=0.8, label=f"linked pairs ({int(linked.sum())})")
    if np.any(~linked):
        ax.plot(steps, dist[:, ~linked], color="0.6", lw=0.6, alpha=0.8)
        ax.plot([], [], color="0.6", lw=0.6, label=f"unlinked pairs ({int((~linked).sum())})")
    ax.axhline(
        rollout.config.r_d, color="k", ls="--", lw=1.2, label=f"r_d = {rollout.config.r_d:g} m"
    )
    ax.set_ylabel("||r_i - r_j|| [m]")
    ax.set_ylim(bottom=0.0)
    _steps_axis(ax, rollout)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(_title(rollout, "Inter-UGV distances"), fontsize=10)
    return fig


def fig_uav_radius_error(rollout: Rollout) -> Figure:
    """Radius error ||p_m - c_hat|| - d_m of each UAV vs step, full range and zoomed."""
    fig, axes = _figure(2, 1, figsize=(8.0, 6.5), sharex=True)
    err = metrics.uav_radius_error(rollout)  # (K, M)
    steps = np.arange(err.shape[0])
    tol = metrics.ORBIT_TOLERANCE
    for row, ax in enumerate(axes[:, 0]):
        ax.axhspan(-tol, tol, color="tab:green", alpha=0.15, label=f"+-{tol * 100:g} cm")
        ax.axhline(0.0, color="k", lw=0.6)
        for m in range(err.shape[1]):
            ax.plot(steps, err[:, m], color=_uav_color(m), lw=0.9, label=f"UAV {m + 1}")
        ax.grid(True, alpha=0.3)
        ax.set_ylabel("radius error [m]")
        if row == 1:
            ax.set_ylim(-4 * tol, 4 * tol)
    if err.size == 0:
        _no_data(axes[0, 0], "no UAVs" if err.shape[1] == 0 else "no steps")
    else:
        frac = metrics.on_orbit_fraction(err)
        axes[1, 0].set_title(
            f"zoom; within +-{tol * 100:g} cm over the last {metrics.ORBIT_WINDOW} steps: "
            f"{frac:.1%}",
            fontsize=9,
        )
    axes[0, 0].legend(loc="upper right", fontsize=8)
    _steps_axis(axes[1, 0], rollout)
    axes[0, 0].set_title(
        _title(rollout, "UAV orbit radius error ||p_m - c_hat|| - d_m"), fontsize=10
    )
    return fig


def fig_centroid_error(rollout: Rollout) -> Figure:
    """Centroid-estimate errors: the UAVs' c_hat (M9) and the worst UGV estimate c_i (M8).

    Top: the whole episode; bottom: the first TDMA cycles, where the estimators' bias forms.
    """
    fig, axes = _figure(2, 1, figsize=(8.0, 6.5))
    ugv_err = metrics.ugv_centroid_error(rollout)  # (K+1,)
    has_uav = rollout.uav_pos.shape[1] > 0 and rollout.steps > 0
    uav_err = metrics.uav_centroid_error(rollout) if has_uav else None  # (K,)
    zoom = min(rollout.steps, 5 * rollout.config.n_ugv)
    for row, ax in enumerate(axes[:, 0]):
        ax.plot(
            np.arange(ugv_err.shape[0]),
            ugv_err,
            color="tab:orange",
            lw=1.2,
            marker="." if row == 1 else None,
            label="UGVs: max_i ||c_i - centroid||",
        )
        if uav_err is not None:
            ax.plot(
                np.arange(uav_err.shape[0]),
                uav_err,
                color="tab:blue",
                lw=1.2,
                ls="--",
                marker="." if row == 1 else None,
                label=f"UAVs: ||c_hat - centroid|| (median {np.median(uav_err):.3g} m)",
            )
        ax.set_ylabel("centroid estimate error [m]")
        ax.set_ylim(bottom=0.0)
        _steps_axis(ax, rollout)
    late = [e[zoom:] for e in (ugv_err, uav_err) if e is not None and e[zoom:].size]
    peak = max((float(e.max()) for e in late), default=0.0)
    if peak > 0.0:  # top panel: the steady state; the initial transient is in the zoom
        axes[0, 0].set_ylim(0.0, 2.0 * peak)
        axes[0, 0].set_title(
            "full episode (y range set by the errors after the zoomed transient)", fontsize=9
        )
    if uav_err is None:
        _no_data(axes[0, 0], "no UAVs: UGV estimates only")
    axes[1, 0].set_xlim(0, max(zoom, 1))
    axes[1, 0].set_title(f"zoom on the first {zoom} steps (5 TDMA cycles)", fontsize=9)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    fig.suptitle(_title(rollout, "Centroid estimate error"), fontsize=10)
    return fig


FIGURES: dict[str, Callable[[Rollout], Figure]] = {
    "fig2_initial.png": fig_initial,
    "fig3_trajectories.png": fig_trajectories,
    "fig4_final.png": fig_final,
    "fig5_velocities.png": fig_velocities,
    "fig6_distances.png": fig_distances,
    "uav_radius_error.png": fig_uav_radius_error,
    "centroid_error.png": fig_centroid_error,
}


def save_all(rollout: Rollout, out_dir: str | Path) -> list[Path]:
    """Write every figure of :data:`FIGURES` as a PNG into ``out_dir`` (created if needed)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, make in FIGURES.items():
        path = out / name
        make(rollout).savefig(path, dpi=DPI)
        paths.append(path)
    return paths
