"""Matplotlib figures (headless, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from cascade_env.core.modes import Mode  # noqa: E402
from cascade_env.core.recording import Recording  # noqa: E402
from cascade_env.io import atomic_path  # noqa: E402

__all__ = ["MODE_COLOURS", "plot_snapshots"]

#: One colour per :class:`~cascade_env.core.modes.Mode`, shared with the pygame renderer.
MODE_COLOURS = {
    Mode.TURN_TO_POP: "#9467bd",
    Mode.GO_TO_POP: "#1f77b4",
    Mode.FOLLOW_PREDECESSOR: "#17becf",
    Mode.FOLLOW_LEADER: "#2ca02c",
    Mode.L_PHI: "#ff7f0e",
    Mode.L_L: "#d62728",
    Mode.YIELD: "#e377c2",
}
LEADER_COLOUR = "#000000"


def _robot(ax, pose, radius, colour, clearance=None):
    x, y, th = pose
    c, s = np.cos(th), np.sin(th)
    tri = np.array([[1.6, 0.0], [-1.0, 0.9], [-0.6, 0.0], [-1.0, -0.9]]) * radius
    pts = tri @ np.array([[c, s], [-s, c]]) + (x, y)
    ax.add_patch(Polygon(pts, closed=True, color=colour, zorder=3))
    if clearance is not None:
        ax.add_patch(Circle((x, y), clearance, fill=False, lw=0.6, ls="--", color=colour, alpha=0.7, zorder=2))


def _panel(ax, rec: Recording, b: int, t: int, title: str):
    cfg = rec.config
    trail = rec.pose[: t + 1, b]
    for r in range(cfg.n_robots):
        ax.plot(trail[:, r, 0], trail[:, r, 1], lw=0.8, color="0.6" if r else "0.2", zorder=1)
    _robot(ax, rec.pose[t, b, 0], 1.3 * cfg.body_radius_m, LEADER_COLOUR, cfg.clearance_radius_m)
    mode = rec.mode[min(t, rec.n_steps - 1), b]
    for j in range(cfg.n_followers):
        colour = MODE_COLOURS.get(int(mode[j]), "#7f7f7f")
        _robot(ax, rec.pose[t, b, j + 1], 1.3 * cfg.body_radius_m, colour, cfg.clearance_radius_m)
        ax.annotate(f"F{j + 1}", rec.pose[t, b, j + 1, :2], xytext=(4, 4), textcoords="offset points", fontsize=7)
    if "pop_xy" in rec.plan:
        pops = rec.plan["pop_xy"][b]
        ax.scatter(pops[:, 0], pops[:, 1], marker="x", color="#8c564b", s=25, zorder=2, label="P.O.P spots")
    ax.set_title(title, fontsize=8)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=6)


def plot_snapshots(recordings: dict[str, Recording], path: str | Path, n_snapshots: int = 5, b: int = 0,
                   times_s: list[float] | None = None) -> Path:
    """The paper's Fig. 5: ``n_snapshots`` moments of each run, one column per method.

    Robots are oriented triangles coloured by mode, with clearance circles (dashed),
    trails and, for the cascade, the P.O.P spots (x).
    """
    path = Path(path)
    names = list(recordings)
    first = recordings[names[0]]
    if times_s is None:
        times_s = list(np.linspace(0.0, 0.5 * first.n_steps * first.config.dt_s, n_snapshots))
    fig, axes = plt.subplots(len(times_s), len(names), figsize=(4.5 * len(names), 2.4 * len(times_s)), squeeze=False)
    for row, t_s in enumerate(times_s):
        steps = {name: min(int(round(t_s / rec.config.dt_s)), rec.n_steps) for name, rec in recordings.items()}
        # One window per row, around everything drawn up to that moment (the P.O.P's included).
        seen = [rec.pose[: steps[name] + 1, b, :, :2].reshape(-1, 2) for name, rec in recordings.items()]
        seen += [rec.plan["pop_xy"][b] for rec in recordings.values() if "pop_xy" in rec.plan]
        pos = np.concatenate(seen)
        lo, hi = pos.min(axis=0) - 0.8, pos.max(axis=0) + 0.8
        for col, name in enumerate(names):
            ax = axes[row, col]
            _panel(ax, recordings[name], b, steps[name], f"{name}: t = {steps[name] * first.config.dt_s:.1f} s")
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
    handles = [plt.Line2D([], [], marker="^", ls="", color=c, label=m.name.lower()) for m, c in MODE_COLOURS.items()]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    with atomic_path(path) as tmp:  # savefig picks the format by the suffix, which the temporary keeps
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def plot_learning_curves(curves: dict[str, tuple[list[float], list[float]]], path: str | Path, xlabel: str,
                         ylabel: str, title: str = "") -> Path:
    """One line per run: ``{label: (x, y)}``."""
    path = Path(path)
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for label, (x, y) in curves.items():
        ax.plot(x, y, marker="o" if len(x) < 30 else None, ms=3, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:  # savefig picks the format by the suffix, which the temporary keeps
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path


def plot_trajectories(poses: np.ndarray, slots_final: np.ndarray, path: str | Path, title: str = "") -> Path:
    """Paths of every robot of one episode, poses ``(T, R, 3)``; final slot positions ``(N, 2)`` as squares."""
    path = Path(path)
    fig, ax = plt.subplots(figsize=(6, 4))
    for r in range(poses.shape[1]):
        ax.plot(poses[:, r, 0], poses[:, r, 1], lw=1.0, color="k" if r == 0 else None,
                label="leader" if r == 0 else f"F{r}")
        ax.plot(*poses[0, r, :2], "o", ms=3, color="0.4")
    ax.scatter(slots_final[:, 0], slots_final[:, 1], marker="s", facecolors="none", edgecolors="b", s=40,
               label="slots at the end")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:  # savefig picks the format by the suffix, which the temporary keeps
        fig.savefig(tmp, dpi=120)
    plt.close(fig)
    return path
