"""P5's figures in the style of the paper's: x-y effector trajectories with the leaders' hull
(Fig. 6), effector height and errors (Figs. 7-11), platform commands (Figs. 12-13)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.studies.base import RunData
from hil.studies.p5_containment.scoring import Tracks

TracksOf = Callable[[RunData], Tracks]


def _xy_plot(plt: Any, runs: list[RunData], tracks_of: TracksOf, followers: Sequence[str],
             colors: dict[str, Any], snapshots_s: Sequence[float], folder: Path) -> Path:
    """Fig. 6 style: x-y effector trajectories with the leaders' hull at snapshots; each
    snapshot's hull in its own shade, named in a legend of its own (no labels on the plot)."""
    fig, axes = plt.subplots(1, len(runs), figsize=(6.5 * len(runs), 6), squeeze=False)
    for ax, d in zip(axes[0], runs, strict=True):
        t, H, Lp, _ = tracks_of(d)
        snaps = snapshots_s or (t[0], t[len(t) // 2], t[-1])
        ticks = sorted({int(np.argmin(np.abs(t - ts))) for ts in snaps})
        for k_f, f in enumerate(followers):
            ax.plot(H[:, k_f, 0], H[:, k_f, 1], color=colors[f], lw=1.0, label=f)
        ax.plot(Lp[:, 0, 0], Lp[:, 0, 1], color="0.7", lw=0.6, label="leader 1 path")
        robots = ax.legend(fontsize=7, ncol=3, loc="upper right")
        hulls = []
        for i, k in enumerate(ticks):
            shade = plt.get_cmap("Greys")(0.35 + 0.6 * i / max(len(ticks) - 1, 1))
            poly = np.vstack([Lp[k, :, :2], Lp[k, :1, :2]])
            hulls += ax.plot(poly[:, 0], poly[:, 1], color=shade, lw=1.0, ls="--",
                             label=f"hull, t = {t[k]:.0f} s")
            ax.plot(H[k, :, 0], H[k, :, 1], "o", ms=3, color=shade)
        ax.legend(handles=hulls, fontsize=7, loc="lower left", title="leaders' hull",
                  title_fontsize=7)
        ax.add_artist(robots)
        ax.set_title(f"{d.spec.label}: effector trajectories, leaders' hull")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.axis("equal")
    fig.tight_layout()
    p = folder / "p5_xy.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def _error_plot(plt: Any, d: RunData, tracks_of: TracksOf, followers: Sequence[str],
                colors: dict[str, Any], folder: Path) -> Path:
    """Figs. 7-11: z of the effectors, x/y/z errors, centroid error of one run."""
    t, H, Lp, Hd = tracks_of(d)
    E = H - Hd
    fig, axes = plt.subplots(5, 1, figsize=(9, 13), sharex=True)
    for k_f, f in enumerate(followers):
        axes[0].plot(t, H[:, k_f, 2], color=colors[f], label=f)
        for ax_i in range(3):
            axes[ax_i + 1].plot(t, E[:, k_f, ax_i], color=colors[f], label=f)
    axes[0].plot(t, Lp[:, 0, 2], "k--", lw=0.8, label="reference")
    axes[0].set_ylabel("z [m]")
    axes[0].set_title("effector height")
    for ax_i, lab in enumerate(("x", "y", "z")):
        axes[ax_i + 1].set_ylabel(f"e_{lab} [m]")
        axes[ax_i + 1].set_title(f"{lab} error of each effector")
        axes[ax_i + 1].axhline(0, color="0.7", lw=0.6)
    axes[4].plot(t, np.linalg.norm(E.mean(axis=1), axis=1), color="k")
    axes[4].set_ylabel("|e_centroid| [m]")
    axes[4].set_title("error of the effectors' centroid")
    axes[4].set_xlabel("t [s]")
    axes[0].legend(fontsize=7, ncol=3)
    fig.suptitle(f"{d.spec.label}: effector height and errors")
    fig.tight_layout()
    p = folder / f"p5_{d.spec.label}_errors.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def _command_plot(plt: Any, runs: list[RunData], followers: Sequence[str],
                  colors: dict[str, Any], folder: Path) -> Path:
    """Figs. 12-13: linear and rotational velocity commands, per controller."""
    fig, axes = plt.subplots(2, len(runs), figsize=(6.5 * len(runs), 7), squeeze=False,
                             sharex=True)
    for col, d in enumerate(runs):
        for f in followers:
            c = d.commands.get(f, {})
            if "u_m_s" not in c:
                continue
            axes[0][col].plot(c["t"], c.get("applied_u_m_s", c["u_m_s"]), color=colors[f],
                              lw=0.8, label=f)
            axes[1][col].plot(c["t"], c.get("applied_w_rad_s", c["w_rad_s"]),
                              color=colors[f], lw=0.8)
        axes[0][col].set_title(f"{d.spec.label}: linear velocity command")
        axes[1][col].set_title(f"{d.spec.label}: angular velocity command")
        axes[0][col].set_ylabel("u [m/s]")
        axes[1][col].set_ylabel("ω [rad/s]")
        axes[1][col].set_xlabel("t [s]")
        axes[0][col].legend(fontsize=7, ncol=4)
    fig.tight_layout()
    p = folder / "p5_commands.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p


def containment_plots(data: list[RunData], folder: Path, leaders: Sequence[str],
                      followers: Sequence[str], tracks_of: TracksOf,
                      snapshots_s: Sequence[float]) -> list[Path]:
    """Every figure, for the runs that recorded every robot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    runs = [d for d in data if all(n in d.states for n in tuple(leaders) + tuple(followers))]
    if not runs:
        return []
    cmap = plt.get_cmap("tab10")
    colors = {f: cmap(i % 10) for i, f in enumerate(followers)}
    paths = [_xy_plot(plt, runs, tracks_of, followers, colors, snapshots_s, folder)]
    paths.extend(_error_plot(plt, d, tracks_of, followers, colors, folder) for d in runs)
    paths.append(_command_plot(plt, runs, followers, colors, folder))
    return paths
