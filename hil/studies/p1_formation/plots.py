"""Paper P1's figures in the style of its Figs. 5-6: per case, trajectories and x/y errors per
controller, and each follower's errors under every controller."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.studies.base import RunData
from hil.studies.p1_formation.config import CONTROLLERS, Topology

ErrorsOf = Callable[[RunData], tuple[np.ndarray, np.ndarray]]
_CTRL_STYLE = {"CA": "tab:red", "NFC": "tab:olive", "ANFFC": "tab:blue",
               "NFC_eq21": "tab:purple", "ANFFC_fixed": "tab:cyan"}
#: the variants that often lie on ANFFC's curve: dashed, so both stay visible
_CTRL_LS = {"NFC_eq21": (0, (5, 3)), "ANFFC_fixed": (0, (1, 2))}


def formation_plots(data: list[RunData], folder: Path, topo: Topology, errors_of: ErrorsOf,
                    snapshots_s: Sequence[float]) -> list[Path]:
    """``p1_<case>_runs.png`` and ``p1_<case>_errors.png`` for every case in ``data``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    by_case: dict[str, list[RunData]] = {}
    for d in data:
        by_case.setdefault(d.spec.case, []).append(d)
    colors = {f: c for f, c in zip(topo.followers + (topo.leader,),
                                   ("tab:blue", "tab:orange", "tab:green", "k",
                                    "tab:purple", "tab:brown", "tab:pink"), strict=False)}
    for case, runs in by_case.items():
        runs = sorted(runs, key=lambda d: CONTROLLERS.index(d.spec.controller)
                      if d.spec.controller in CONTROLLERS else 99)
        errs, p = _runs_figure(plt, case, runs, folder, topo, errors_of, colors, snapshots_s)
        paths.append(p)
        paths.append(_errors_figure(plt, case, errs, folder, topo))
    return paths


def _runs_figure(plt: Any, case: str, runs: list[RunData], folder: Path, topo: Topology,
                 errors_of: ErrorsOf, colors: dict[str, str], snapshots_s: Sequence[float]) \
        -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], Path]:
    """Fig. 5/6 style: per controller, trajectories + x error + y error."""
    fig, axes = plt.subplots(len(runs), 3, figsize=(13, 3.6 * len(runs)), squeeze=False)
    errs = {}
    for row, d in enumerate(runs):
        t, E = errors_of(d)
        errs[d.spec.controller] = (t, E)
        _trajectories(axes[row][0], case, d, topo, colors, snapshots_s)
        for col, axis_name in ((1, "X"), (2, "Y")):
            ax = axes[row][col]
            for i, f in enumerate(topo.followers):
                ax.plot(t, E[:, i, col - 1], color=colors.get(f), label=f)
            ax.axhline(0, color="0.7", lw=0.6)
            ax.set_ylim(-0.6, 0.6)
            ax.set_title(f"{case} {d.spec.controller}: {axis_name}-axis error")
            ax.set_xlabel("time [s]")
            ax.set_ylabel(f"{axis_name}-axis error [m]")
            ax.legend(fontsize=7)
    fig.tight_layout()
    p = folder / f"p1_{case}_runs.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return errs, p


def _trajectories(ax: Any, case: str, d: RunData, topo: Topology, colors: dict[str, str],
                  snapshots_s: Sequence[float]) -> None:
    """Every robot's head-point path, its start, and the formation polygon at the snapshots."""
    for n in topo.followers + (topo.leader,):
        tab = d.states[n]
        xh = tab["xh_m"] if "xh_m" in tab else tab["x_m"]
        yh = tab["yh_m"] if "yh_m" in tab else tab["y_m"]
        ax.plot(xh, yh, color=colors.get(n), lw=1.2,
                ls="--" if n == topo.leader else "-", label=n)
        ax.plot(xh[0], yh[0], "o", color=colors.get(n), ms=4)
    for ts in snapshots_s:
        k = int(np.argmin(np.abs(d.states[topo.leader]["t"] - ts)))
        pts = []
        for n in topo.followers + (topo.leader,):
            tab = d.states[n]
            if k < len(tab["t"]):
                pts.append((tab.get("xh_m", tab["x_m"])[k],
                            tab.get("yh_m", tab["y_m"])[k]))
        if len(pts) >= 3:
            poly = np.array(pts + [pts[0]])
            ax.plot(poly[:, 0], poly[:, 1], color="0.6", lw=0.8)
    ax.set_title(f"{case} {d.spec.controller}: trajectories")
    ax.set_xlabel("X-axis [m]")
    ax.set_ylabel("Y-axis [m]")
    ax.axis("equal")
    ax.legend(fontsize=7)


def _errors_figure(plt: Any, case: str, errs: dict[str, tuple[np.ndarray, np.ndarray]],
                   folder: Path, topo: Topology) -> Path:
    """Comparison: each follower's x/y error under every controller."""
    nf = len(topo.followers)
    fig, axes = plt.subplots(nf, 2, figsize=(10, 2.6 * nf), squeeze=False, sharex=True)
    for ctrl, (t, E) in errs.items():
        for i in range(nf):
            for col in (0, 1):
                axes[i][col].plot(t, E[:, i, col], color=_CTRL_STYLE.get(ctrl),
                                  ls=_CTRL_LS.get(ctrl, "-"), lw=1.6 if ctrl in _CTRL_LS else 1.2,
                                  zorder=3 if ctrl in _CTRL_LS else 2, label=ctrl)
    for i, f in enumerate(topo.followers):
        for col, axis_name in ((0, "x"), (1, "y")):
            ax = axes[i][col]
            ax.axhline(0, color="0.7", lw=0.6)
            ax.set_title(f"{f}: {axis_name} error", fontsize=9)
            ax.set_ylabel(f"{f} e_{axis_name} [m]")
            ax.legend(fontsize=7)
    for col in (0, 1):
        axes[-1][col].set_xlabel("time [s]")
    fig.suptitle(f"{case}: formation errors, {' vs '.join(errs)}")
    fig.tight_layout()
    p = folder / f"p1_{case}_errors.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    return p
