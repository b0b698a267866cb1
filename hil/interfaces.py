"""Small shared types with no dependencies: pose sources and robot states.

``vision/`` and the runner both use these; nothing here imports the runner, the bus or devices.
"""

from __future__ import annotations

from abc import ABC, abstractmethod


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

    def drain_events(self) -> list[tuple[str, str, str]]:
        """What the source noticed since the last call, as ``(robot, kind, detail)`` events
        for the recording (a marker id seen twice, say); default: nothing."""
        return []

    def __enter__(self) -> PoseSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
