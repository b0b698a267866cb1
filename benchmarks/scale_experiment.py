"""A P1-style formation of N followers (the P1 study, controller CA, case C1) for the scale
benchmarks: follower i reads the leader and up to ``neighbours`` - 1 followers before it."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import yaml

from hil.experiment import Experiment, load_experiment


def formation_doc(n: int, *, neighbours: int = 6, device: str = "epuck+fake://?model={model}",
                  duration_s: float = 10.0, period_s: float = 0.1) -> dict[str, Any]:
    """The experiment as a YAML document: N followers on a grid behind one leader."""
    followers = [f"F{i + 1}" for i in range(n)]
    cols = max(1, math.ceil(math.sqrt(n)))
    robots: dict[str, Any] = {"L": {"role": "leader", "model": "epuck1",
                                    "initial": {"x_m": 0.0, "y_m": 0.0, "theta_rad": 0.0}}}
    formation: dict[str, Any] = {"L": {"x_m": 0.0, "y_m": 0.0}}
    edges: list[str] = []
    for i, name in enumerate(followers):
        row, col = divmod(i, cols)
        x, y = -0.3 * (row + 1), 0.3 * (col - cols / 2)
        robots[name] = {"role": "follower", "model": "epuck1",
                        "initial": {"x_m": x - 0.05, "y_m": y + 0.05, "theta_rad": 0.0}}
        formation[name] = {"x_m": x, "y_m": y}
        edges.append(f"L -> {name}")
        edges += [f"{followers[j]} -> {name}" for j in range(max(0, i - neighbours + 1), i)]
    return {
        "experiment": f"scale_{n}", "study": "p1_formation", "period_s": period_s,
        "duration_s": duration_s, "seed": 2013, "pose_source": {"kind": "truth"},
        "sim": {"device": device}, "robots": robots,
        "graph": {"leader": "L", "followers": followers, "edges": edges},
        "formation": formation, "controllers": {"CA": {"k_1_s": 1.0}},
        "agents": {"saturation": "scale", "leader_velocity": "broadcast"},
        "cases": {"C1": {"leader_velocity": {"x_m_s": "0.1", "y_m_s": "0.04"}}},
        "uncertainty": {"amplitude_m_s": 0.03, "distribution": "uniform", "robots": ["L"]},
    }


def formation_experiment(folder: Path, n: int, **kw: Any) -> Experiment:
    path = folder / f"scale_{n}.yaml"
    path.write_text(yaml.safe_dump(formation_doc(n, **kw), sort_keys=False), encoding="utf-8")
    return load_experiment(path)
