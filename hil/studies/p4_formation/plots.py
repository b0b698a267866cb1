"""The P4 formation figures: each run's paths, and the followers' DR/CR over time (Figs. 55-58)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from hil.studies.base import RunData
from hil.studies.p4_formation.config import Desired


def path_plots(data: list[RunData], folder: Path, leader: str) -> list[Path]:
    """One figure per run: every robot's path (the leader dashed) from its start."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    for d in data:
        fig, ax = plt.subplots(figsize=(6, 5))
        for name, tab in d.states.items():
            ax.plot(tab["x_m"], tab["y_m"], ls="--" if name == leader else "-",
                    label=name)
            ax.plot(tab["x_m"][0], tab["y_m"][0], "o", ms=3)
        ax.set_title(f"P4 case {d.spec.label}")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.axis("equal")
        ax.legend(fontsize=7)
        p = folder / f"p4_{d.spec.label}.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        paths.append(p)
    return paths


def dr_cr_plot(data: list[RunData], folder: Path, followers: Mapping[str, Desired]) -> Path:
    """Figs. 55-58: each follower's DR and CR position in the leader's frame over time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(followers), figsize=(5 * len(followers), 6),
                             squeeze=False, sharex=True)
    for d in data:
        for j, f in enumerate(followers):
            cmd = d.commands.get(f, {})
            if "e_dr_m" not in cmd:
                continue
            des = followers[f]
            axes[0][j].plot(cmd["t"], des.dr_des_m - np.asarray(cmd["e_dr_m"]),
                            label=d.spec.label)
            axes[1][j].plot(cmd["t"], des.cr_des_m - np.asarray(cmd["e_cr_m"]),
                            label=d.spec.label)
    for j, f in enumerate(followers):
        axes[0][j].set_ylabel(f"{f} DR (m)")
        axes[1][j].set_ylabel(f"{f} CR (m)")
        axes[1][j].set_xlabel("time (s)")
        axes[0][j].axhline(followers[f].dr_des_m, color="0.6", lw=0.8)
        axes[1][j].axhline(followers[f].cr_des_m, color="0.6", lw=0.8)
        axes[0][j].legend(fontsize=6)
    fig.tight_layout()
    p = folder / "p4_dr_cr_positions.png"
    fig.savefig(p, dpi=80)
    plt.close(fig)
    return p
