"""Small shared types with no dependencies: pose sources and robot states.

``vision/`` and the runner both use these; nothing here imports the runner, the bus or devices.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Pose2D:
    """A planar pose in the table frame: position [m], heading [rad, CCW from +x]."""

    x_m: float
    y_m: float
    theta_rad: float
    stale: bool = False


class PoseSource(ABC):
    """Gives each robot's measured state at run time ``t_s``.

    A reading is ``{robot: {quantity_with_unit: value}}``; planar robots give ``x_m``, ``y_m``,
    ``theta_rad`` (and ``stale`` as 0/1), arms give joint quantities such as ``q1_rad``.
    A robot that is not seen is left out of the reading.
    """

    def open(self) -> None:  # noqa: B027 - optional hook
        """Start capture threads, open files (optional)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release what ``open`` took (optional; safe to call twice)."""

    @abstractmethod
    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        """Measured quantities per robot at run time ``t_s``."""

    def __enter__(self) -> PoseSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def pose_reading(pose: Pose2D) -> dict[str, float]:
    """The reading dict of a planar pose."""
    return {"x_m": pose.x_m, "y_m": pose.y_m, "theta_rad": pose.theta_rad,
            "stale": 1.0 if pose.stale else 0.0}


Reading = Mapping[str, float]
