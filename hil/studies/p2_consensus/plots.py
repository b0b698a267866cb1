"""P2's figures in the style of the paper's Figs. 6-14: per run, the group's movement with the
reference lines, the x and y errors, and the pairwise distances against d_s."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.studies.base import RunData
from hil.studies.p2_consensus.config import ReferenceLine
from hil.studies.p2_consensus.scoring import aligned_tables

Tables = dict[str, dict[str, np.ndarray]]


def _movement(ax: Any, d: RunData, t: np.ndarray, tabs: Tables, names: Sequence[str],
              lines: Mapping[str, ReferenceLine], colors: Mapping[str, str],
              snapshots_s: Sequence[float]) -> None:
    allx = np.concatenate([tabs[n]["x_m"] for n in names])
    xs = np.array([allx.min() - 0.1, allx.max() + 0.1])
    for n in names:
        line = lines[n]
        ax.plot(xs, line.slope * xs + line.intercept_m, ls="--", lw=0.8,
                color=colors.get(n))
        ax.plot(tabs[n]["x_m"], tabs[n]["y_m"], color=colors.get(n), lw=1.2, label=n)
        ax.plot(tabs[n]["x_m"][0], tabs[n]["y_m"][0], "o", color=colors.get(n), ms=4)
    for ts in snapshots_s:
        k = int(np.argmin(np.abs(t - ts)))
        pts = np.array([[tabs[n]["x_m"][k], tabs[n]["y_m"][k]] for n in names])
        ax.plot(pts[:, 0], pts[:, 1], "s", color="0.4", ms=3)
        ax.annotate(f"{t[k]:g} s", pts[-1], xytext=(5, -5), textcoords="offset points",
                    ha="left", va="top", fontsize=6, color="0.3")
    ax.set_title("group movement (dashed: reference lines; ■: group every snapshot)",
                 fontsize=9)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.axis("equal")
    ax.legend(fontsize=7)


def _errors(axes: Any, t: np.ndarray, tabs: Tables, names: Sequence[str],
            colors: Mapping[str, str]) -> None:
    for col, (key, label) in enumerate((("ex_m", "x"), ("ey_m", "y"))):
        ax = axes[0][1] if col == 0 else axes[1][0]
        for n in names:
            ax.plot(t, tabs[n][key], color=colors.get(n), label=n)
        ax.axhline(0, color="0.7", lw=0.6)
        ax.set_title(f"{label}-axis formation error", fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"e_{label} [m]")
        ax.legend(fontsize=7)


def _distances(ax: Any, t: np.ndarray, tabs: Tables, names: Sequence[str], ds: float) -> None:
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            dist = np.hypot(tabs[names[i]]["x_m"] - tabs[names[j]]["x_m"],
                            tabs[names[i]]["y_m"] - tabs[names[j]]["y_m"])
            ax.plot(t, dist, lw=1, label=f"{names[i]}-{names[j]}")
    ax.axhline(ds, color="k", ls=":", label=f"d_s = {ds:g} m")
    ax.set_yscale("log")
    ax.set_title("pairwise distances against the safety distance", fontsize=9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance [m]")
    ax.legend(fontsize=7, ncol=2)


def consensus_plots(data: list[RunData], folder: Path, names: Sequence[str],
                    lines: Mapping[str, ReferenceLine], safety_distance_m: Mapping[str, float],
                    snapshots_s: Sequence[float]) -> list[Path]:
    """One figure per run, ``p2_<case>_<controller>.png``; d_s per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    colors = dict(zip(names, ("tab:blue", "tab:red", "tab:green", "tab:purple",
                              "tab:orange", "tab:brown"), strict=False))
    paths: list[Path] = []
    for d in data:
        t, tabs = aligned_tables(d, names)
        fig, axes = plt.subplots(2, 2, figsize=(12, 9))
        _movement(axes[0][0], d, t, tabs, names, lines, colors, snapshots_s)
        _errors(axes, t, tabs, names, colors)
        _distances(axes[1][1], t, tabs, names, safety_distance_m.get(d.spec.controller, 0.0))
        fig.suptitle(f"P2 {d.spec.case}, {d.spec.controller}")
        fig.tight_layout()
        p = folder / f"p2_{d.spec.case}_{d.spec.controller}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths
