"""The P4 formation figures: each run's paths, and the followers' DR/CR over time (Figs. 55-58)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hil.studies.base import RunData
from hil.studies.p4_formation.config import Desired


def leader_frame_track(d: RunData, leader: str, follower: str) -> tuple[np.ndarray, np.ndarray]:
    """The follower's (DR, CR) [m] in the leader's frame at every recorded tick: DR along the
    leader's velocity, CR to its left (as hil/control/formation_p4.leader_frame)."""
    lead, fol = d.states[leader], d.states[follower]
    n = min(len(lead["t"]), len(fol["t"]))
    psi = np.arctan2(np.asarray(lead["vy_m_s"][:n]), np.asarray(lead["vx_m_s"][:n]))
    rx = np.asarray(fol["x_m"][:n]) - np.asarray(lead["x_m"][:n])
    ry = np.asarray(fol["y_m"][:n]) - np.asarray(lead["y_m"][:n])
    return (rx * np.cos(psi) + ry * np.sin(psi), -rx * np.sin(psi) + ry * np.cos(psi))


def _desired(d: RunData, leader: str, follower: str) -> tuple[float, float] | None:
    """The follower's desired (DR, CR) [m]: its place plus the error its controller computed
    there (the median over its update ticks); None when it recorded no errors."""
    cmd = d.commands.get(follower, {})
    if "e_dr_m" not in cmd or not len(cmd["e_dr_m"]):
        return None
    dr, cr = leader_frame_track(d, leader, follower)
    k = min(len(dr), len(cmd["e_dr_m"]))
    upd = np.asarray(cmd["updated"][:k]) > 0 if "updated" in cmd else np.ones(k, bool)
    upd = upd if upd.any() else np.ones(k, bool)
    return (float(np.median((dr[:k] + np.asarray(cmd["e_dr_m"][:k]))[upd])),
            float(np.median((cr[:k] + np.asarray(cmd["e_cr_m"][:k]))[upd])))


