"""The P4 leader-selection figures: one per FIS, one panel per case (as Figs. 10-12, 19-22,
29-33)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.control.leader_selection import FISSpec
from hil.studies.base import RunData
from hil.studies.p4_leader_selection.agents import SelectionOptions


def _panel(ax: Any, d: RunData, vehicles: tuple[str, ...], row: int, u: np.ndarray) -> None:
    """One run: trajectories, the centroid line of the decision tick, each LC, the pick."""
    votes = d.commands.get(vehicles[0], {})
    pos = []
    for v in vehicles:
        st = d.states.get(v, {})
        if "x_m" not in st or len(st["x_m"]) == 0:
            continue
        x, y = np.asarray(st["x_m"]), np.asarray(st["y_m"])
        pos.append((x[row], y[row]))
        lc = votes.get(f"lc_{v}")
        tied = votes.get(f"tied_{v}")
        lead = tied is not None and len(tied) and tied[row] > 0
        label = f"{v}" + (f" LC {lc[row]:.2f}" if lc is not None and len(lc) else "")
        ax.plot(x, y, "-", lw=2 if lead else 1, label=label + (" *" if lead else ""))
        ax.plot(x[0], y[0], "o", color=ax.lines[-1].get_color())
    if pos:
        c = np.mean(pos, axis=0)
        span = 400.0
        ax.plot([c[0] - span * u[0], c[0] + span * u[0]],
                [c[1] - span * u[1], c[1] + span * u[1]], "k--", lw=0.7,
                label="centroid line")
    ax.set_title(d.spec.case, fontsize=9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7)


def selection_plots(data: list[RunData], folder: Path, vehicles: tuple[str, ...],
                    fis_specs: Mapping[str, FISSpec], options: SelectionOptions) -> list[Path]:
    """One figure per FIS, one panel per case: trajectories, the centroid line of the
    decision tick, and each vehicle's LC with the pick marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    row = 0 if options.decide_at == "initial" else -1
    u = np.array([math.cos(options.line_of_travel_rad), math.sin(options.line_of_travel_rad)])
    paths: list[Path] = []
    for fis in fis_specs:
        runs = [d for d in data if d.spec.controller == fis]
        if not runs:
            continue
        fig, axes = plt.subplots(1, len(runs), figsize=(3.6 * len(runs), 3.8), squeeze=False)
        for ax, d in zip(axes[0], runs, strict=True):
            _panel(ax, d, vehicles, row, u)
        fig.suptitle(f"{fis_specs[fis].label or fis}: leader capability "
                     f"({options.decide_at} vote; * = pick)", fontsize=9)
        fig.tight_layout()
        path = folder / f"leader_selection_{fis}.png"
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths
