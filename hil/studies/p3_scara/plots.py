"""P3's figures in the style of the paper's, per case: tracking (Figs. 8, 9, 13), errors
(Figs. 10, 14, 19, 20), torques (Figs. 11, 12, 15-17), the adapted gain (Fig. 18) and the
RMS / e_max bars (Figs. 21, 22)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from hil.control.scara import SineReference
from hil.studies.base import RunData
from hil.studies.p3_scara.scoring import tracking_errors

Metrics = Callable[[RunData], dict[str, float]]


def p3_plots(data: list[RunData], folder: Path, cases: Iterable[str], robot: str,
             ref: SineReference, metrics: Metrics, emax_after_s: float) -> list[Path]:
    """Every figure of every case with runs that recorded ``robot``."""
    import matplotlib

    matplotlib.use("Agg")

    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    for case in cases:
        runs = [d for d in data if d.spec.case == case and robot in d.states]
        if not runs:
            continue
        paths.append(_save(tracking_figure(runs, robot, ref), folder / f"p3_{case}_tracking.png"))
        paths.append(_save(errors_figure(runs, robot, ref), folder / f"p3_{case}_errors.png"))
        paths.append(_save(torques_figure(runs, robot), folder / f"p3_{case}_torques.png"))
        fig = gain_figure(runs, robot)
        if fig is not None:
            paths.append(_save(fig, folder / f"p3_{case}_gain.png"))
        paths.append(_save(bars_figure(runs, metrics, emax_after_s),
                           folder / f"p3_{case}_bars.png"))
    return paths


def tracking_figure(runs: list[RunData], robot: str, ref: SineReference) -> Any:
    """Figs. 8, 9, 13: desired (solid) and actual (dashed) per joint and controller."""
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(len(runs), 2, figsize=(10, 2.6 * len(runs)), squeeze=False,
                            sharex=True)
    for row, d in enumerate(runs):
        s = d.states[robot]
        t = s["t"]
        qd, _, _ = ref.at(t)
        for j in range(2):
            ax = axs[row][j]
            ax.plot(t, np.degrees(qd[j]), "-", label="desired")
            ax.plot(t, np.degrees(s[f"q{j + 1}_rad"]), "--", label="actual")
            ax.set_title(f"{d.spec.controller}: joint {j + 1}")
            ax.set_ylabel("θ [deg]")
            ax.grid(True, alpha=0.3)
    axs[-1][0].set_xlabel("t [s]")
    axs[-1][1].set_xlabel("t [s]")
    axs[0][0].legend()
    fig.suptitle("joint tracking: desired (solid) and actual (dashed)")
    return fig


def errors_figure(runs: list[RunData], robot: str, ref: SineReference) -> Any:
    """Figs. 10, 14, 19, 20: errors of the controllers per joint."""
    import matplotlib.pyplot as plt

    fig, axs1 = plt.subplots(1, 2, figsize=(10, 3.2), squeeze=False)
    for d in runs:
        t, e = tracking_errors(d, robot, ref)
        for j in range(2):
            axs1[0][j].plot(t, e[j], label=d.spec.controller)
    for j in range(2):
        axs1[0][j].set_title(f"tracking error, joint {j + 1}")
        axs1[0][j].set_xlabel("t [s]")
        axs1[0][j].set_ylabel("θ_d − θ [rad]")
        axs1[0][j].grid(True, alpha=0.3)
        axs1[0][j].legend()
    return fig


def torques_figure(runs: list[RunData], robot: str) -> Any:
    """Figs. 11, 12, 15-17: torques (total, and the ANFC's fuzzy / feed-forward parts)."""
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(len(runs), 2, figsize=(10, 2.6 * len(runs)), squeeze=False,
                            sharex=True)
    for row, d in enumerate(runs):
        c = d.commands.get(robot, {})
        for j in range(2):
            ax = axs[row][j]
            key = f"applied_tau{j + 1}_nm" if f"applied_tau{j + 1}_nm" in c \
                else f"tau{j + 1}_nm"
            if key in c:
                ax.plot(c["t"], c[key], label="total")
            for part, lab in ((f"tau_fb{j + 1}_nm", "fuzzy"),
                              (f"tau_ff{j + 1}_nm", "feed-forward")):
                if part in c:
                    ax.plot(c["t"], c[part], label=lab, alpha=0.8)
            ax.set_title(f"{d.spec.controller}: torque joint {j + 1}")
            ax.set_ylabel("τ [N·m]")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=7)
    axs[-1][0].set_xlabel("t [s]")
    axs[-1][1].set_xlabel("t [s]")
    fig.suptitle("joint torques")
    return fig


def gain_figure(runs: list[RunData], robot: str) -> Any | None:
    """Fig. 18: the adapted gains (None when no run adapted one)."""
    import matplotlib.pyplot as plt

    gains = [d for d in runs if "k1_nm" in d.commands.get(robot, {})]
    if not gains:
        return None
    fig, ax = plt.subplots(figsize=(6, 3))
    for d in gains:
        c = d.commands[robot]
        ax.plot(c["t"], c["k1_nm"], label=f"{d.spec.controller} k1")
        ax.plot(c["t"], c["k2_nm"], label=f"{d.spec.controller} k2")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("k [N·m]")
    ax.set_title("adapted fuzzy gain")
    ax.grid(True, alpha=0.3)
    ax.legend()
    return fig


def bars_figure(runs: list[RunData], metrics: Metrics, emax_after_s: float) -> Any:
    """Figs. 21, 22: RMS and e_max bars."""
    import matplotlib.pyplot as plt

    ms = [metrics(d) for d in runs]
    fig, axs2 = plt.subplots(1, 2, figsize=(10, 3.2), squeeze=False)
    for col, stem in enumerate(("RMS", "emax")):
        ax = axs2[0][col]
        x = np.arange(len(runs))
        for j in range(2):
            ax.bar(x + (j - 0.5) * 0.38, [m[f"{stem}_joint{j + 1}_rad"] for m in ms],
                   0.38, label=f"joint {j + 1}")
        ax.set_xticks(x, [d.spec.controller for d in runs])
        ax.set_ylabel(f"{'RMS' if stem == 'RMS' else 'e_max'} [rad]")
        ax.set_title("RMS error" if stem == "RMS"
                     else f"maximum error after {emax_after_s:g} s")
        ax.legend()
    return fig


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path