def _leader_frame_panel(ax: Any, d: RunData, leader: str, colors: Mapping[str, Any]) -> None:
    """Each follower from its start to its place, the leader at (0, 0) heading to +DR."""
    ax.plot(0, 0, ">", color="k", ms=8, label=f"{leader} (leader)")
    for f in (n for n in d.states if n != leader):
        dr, cr = leader_frame_track(d, leader, f)
        ax.plot(dr, cr, color=colors[f], lw=1.2, label=f)
        ax.plot(dr[0], cr[0], "o", color=colors[f], ms=4)
        des = _desired(d, leader, f)
        if des is not None:
            ax.plot(*des, "x", color=colors[f], ms=9, mew=2, label=f"{f} desired")
    ax.set_title("in the leader's frame (o: start, x: desired place)", fontsize=9)
    ax.set_xlabel("down range DR [m]")
    ax.set_ylabel("cross range CR [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _formation_panel(ax: Any, d: RunData, leader: str, colors: Mapping[str, Any]) -> None:
    """The last stretch in x-y, centred on the final formation, with the desired places."""
    names = [leader] + [n for n in d.states if n != leader]
    last = {n: (float(d.states[n]["x_m"][-1]), float(d.states[n]["y_m"][-1])) for n in names}
    lead = d.states[leader]
    psi = float(np.arctan2(lead["vy_m_s"][-1], lead["vx_m_s"][-1]))
    u, v = np.array([np.cos(psi), np.sin(psi)]), np.array([-np.sin(psi), np.cos(psi)])
    pts = [np.array(last[n]) for n in names]
    for n in names:
        tab = d.states[n]
        ax.plot(tab["x_m"], tab["y_m"], color=colors[n], ls="--" if n == leader else "-",
                lw=1.2, label=n)
        des = _desired(d, leader, n) if n != leader else None
        if des is not None:
            slot = np.array(last[leader]) + des[0] * u + des[1] * v
            pts.append(slot)
            ax.plot(*slot, "x", color=colors[n], ms=9, mew=2)
    tri = np.array([last[n] for n in names] + [last[leader]])
    ax.plot(tri[:, 0], tri[:, 1], color="0.5", lw=0.8, label="formation at the end")
    ax.plot(*last[leader], "o", color="k", ms=5)
    c, half = np.mean(pts, axis=0), 1.5 * max(np.ptp(np.array(pts), axis=0).max(), 100.0)
    ax.set_xlim(c[0] - half, c[0] + half)
    ax.set_ylim(c[1] - half, c[1] + half)
    ax.set_aspect("equal")
    ax.set_title(f"x-y at t = {float(lead['t'][-1]):.0f} s, centred on the formation "
                 "(x: desired)", fontsize=9)
    ax.set_xlabel("x position [m]")
    ax.set_ylabel("y position [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def path_plots(data: list[RunData], folder: Path, leader: str) -> list[Path]:
    """Figs. 47-54 per run, zoomed to the formation: the followers in the leader's frame,
    and the end of every path in x-y centred on the formation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    for d in data:
        if leader not in d.states:
            continue
        colors = {n: ("k" if n == leader else f"C{i}") for i, n in enumerate(d.states)}
        fig, axes = plt.subplots(1, 2, figsize=(11, 5))
        _leader_frame_panel(axes[0], d, leader, colors)
        _formation_panel(axes[1], d, leader, colors)
        fig.suptitle(f"P4 formation, case {d.spec.label}")
        fig.tight_layout()
        p = folder / f"p4_{d.spec.label}.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        paths.append(p)
    return paths


def _same_as(data: list[RunData], followers: Mapping[str, Desired]) -> dict[str, str]:
    """Run label → the earlier run whose DR/CR curves it repeats (to 1 mm), e.g. 4a → 3a."""
    def curves(d: RunData) -> list[np.ndarray]:
        return [np.asarray(d.commands.get(f, {}).get(k, [])) for f in followers
                for k in ("e_dr_m", "e_cr_m")]
    same: dict[str, str] = {}
    for i, d in enumerate(data):
        mine = curves(d)
        for other in data[:i]:
            theirs = curves(other)
            if all(a.shape == b.shape and a.size and np.max(np.abs(a - b)) < 1e-3
                   for a, b in zip(mine, theirs, strict=True)):
                same[d.spec.label] = same.get(other.spec.label, other.spec.label)
                break
    return same


def dr_cr_plot(data: list[RunData], folder: Path, followers: Mapping[str, Desired]) -> Path:
    """Figs. 55-58: each follower's DR and CR position in the leader's frame over time; a run
    that repeats an earlier one (cases 4x = 3x) is drawn dashed with markers and named so."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(followers), figsize=(5.5 * len(followers), 7),
                             squeeze=False, sharex=True)
    same = _same_as(data, followers)
    originals = [d.spec.label for d in data if d.spec.label not in same]
    for d in data:
        i = originals.index(same.get(d.spec.label, d.spec.label))
        label = d.spec.label + (f" (= {same[d.spec.label]})" if d.spec.label in same else "")
        style = dict(ls=(0, (4, 3)), marker="o", markevery=0.08, ms=5, mfc="none", lw=1.6) \
            if d.spec.label in same else dict(ls="-")
        for j, f in enumerate(followers):
            cmd = d.commands.get(f, {})
            if "e_dr_m" not in cmd:
                continue
            des = followers[f]
            for row, (value, err) in enumerate(((des.dr_des_m, "e_dr_m"),
                                                (des.cr_des_m, "e_cr_m"))):
                axes[row][j].plot(cmd["t"], value - np.asarray(cmd[err]), color=f"C{i % 10}",
                                  label=label, **{"lw": 1.2, **style})
    for j, f in enumerate(followers):
        for row, (name, value) in enumerate((("DR", followers[f].dr_des_m),
                                             ("CR", followers[f].cr_des_m))):
            ax = axes[row][j]
            ax.axhline(value, color="0.6", lw=0.8)
            ax.set_title(f"{f} {name} position (grey: desired {value:g} m)", fontsize=9)
            ax.set_ylabel(f"{f} {name} [m]")
            ax.grid(alpha=0.3)
        axes[1][j].set_xlabel("t [s]")
        axes[0][j].legend(fontsize=6, ncol=2)
    fig.suptitle("P4 formation: followers' DR / CR positions in the leader's frame, all cases")
    fig.tight_layout()
    p = folder / "p4_dr_cr_positions.png"
    fig.savefig(p, dpi=80)
    plt.close(fig)
    return p
