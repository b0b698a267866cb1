"""How well a tracker measured robots whose true poses are known (rendered frames): position
and heading errors, robots found, id swaps. Shared by the accuracy tests and the benchmark."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from vision.tracker import TrackOutput


@dataclass
class TrackScore:
    """Errors of the raw measurements of every frame ``add``-ed, against the truth."""

    pos_m: list[float] = field(default_factory=list)
    head_rad: list[float] = field(default_factory=list)
    found: int = 0
    total: int = 0
    swaps: int = 0  # a measurement nearer another robot's true position than its own

    def add(self, out: TrackOutput, truth: Mapping[str, Mapping[str, float]]) -> None:
        for name, p in truth.items():
            self.total += 1
            m = out.measured.get(name)
            if m is None:
                continue
            self.found += 1
            nearest = min(truth, key=lambda n: math.hypot(truth[n]["x_m"] - m[0],
                                                          truth[n]["y_m"] - m[1]))
            self.swaps += nearest != name
            self.pos_m.append(math.hypot(m[0] - p["x_m"], m[1] - p["y_m"]))
            self.head_rad.append(abs(math.remainder(m[2] - p["theta_rad"], math.tau)))

    @property
    def pos_mean_mm(self) -> float:
        return 1e3 * float(np.mean(self.pos_m))

    @property
    def pos_max_mm(self) -> float:
        return 1e3 * float(np.max(self.pos_m))

    @property
    def head_mean_deg(self) -> float:
        return math.degrees(float(np.mean(self.head_rad)))

    @property
    def head_max_deg(self) -> float:
        return math.degrees(float(np.max(self.head_rad)))
