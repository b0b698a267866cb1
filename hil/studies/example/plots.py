"""The example's figure: both robots' x over time, and the gap error."""

from __future__ import annotations

from pathlib import Path

from hil.studies.base import RunData


def gap_plot(data: list[RunData], folder: Path, leader: str, follower: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for run in data:
        if follower in run.states and leader in run.states:
            s = run.states[follower]
            ax.plot(s["t"], run.states[leader]["x_m"][:len(s["t"])] - s["x_m"],
                    label=run.spec.label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("gap [m]")
    ax.set_title("Example: gap behind the leader")
    ax.legend()
    ax.grid(alpha=0.3)
    path = folder / "example_gap.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return [path]
